"""`cdm train`: train the CDM networks (SDF nets, classifier, denoiser, no-SDF denoiser).

Writes into OUT/:
  normalization.json         statistics of the training windows (observation.Normalization)
  data.json                  which data trained and validated the networks
  <part>/ckpt.pt             checkpoint (resumed automatically with the same arguments)
  <part>/metrics.json        held-out metrics, steps, wall-clock time
  <part>/log.jsonl           periodic validation

Parts run in the order sdf, classifier, denoiser_nosdf, denoiser (`--part all`); the
denoiser needs OUT/sdf/. `--minutes` is the time budget of the command: with
`--part all` it is shared out in proportion to PART_SHARES (time a part leaves unused
goes to the next ones). `--steps` caps each part's steps (default: the part's own).

On 2 CPU cores (the shipped models' recipe and times: docs/training.md): two
single-threaded tracks side by side, which keeps both cores busy without OpenMP threads
waiting on each other (`--threads 2` was several times slower on a shared machine:
docs/eval/settings.md#training-threads); nothing else should run on the machine
meanwhile:
  cdm train --data data/train_s0 --out runs/s1 --part sdf --minutes 6 --threads 1 &&
    cdm train --data data/train_s0 --out runs/s1 --part denoiser --minutes 100 --threads 1
  cdm train --data data/train_s0 --out runs/s1 --part classifier --minutes 10 --threads 1 &&
    cdm train --data data/train_s0 --out runs/s1 --part denoiser_nosdf --minutes 30 --threads 1
(The classifier gets 10 minutes: a 40-minute one overfits, with a higher held-out
failure: docs/eval/settings.md#classifier-minutes.)
or, in one process (about half the steps per part):
  cdm train --data data/train_s0 --out runs/s1 --part all --minutes 100 --threads 1

Several processes (DistributedDataParallel; model/train.py and model/distributed.py):
- `--nproc N` starts N processes on this machine (gloo on the CPU; NCCL with --device
  cuda, one GPU each), each with --threads (default: the cores shared out);
- the same command under torchrun, here 2 machines of 4 GPUs (run on both, NODE_RANK
  0 and 1; OUT and the data on a file system both see):
    torchrun --nnodes 2 --node-rank $NODE_RANK --nproc-per-node 4 \
      --master-addr node0 --master-port 29500 -m cdm_ros.cli train \
      --data /shared/data/train_s0 --out /shared/runs/s1 --device cuda --minutes 600
- or srun, one task per GPU (the job script exports the rendezvous; SLURM_PROCID,
  SLURM_NTASKS, SLURM_LOCALID give each task its rank):
    export MASTER_ADDR=$(scontrol show hostnames "$SLURM_JOB_NODELIST" | head -n 1)
    export MASTER_PORT=29500
    srun --nodes 2 --ntasks-per-node 4 --gpus-per-node 4 .venv/bin/cdm train \
      --data /shared/data/train_s0 --out /shared/runs/s1 --device cuda --minutes 600
Rules: --batch (or the part's default) is per process, the global batch is N x batch;
the learning rate is the part's, not scaled with N (AdamW, see model/train.py; --lr to
change it). Each rank draws from its own contiguous 1/N of the training windows (of
the SDF point pools); rank 0 validates on the whole held-out set while the others wait,
and alone writes data.json, normalization.json, checkpoints, logs and metrics.json
(atomically; metrics.json gives world_size, global_batch, samples_seen). A run resumes
or starts from --init-from as one process does, on the same world size (another one is
refused: it would draw other batches). Under --minutes every rank takes rank 0's clock,
so all stop at the same step. The log's first line says `world size N`.

Data that does not fit in memory (`--data-read`, model/data.py): `memory` reads every
shard into the process (the fastest per batch); `stream` reads each batch's rows
from the shard files with pread, so a process's memory does not grow with the dataset;
`mmap` maps the shards (the page cache, shared by the processes of a machine; the
kernel counts the pages a process touched in its RSS, which then grows towards the
dataset's size, reclaimably). `auto` (default): memory when 3x the shards' bytes per
process fit in MemAvailable, else stream. The trained weights are the same in every
mode. A streaming process's memory grows only by a few kB per shard (each window's
1-byte state label, the shard's layout and open file), and a run that computes the
normalisation (the first on an --out folder) reads at most data.NORM_MAX_WINDOWS
windows for it, whatever the dataset's size. Streaming costs about nothing per step
while the shards are in the page cache; a dataset larger than the machine's memory pays
a random disk read per row and field. Peak memory per mode and the cost per step, with
how they were measured: docs/eval/settings.md#data-read-modes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import torch
from torch.multiprocessing import ProcessExitedException, ProcessRaisedException

from cdm_ros.diffusion import DEFAULT_SCHEDULE, NoiseSchedule
from cdm_ros.files import write_json_atomic
from cdm_ros.model import distributed
from cdm_ros.model.data import READ_MODES, WindowData
from cdm_ros.model.denoiser import DenoiserConfig
from cdm_ros.model.distributed import SINGLE, World
from cdm_ros.model.parts import (
    PART_NAMES,
    ClassifierPart,
    DenoiserPart,
    SdfPart,
    TrainData,
    load_trained,
)
from cdm_ros.model.train import train_part
from cdm_ros.observation import Normalization
from cdm_ros.robot.surface import robot_surface

PART_SHARES: dict[str, float] = {"sdf": 8, "classifier": 5, "denoiser": 70,
                                 "denoiser_nosdf": 15}
"""Relative time budgets of the parts under `--part all --minutes M` (about 8/5/70/15 %)."""

VAL_FRACTION = 0.05
"""Share of trajectories held out for validation when no --val-data is given."""

SCHEDULES = ("linear", "cosine")

MEMORY_PEAK_FACTOR = 3.0
"""`--data-read auto` reads into memory when this many times the dataset's bytes, per
process on the machine, fit in its available memory: a margin above the in-memory
path's peak while it concatenates and splits the shards
(docs/eval/settings.md#data-read-modes)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", type=Path, help="training dataset folder (cdm dataset)")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--part", choices=("all", *PART_NAMES), default="all")
    parser.add_argument("--steps", type=int, help="steps per part (default: the part's own)")
    parser.add_argument("--minutes", type=float,
                        help="time budget of this command (shared out with --part all)")
    parser.add_argument("--batch", type=int, help="batch size (default: the part's own)")
    parser.add_argument("--lr", type=float,
                        help="peak learning rate (default: the part's own; lower suits a "
                             "run that continues a finished one, --init-from)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    parser.add_argument("--val-data", type=Path,
                        help=f"held-out dataset folder (default: {100 * VAL_FRACTION:.0f}%% "
                             "of the training trajectories, by trajectory id)")
    parser.add_argument("--schedule", choices=SCHEDULES, default=DEFAULT_SCHEDULE,
                        help=f"noise schedule of the denoisers (default {DEFAULT_SCHEDULE})")
    parser.add_argument("--threads", type=int,
                        help="torch CPU threads per process (default: the machine's cores "
                             "shared out among its training processes; on a machine shared "
                             "with other jobs 1 can be several times faster)")
    parser.add_argument("--nproc", default="1", metavar="N",
                        help="training processes to start on this machine (DDP: gloo on "
                             "the CPU, NCCL with --device cuda, one GPU each); under "
                             "torchrun or srun leave it out (module docstring)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.add_argument("--data-read", choices=("auto", *READ_MODES), default="auto",
                        help="how training reads the shards: memory (all in this process), "
                             "mmap (mapped: the page cache, shared by the processes of a "
                             "machine), stream (pread per batch: memory bounded whatever the "
                             "dataset's size); auto: memory if it fits, else stream")
    parser.add_argument("--init-from", type=Path,
                        help="start the weights from this `cdm train --out` folder's "
                             "checkpoints (a longer run on top of a finished one)")


def make_schedule(name: str) -> NoiseSchedule:
    """The schedule called `name`: 'linear' is the paper's (1e-6 -> 1e-3)."""
    return NoiseSchedule.linear() if name == "linear" else NoiseSchedule.cosine()


def _available_bytes() -> int | None:
    """MemAvailable of /proc/meminfo (bytes), None where there is none."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def dataset_bytes(folder: Path) -> int:
    """Bytes of a dataset folder's shard files."""
    return sum(p.stat().st_size for p in Path(folder).glob("shard_*.npz"))


def choose_read(args: argparse.Namespace, local_processes: int = 1) -> str:
    """The read mode: --data-read, or under `auto` memory when MEMORY_PEAK_FACTOR x the
    data (training and held-out folders) x the processes on this machine fits in its
    available memory, else stream."""
    if args.data_read != "auto":
        return args.data_read
    size = dataset_bytes(args.data) + (0 if args.val_data is None
                                       else dataset_bytes(args.val_data))
    available = _available_bytes()
    fits = available is None or MEMORY_PEAK_FACTOR * size * local_processes <= available
    return "memory" if fits else "stream"


def load_train_data(args: argparse.Namespace, read: str | None = None,
                    world: World = SINGLE) -> TrainData:
    """Windows, train/held-out split and normalisation (computed once, then reused);
    read: the read mode (default: `choose_read`). Under several processes rank 0 alone
    writes data.json and normalization.json; the others read them after it has."""
    if args.data is None:
        raise SystemExit("cdm train: --data is required for this part")
    read = read or choose_read(args)
    windows = WindowData.load(args.data, read)
    if args.val_data is not None:
        train, val = windows, WindowData.load(args.val_data, read)
        val_desc = str(args.val_data)
    else:
        train, val = windows.split_by_trajectory(VAL_FRACTION, args.seed)
        val_desc = f"{VAL_FRACTION:.0%} of the trajectories of --data (seed {args.seed})"
    manifest_path = Path(args.data) / "manifest.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else {}
    source = {"folder": str(args.data), "dataset_seed": manifest.get("seed"),
              "dataset_trajectories": manifest.get("trajectories"),
              "dataset_samples": manifest.get("samples", len(windows)),
              "train": train.summary(), "val": {"source": val_desc, **val.summary()}}
    args.out.mkdir(parents=True, exist_ok=True)
    data_json = args.out / "data.json"
    if data_json.exists() and json.loads(data_json.read_text()) != source:
        raise SystemExit(f"cdm train: {args.out} was trained on other data ({data_json})")
    # Atomic writes: two `cdm train --part ...` may start side by side on one OUT (they
    # write the same content).
    if world.is_main:
        write_json_atomic(data_json, source, sort_keys=False)
    norm_path = args.out / "normalization.json"
    init_norm = None if args.init_from is None else args.init_from / "normalization.json"
    started = Normalization.load(init_norm) if init_norm and init_norm.exists() else None
    norm = None
    if world.is_main and not norm_path.exists():
        # the inputs as the started networks know them, or this data's statistics
        norm = started or train.normalization(args.seed)
        tmp = norm_path.with_name(f"{norm_path.name}.{os.getpid()}.tmp")
        norm.save(tmp)
        os.replace(tmp, norm_path)
    world.barrier()
    if norm is None:
        norm = Normalization.load(norm_path)
        if started is not None and started != norm:
            raise SystemExit(f"cdm train: {norm_path} differs from {init_norm}; networks "
                             "started from --init-from need the normalisation they were "
                             "trained with (use a new --out folder)")
    return TrainData(train, val, norm, source)


def build_part(name: str, args: argparse.Namespace, data: TrainData | None,
               device: torch.device):
    """The Part object for `name` (sizes are the defaults of each part; --lr overrides
    the peak learning rate)."""
    part = _new_part(name, args, data, device)
    if args.lr is not None:
        part.hyper = dataclasses.replace(part.hyper, lr=args.lr)
    return part


def _new_part(name: str, args: argparse.Namespace, data: TrainData | None,
              device: torch.device):
    batch = {} if args.batch is None else {"batch": args.batch}
    surface = robot_surface()
    if name == "sdf":
        return SdfPart(surface, args.seed, device, **batch)
    if name == "classifier":
        return ClassifierPart(data, args.seed, device, **batch)
    use_sdf = name == "denoiser"
    sdf = load_trained(args.out, "sdf")[0].to(device) if use_sdf else None
    return DenoiserPart(data, make_schedule(args.schedule), sdf, surface, args.seed,
                        device, config=DenoiserConfig(use_sdf=use_sdf), **batch)


def _nproc(text: str) -> int | None:
    """--nproc as a count >= 1, or None for anything else."""
    try:
        n = int(text)
    except ValueError:
        return None
    return n if n >= 1 else None


def _refusal(args: argparse.Namespace, nproc: int | None,
             place: World | None) -> str | None:
    """Why these settings cannot start (one line), or None."""
    if nproc is None:
        return f"--nproc must be a whole number of processes, 1 or more (got {args.nproc!r})"
    if place is not None and place.size > 1 and nproc > 1:
        return (f"--nproc {nproc} under a launcher that started {place.size} processes "
                "(WORLD_SIZE or SLURM_NTASKS): leave --nproc out")
    if args.device == "cuda" and not torch.cuda.is_available():
        return "--device cuda but CUDA is not available"
    if args.device == "cuda" and nproc > torch.cuda.device_count():
        return f"--nproc {nproc} on {torch.cuda.device_count()} GPU(s): one process per GPU"
    if args.part != "sdf" and args.data is None:
        return "--data is required for this part"
    return None


def run(args: argparse.Namespace) -> int:
    """`cdm train`: one process, --nproc N started here, or one rank of torchrun/srun."""
    nproc = _nproc(args.nproc)
    try:
        place = distributed.world_from_env()
    except distributed.LaunchError as err:
        print(f"cdm train: {err}", file=sys.stderr)
        return 2
    refusal = _refusal(args, nproc, place)
    if refusal is not None:
        print(f"cdm train: {refusal}", file=sys.stderr)
        return 2
    if nproc > 1:
        try:
            distributed.spawn(nproc, args.device, train_ranks, (args,))
        except (ProcessExitedException, ProcessRaisedException) as err:
            print(f"cdm train: a training process failed: {err}", file=sys.stderr)
            return 1
        return 0
    if place is not None and place.size > 1:
        with distributed.initialized(place, args.device) as world:
            return train_ranks(world, args)
    return train_ranks(SINGLE, args)


def train_ranks(world: World, args: argparse.Namespace) -> int:
    """Train the parts of `args` as `world`'s rank (every rank runs this)."""
    device = world.device if world.distributed else torch.device(args.device)
    threads = args.threads or max(1, (os.cpu_count() or 1) // world.local_size)
    torch.set_num_threads(threads)
    say = print if world.is_main else (lambda *a, **k: None)
    say(f"cdm train: world size {world.size}"
        + (f" ({world.backend}; batch per process, global batch {world.size} x batch)"
           if world.distributed else "") + f", {threads} thread(s) per process")
    names = list(PART_NAMES) if args.part == "all" else [args.part]
    deadline = None if args.minutes is None else time.monotonic() + 60 * args.minutes
    data = None
    if any(n != "sdf" for n in names):
        read = choose_read(args, world.local_size)
        data = load_train_data(args, read, world)
        say(f"data: {len(data.train)} training windows, {len(data.val)} held out "
            f"(read: {read})")
    for i, name in enumerate(names):
        minutes = None
        if deadline is not None:  # this part's share of what is left (rank 0's counts)
            left = max(0.0, deadline - time.monotonic()) / 60
            shares = [PART_SHARES[n] for n in names[i:]]
            minutes = left * shares[0] / sum(shares)
        part = build_part(name, args, data, device)
        result = train_part(part, args.out, args.seed, steps=args.steps, minutes=minutes,
                            show_progress=not args.quiet, init_from=args.init_from,
                            world=world)
        # metrics.json of a part finished before world sizes were recorded: one process
        size = result.get("world_size", 1)
        say(f"[{name}] {result['steps']} steps in {result['train_time_s']:.0f} s "
            f"({result['steps_per_s']:.1f} steps/s, world size {size}, global batch "
            f"{result.get('global_batch', result['batch'])}) -> {args.out / name}")
    return 0
