"""Distributed training (cdm_ros/model/distributed.py, train.py): two CPU processes (gloo)
on tiny parts and windows made on the fly.

One run of two ranks (`two_ranks`, module-scoped: starting processes is the cost) trains
all four parts for STEPS steps at a per-process batch BATCH; the tests read what it
left: the samples each rank drew, the files each rank wrote, the weights. A
one-process run on the global batch (2 x BATCH: the union of the two ranks' draws of
each step) is the reference the two-process weights must match, to EQUIVALENCE_ATOL.
Then the command line: bad --nproc values, the launch environment, and `cdm train`
under torchrun, the launcher of several machines.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest
import torch
from test_model_fixtures import TINY_DENOISER, synthetic_windows, tiny_sdf

from cdm_ros.diffusion import NoiseSchedule
from cdm_ros.model import checkpoint, distributed
from cdm_ros.model import train as train_module
from cdm_ros.model.classifier import ClassifierConfig
from cdm_ros.model.data import WindowData
from cdm_ros.model.denoiser import DenoiserConfig
from cdm_ros.model.distributed import World, rank_rng
from cdm_ros.model.parts import ClassifierPart, DenoiserPart, SdfPart, TrainData
from cdm_ros.model.train import Part, train_part
from cdm_ros.robot.surface import robot_surface

STEPS = 4
BATCH = 8
"""Per-process batch of the two-rank run (the SDF part: points per link)."""

WORLD = 2
PARTS = ("sdf", "classifier", "denoiser_nosdf", "denoiser")
WINDOW_PARTS = ("classifier", "denoiser_nosdf", "denoiser")

EQUIVALENCE_ATOL = 1e-5
"""Largest |two-process - one-process| weight (model and EMA) after STEPS steps, and
EQUIVALENCE_RTOL the norm of the difference of the two runs' updates over the norm of
the update. The mathematics is the same (DDP averages the two ranks' gradients of their
half-batch means, the reference differentiates the mean over the union); the float32
sums are taken in another order (two half-batch reductions then the all-reduce, against
one reduction over the global batch), which moves gradients by about 1e-7 relative.
Adam divides each gradient by its own running size, so an element whose gradient is
nearly zero (a few of the classifier's first-layer weights) turns those last bits into
a visible step difference. Measured here (torch 2.13 CPU, 4 steps): largest difference
7.8e-7 (classifier; 2-3e-8 for the SDF nets and the denoisers) against updates of about
3e-3, relative update difference at most 2.7e-6. The tolerances leave a margin of ten or
more for other CPUs' rounding and stay far below what a different batch gives: the
reference with the two ranks' draws swapped between their shares differs by 6e-3 and
1.2-1.3 relative (classifier, denoiser)."""

EQUIVALENCE_RTOL = 1e-4

SEEN: list[int] = []
"""Ids of the training windows this process drew (the recording data below)."""


@dataclass
class RecordingWindows(WindowData):
    """Windows that note the ids of those a batch reads (every window part's batch
    calls global_features once)."""

    def global_features(self, idx: np.ndarray, norm):
        SEEN.extend(np.asarray(self.arrays["id"])[idx].tolist())
        return super().global_features(idx, norm)


def _data() -> TrainData:
    windows = synthetic_windows(160, 4)
    windows = WindowData({**windows.arrays, "id": np.arange(len(windows))})
    train, val = windows.split_by_trajectory(0.1, 0)
    return TrainData(RecordingWindows(train.arrays), val, train.normalization(),
                     {"folder": "synthetic"})


def make_part(name: str) -> Part:
    """A tiny part, the same in every process (seed 0, fixed synthetic data)."""
    cpu = torch.device("cpu")
    if name == "sdf":
        part = SdfPart(robot_surface(), 0, cpu, width=16, n_freq=3, n_near=400, n_far=100,
                       batch=BATCH, n_held_out=100)
    elif name == "classifier":
        part = ClassifierPart(_data(), 0, cpu, ClassifierConfig(hidden=(32,)), batch=BATCH)
    else:
        sdf = tiny_sdf() if name == "denoiser" else None
        part = DenoiserPart(_data(), NoiseSchedule.cosine(), sdf, robot_surface(), 0, cpu,
                            config=DenoiserConfig(use_sdf=name == "denoiser", **TINY_DENOISER),
                            batch=BATCH)
        part.settings.points_per_window = 4
    part.hyper.warmup_steps = 2
    part.validate = lambda model: {}  # sampling validation: slow, and not the subject
    return part


def _digest(state: dict) -> str:
    h = hashlib.sha256()
    for key, value in sorted(state.items()):
        h.update(key.encode() + value.detach().contiguous().numpy().tobytes())
    return h.hexdigest()


def _record_writes(rank: int, writes: list) -> None:
    """Note every checkpoint and JSON write train_part makes in this process."""
    save, write_json = checkpoint.save_atomic, train_module.write_json_atomic

    def saving(obj: dict, path: Path) -> None:
        writes.append([rank, str(path)])
        save(obj, path)

    def writing(path: Path, payload: dict, **kwargs) -> None:
        writes.append([rank, str(path)])
        write_json(path, payload, **kwargs)

    checkpoint.save_atomic, train_module.write_json_atomic = saving, writing


def _rank_worker(world: World, out: str) -> None:
    """One rank: train every part; leave out/rank<r>.json (draws, shares, writes,
    weights) for the tests."""
    torch.set_num_threads(1)
    writes: list = []
    _record_writes(world.rank, writes)
    report: dict = {"writes": writes, "seen": {}, "share": {}, "digest": {}}
    for name in PARTS:
        SEEN.clear()
        part = make_part(name)
        train_part(part, Path(out), seed=0, steps=STEPS, show_progress=False, world=world)
        report["seen"][name] = list(SEEN)
        if name != "sdf":
            report["share"][name] = np.asarray(part.data.train.arrays["id"]).tolist()
        else:
            report["share"][name] = part.pool["x"].shape[1]
        report["digest"][name] = _digest(part.model.state_dict())
    # a run stopped after 2 steps and resumed, and a run started from the finished one
    root = Path(out)
    train_part(make_part("classifier"), root / "resumed", seed=0, steps=STEPS, stop_at=2,
               show_progress=False, world=world)
    resumed = make_part("classifier")
    train_part(resumed, root / "resumed", seed=0, steps=STEPS, show_progress=False,
               world=world)
    report["resumed_digest"] = _digest(resumed.model.state_dict())
    train_part(make_part("classifier"), root / "started", seed=0, steps=STEPS, stop_at=0,
               show_progress=False, init_from=root, world=world)
    # under a time budget (1.2 s): the ranks must stop together, at rank 0's clock
    budgeted = train_part(make_part("classifier"), Path(out) / "budget", seed=0,
                          minutes=0.02, show_progress=False, world=world)
    report["budget_steps"] = budgeted["steps"]
    Path(out, f"rank{world.rank}.json").write_text(json.dumps(report))


@pytest.fixture(scope="module")
def two_ranks(tmp_path_factory) -> tuple[Path, list[dict]]:
    out = tmp_path_factory.mktemp("two_ranks")
    distributed.spawn(WORLD, "cpu", _rank_worker, (str(out),))
    return out, [json.loads((out / f"rank{r}.json").read_text()) for r in range(WORLD)]


# --- (a) twice the samples, each rank from its own share ---------------------------------
def test_two_processes_see_twice_the_samples(two_ranks, tmp_path: Path) -> None:
    out, reports = two_ranks
    for name in WINDOW_PARTS:
        SEEN.clear()
        train_part(make_part(name), tmp_path, seed=0, steps=STEPS, show_progress=False)
        assert len(SEEN) == STEPS * BATCH  # one process
        seen = [r["seen"][name] for r in reports]
        assert sum(len(s) for s in seen) == WORLD * STEPS * BATCH, name
        shares = [set(r["share"][name]) for r in reports]
        assert not shares[0] & shares[1], f"{name}: the ranks' shares overlap"
        every = set(np.asarray(make_part(name).data.train.arrays["id"]).tolist())
        assert shares[0] | shares[1] == every, f"{name}: the shares miss windows"
        for rank in range(WORLD):
            assert set(seen[rank]) <= shares[rank], f"{name}: rank {rank} left its share"
        metrics = json.loads((out / name / "metrics.json").read_text())
        assert metrics["world_size"] == WORLD and metrics["global_batch"] == WORLD * BATCH
        assert metrics["samples_seen"] == WORLD * STEPS * BATCH
    pools = [r["share"]["sdf"] for r in reports]
    assert sum(pools) == make_part("sdf").pool["x"].shape[1]  # the SDF pools: split too


# --- (b) a 2-process run is a 1-process run on the global batch --------------------------
class GlobalBatch(Part):
    """One process, batch WORLD x BATCH: at each step the union of what every rank of
    a WORLD-rank run draws (its share, its rank_rng), in one forward and backward."""

    def __init__(self, name: str) -> None:
        self.ranks = [make_part(name) for _ in range(WORLD)]
        for rank, part in enumerate(self.ranks):
            part.shard(rank, WORLD)
        main = self.ranks[0]
        self.name, self.model, self.validate = main.name, main.model, main.validate
        self.hyper = replace(main.hyper, batch=WORLD * main.hyper.batch)
        self.step = 0
        self.axis = 1 if name == "sdf" else 0  # SDF batches are (7 links, B, ...)

    def batch(self, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        halves = [part.batch(rank_rng(0, self.name, rank, self.step))
                  for rank, part in enumerate(self.ranks)]
        self.step += 1
        return {k: torch.cat([h[k] for h in halves], self.axis) for k in halves[0]}

    def batch_loss(self, model, batch):
        return self.ranks[0].batch_loss(model, batch)


def _update_difference(one: dict, two: dict, start: dict) -> tuple[float, float]:
    """(largest |one - two| weight of model and EMA, |update one - update two| / |update
    one| of the model) for two checkpoints started from the weights `start`."""
    largest = max(float((one[w][k] - two[w][k]).abs().max())
                  for w in ("model", "ema") for k in one[w])
    keys = [k for k in start if start[k].is_floating_point()]
    update = torch.cat([(one["model"][k] - start[k]).flatten() for k in keys])
    other = torch.cat([(two["model"][k] - start[k]).flatten() for k in keys])
    return largest, float((update - other).norm() / update.norm())


def test_two_processes_match_one_process_on_the_global_batch(two_ranks,
                                                              tmp_path: Path) -> None:
    out, _ = two_ranks
    measured = {}
    for name in PARTS:
        start = {k: v.clone() for k, v in make_part(name).model.state_dict().items()}
        train_part(GlobalBatch(name), tmp_path, seed=0, steps=STEPS, show_progress=False)
        one, two = (checkpoint.load(d / name / "ckpt.pt") for d in (tmp_path, out))
        measured[name] = _update_difference(one, two, start)
        moved = max(float((one["model"][k] - start[k]).abs().max()) for k in start)
        assert moved > 100 * EQUIVALENCE_ATOL, f"{name}: the updates are too small to tell"
    print(f"(largest |2 processes - 1 process| weight, relative update difference) after "
          f"{STEPS} steps: {measured}")
    for name, (largest, relative) in measured.items():
        assert largest <= EQUIVALENCE_ATOL and relative <= EQUIVALENCE_RTOL, (name, measured)


# --- (c) rank 0 writes; the ranks agree ----------------------------------------------------
def test_only_rank_zero_writes(two_ranks) -> None:
    out, reports = two_ranks
    writes = [w for r in reports for w in r["writes"]]
    assert writes and all(rank == 0 for rank, _ in writes), writes
    written = {Path(path).relative_to(out).as_posix() for _, path in writes}
    assert written == {f"{p}/{f}" for p in (*PARTS, "budget/classifier", "resumed/classifier")
                       for f in ("ckpt.pt", "metrics.json")} | {"started/classifier/ckpt.pt"}
    assert not list(out.rglob("*.tmp"))


def test_every_part_trains_on_two_processes_with_identical_replicas(two_ranks) -> None:
    out, reports = two_ranks
    for name in PARTS:
        assert reports[0]["digest"][name] == reports[1]["digest"][name], name
        saved = checkpoint.load(out / name / "ckpt.pt")
        assert saved["state"]["step"] == STEPS and saved["settings"]["world_size"] == WORLD
        assert _digest(saved["model"]) == reports[0]["digest"][name]


def test_a_resumed_two_process_run_ends_as_an_uninterrupted_one(two_ranks) -> None:
    out, reports = two_ranks
    for report in reports:
        assert report["resumed_digest"] == report["digest"]["classifier"]
    saved = checkpoint.load(out / "resumed" / "classifier" / "ckpt.pt")
    assert _digest(saved["model"]) == reports[0]["digest"]["classifier"]


def test_init_from_starts_a_two_process_run_at_the_finished_runs_ema(two_ranks) -> None:
    out, _ = two_ranks
    finished = checkpoint.load(out / "classifier" / "ckpt.pt")
    started = checkpoint.load(out / "started" / "classifier" / "ckpt.pt")
    assert started["state"]["step"] == 0
    assert _digest(started["model"]) == _digest(finished["ema"])
    assert _digest(started["ema"]) == _digest(finished["ema"])


def test_under_a_time_budget_every_rank_stops_at_the_same_step(two_ranks) -> None:
    out, reports = two_ranks
    steps = {r["budget_steps"] for r in reports}
    metrics = json.loads((out / "budget" / "classifier" / "metrics.json").read_text())
    assert len(steps) == 1 and steps == {metrics["steps"]} and metrics["steps"] > 0
    assert metrics["train_time_s"] < 0.02 * 60 + 5


# --- (d) the command line ------------------------------------------------------------------
def _cli_train(argv: list[str], capsys) -> tuple[int, list[str]]:
    from cdm_ros import cli

    status = cli.main(["train", *argv])
    return status, capsys.readouterr().err.strip().splitlines()


@pytest.mark.parametrize("value", ["0", "-1", "two", "1.5", ""])
def test_a_bad_nproc_is_one_line_and_status_2(value: str, tmp_path: Path, capsys) -> None:
    status, err = _cli_train(["--out", str(tmp_path), "--part", "sdf", "--nproc", value],
                             capsys)
    assert status == 2 and len(err) == 1 and "--nproc" in err[0], err
    assert not (tmp_path / "sdf").exists()


def test_nproc_under_a_launcher_is_refused(tmp_path: Path, capsys, monkeypatch) -> None:
    for key, value in {"RANK": "0", "WORLD_SIZE": "4", "MASTER_ADDR": "127.0.0.1",
                       "MASTER_PORT": "29500"}.items():
        monkeypatch.setenv(key, value)
    status, err = _cli_train(["--out", str(tmp_path), "--part", "sdf", "--nproc", "2"], capsys)
    assert status == 2 and len(err) == 1 and "leave --nproc out" in err[0], err
    monkeypatch.setenv("RANK", "4")
    status, err = _cli_train(["--out", str(tmp_path), "--part", "sdf"], capsys)
    assert status == 2 and len(err) == 1 and "rank 4" in err[0], err


def test_the_launch_environment_is_read() -> None:
    torchrun = {"RANK": "5", "WORLD_SIZE": "8", "LOCAL_RANK": "1", "LOCAL_WORLD_SIZE": "4",
                "MASTER_ADDR": "node0", "MASTER_PORT": "29500"}
    assert distributed.world_from_env(torchrun) == World(5, 8, 1, 4)
    slurm = {"SLURM_PROCID": "6", "SLURM_NTASKS": "8", "SLURM_LOCALID": "2",
             "SLURM_TASKS_PER_NODE": "4(x2)", "MASTER_ADDR": "node0", "MASTER_PORT": "29500"}
    assert distributed.world_from_env(slurm) == World(6, 8, 2, 4)
    # a batch script's own process (SLURM_* but no MASTER_ADDR) trains alone
    assert distributed.world_from_env({k: v for k, v in slurm.items()
                                       if not k.startswith("MASTER")}) is None
    assert distributed.world_from_env({}) is None
    for bad in ({**torchrun, "WORLD_SIZE": "x"}, {**torchrun, "RANK": "8"},
                {k: v for k, v in torchrun.items() if k != "MASTER_PORT"}):
        with pytest.raises(distributed.LaunchError):
            distributed.world_from_env(bad)


def _dataset(folder: Path) -> Path:
    from cdm_ros.dataset.shards import SAMPLE_FIELDS, write_shard

    src = synthetic_windows(80, 3).arrays
    folder.mkdir()
    write_shard(folder / "shard_00000.npz",
                {k: src.get(k, np.zeros((80, 1), np.float32)) for k in SAMPLE_FIELDS},
                {"seed": 3})
    return folder


def test_cdm_train_under_torchrun(tmp_path: Path) -> None:
    """The multi-machine launcher's path (here one machine): RANK, WORLD_SIZE, ... from
    torchrun, rank 0's files, the world size in the log and the metrics."""
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone",
           "--nproc-per-node", "2", "-m", "cdm_ros.cli", "train",
           "--data", str(_dataset(tmp_path / "data")), "--out", str(out),
           "--part", "classifier", "--steps", "3", "--batch", "8", "--threads", "1",
           "--quiet"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env,
                          check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.count("world size 2") == 2, proc.stdout  # rank 0 alone logs
    metrics = json.loads((out / "classifier" / "metrics.json").read_text())
    assert (metrics["steps"], metrics["world_size"], metrics["global_batch"]) == (3, 2, 16)
    assert checkpoint.load(out / "classifier" / "ckpt.pt")["settings"]["world_size"] == 2
    assert sorted(p.name for p in out.iterdir()) == ["classifier", "data.json",
                                                     "normalization.json"]


def test_cdm_train_nproc_2(tmp_path: Path, capfd) -> None:
    """`cdm train --nproc 2`: the command starts its two processes itself."""
    from cdm_ros import cli

    out = tmp_path / "out"
    status = cli.main(["train", "--data", str(_dataset(tmp_path / "data")), "--out", str(out),
                       "--part", "classifier", "--steps", "2", "--batch", "4",
                       "--threads", "1", "--quiet", "--nproc", "2"])
    printed = capfd.readouterr().out
    assert status == 0 and "cdm train: world size 2 (gloo" in printed, printed
    metrics = json.loads((out / "classifier" / "metrics.json").read_text())
    assert (metrics["steps"], metrics["world_size"], metrics["samples_seen"]) == (2, 2, 16)
    assert "failure_rate_pct" in metrics["validation"]  # rank 0 validated


def test_resume_on_another_world_size_is_refused(two_ranks, tmp_path: Path) -> None:
    """Another world size draws other batches: its checkpoint is not resumed."""
    out, _ = two_ranks
    shutil.copytree(out / "classifier", tmp_path / "classifier")
    with pytest.raises(RuntimeError, match="other settings"):
        train_part(make_part("classifier"), tmp_path, seed=0, steps=STEPS,
                   show_progress=False)
