"""torch.distributed for `cdm train`: who this process is, launching, and the few
collectives the training loop needs besides DDP's gradient all-reduce.

Three ways a training process learns its place:
- `cdm train --nproc N`: the command spawns N processes on this machine
  (torch.multiprocessing, start method spawn) with MASTER_ADDR=127.0.0.1 and a free
  MASTER_PORT; rank = local rank = the process's index;
- torchrun (`torch.distributed.run`, one or several machines): RANK, WORLD_SIZE,
  LOCAL_RANK, LOCAL_WORLD_SIZE, MASTER_ADDR, MASTER_PORT from its environment;
- srun without torchrun: SLURM_PROCID, SLURM_NTASKS, SLURM_LOCALID and
  SLURM_TASKS_PER_NODE, with MASTER_ADDR and MASTER_PORT exported by the job script
  (their presence is what says the tasks form one training; a batch script's own
  process, which has SLURM_* but is not one of the tasks, trains alone without them).
Backend: gloo on the CPU, NCCL with --device cuda (one GPU per process: cuda:LOCAL_RANK).

Per-step randomness of a distributed run comes from `rank_rng(seed, part, rank, step)`:
rank r's draws at step s depend on nothing else, so a resumed run needs no saved
generator per rank and every rank's batches are reproducible from the seed alone. A
one-process run keeps its single generator, seeded by (seed, part), as before.
"""

from __future__ import annotations

import datetime
import os
import socket
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch
import torch.distributed as dist

TIMEOUT = datetime.timedelta(minutes=30)
"""How long a collective waits for the other ranks. Rank 0 alone validates (a
denoiser's final validation takes minutes on a CPU) while the others wait at the next
collective; a rank that died takes this long to be noticed where no launcher kills
the rest (torchrun and --nproc do)."""


class LaunchError(ValueError):
    """The environment names a distributed launch that cannot be used (one line)."""


@dataclass(frozen=True)
class World:
    """This process's place in the training: rank of size, and on its machine."""

    rank: int = 0
    size: int = 1
    local_rank: int = 0
    local_size: int = 1
    backend: str | None = None
    """'gloo' or 'nccl' once initialised; None for a single process."""

    @property
    def is_main(self) -> bool:
        """Rank 0: the one that writes checkpoints, metrics and logs, and validates."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.size > 1

    @property
    def device(self) -> torch.device:
        """This rank's GPU under NCCL (its collectives' tensors live there too: NCCL
        only moves GPU memory), else the CPU."""
        if self.backend == "nccl":
            return torch.device("cuda", cuda_index(self.local_rank))
        return torch.device("cpu")

    def barrier(self) -> None:
        if self.distributed:
            if self.backend == "nccl":
                dist.barrier(device_ids=[self.device.index])
            else:
                dist.barrier()

    def broadcast(self, values: list[float]) -> list[float]:
        """Rank 0's `values` on every rank (float64)."""
        if not self.distributed:
            return list(values)
        t = torch.tensor(values, dtype=torch.float64, device=self.device)
        dist.broadcast(t, src=0)
        return t.cpu().tolist()

    def step_sync(self, loss: float, main_values: list[float]) -> tuple[float, list[float]]:
        """(mean of the ranks' `loss`, rank 0's `main_values`) in one all-reduce: what
        every step needs (the logged loss, and rank 0's clock under a time budget, so
        every rank takes the same learning rate and stops at the same step)."""
        if not self.distributed:
            return loss, list(main_values)
        mine = [loss] + (list(main_values) if self.is_main else [0.0] * len(main_values))
        t = torch.tensor(mine, dtype=torch.float64, device=self.device)
        dist.all_reduce(t)
        out = t.cpu().tolist()
        return out[0] / self.size, out[1:]


SINGLE = World()
"""One process, no process group."""


def rank_rng(seed: int, part: str, rank: int, step: int) -> np.random.Generator:
    """The generator of rank `rank`'s batch at step `step` of a distributed run."""
    return np.random.default_rng([seed, sum(part.encode()), rank, step])


def cuda_index(local_rank: int) -> int:
    """The GPU of local rank `local_rank`: its own where each process sees all the
    machine's GPUs (torchrun, --nproc), the only one it sees where the launcher gave
    each process one (srun --gpus-per-task=1)."""
    count = torch.cuda.device_count()
    if local_rank < count:
        return local_rank
    if count == 1:
        return 0
    raise LaunchError(f"local rank {local_rank} sees {count} GPUs: one each, or all")


# --- where this process stands --------------------------------------------------------------
def _int(environ: Mapping[str, str], key: str) -> int:
    try:
        return int(environ[key])
    except ValueError:
        raise LaunchError(f"{key}={environ[key]!r} is not an integer") from None


def _tasks_per_node(value: str) -> int:
    """The first count of SLURM_TASKS_PER_NODE ('4', '4(x2)', '3,2')."""
    head = value.split(",")[0].split("(")[0]
    if not head.isdigit():
        raise LaunchError(f"SLURM_TASKS_PER_NODE={value!r} is not understood")
    return int(head)


def world_from_env(environ: Mapping[str, str] | None = None) -> World | None:
    """The place torchrun or srun gave this process (not yet initialised), or None when
    neither launched it. Raises LaunchError for an inconsistent environment."""
    environ = os.environ if environ is None else environ
    if "RANK" in environ and "WORLD_SIZE" in environ:  # torchrun, or set by hand
        rank, size = _int(environ, "RANK"), _int(environ, "WORLD_SIZE")
        local = _int(environ, "LOCAL_RANK") if "LOCAL_RANK" in environ else 0
        local_size = (_int(environ, "LOCAL_WORLD_SIZE") if "LOCAL_WORLD_SIZE" in environ
                      else size)
    elif "SLURM_PROCID" in environ and "SLURM_NTASKS" in environ and "MASTER_ADDR" in environ:
        rank, size = _int(environ, "SLURM_PROCID"), _int(environ, "SLURM_NTASKS")
        local = _int(environ, "SLURM_LOCALID") if "SLURM_LOCALID" in environ else 0
        local_size = _tasks_per_node(environ.get("SLURM_TASKS_PER_NODE", str(size)))
    else:
        return None
    if size < 1 or not 0 <= rank < size or not 0 <= local < max(local_size, 1):
        raise LaunchError(f"rank {rank} (local {local}) of a world of {size} "
                          f"({local_size} on this machine)")
    if size > 1:
        missing = [k for k in ("MASTER_ADDR", "MASTER_PORT") if k not in environ]
        if missing:
            raise LaunchError(f"a world of {size} processes needs {' and '.join(missing)}")
    return World(rank, size, local, local_size)


@contextmanager
def initialized(place: World, device: str) -> Iterator[World]:
    """Join the process group of `place` (env:// rendezvous: MASTER_ADDR/PORT), gloo on
    the CPU or NCCL on the GPU cuda:LOCAL_RANK; leave it on exit."""
    backend = "nccl" if device == "cuda" else "gloo"
    if backend == "nccl":
        torch.cuda.set_device(cuda_index(place.local_rank))
    dist.init_process_group(backend, init_method="env://", rank=place.rank,
                            world_size=place.size, timeout=TIMEOUT)
    try:
        yield World(place.rank, place.size, place.local_rank, place.local_size, backend)
    except BaseException:
        dist.destroy_process_group()
        raise
    # Every rank done with its collectives before any tears the group down: a rank that
    # destroys it while another still waits in one aborts that one (seen under load as
    # "terminate called without an active exception", SIGABRT, in rank 1 at exit).
    if backend == "nccl":
        dist.barrier(device_ids=[cuda_index(place.local_rank)])
    else:
        dist.barrier()
    dist.destroy_process_group()


# --- --nproc: processes started by the command --------------------------------------------
def free_port() -> int:
    """A TCP port free on this machine now (for the local rendezvous)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _spawned(index: int, nproc: int, device: str, fn: Callable, args: tuple) -> None:
    place = World(index, nproc, index, nproc)
    for key, value in (("RANK", index), ("WORLD_SIZE", nproc), ("LOCAL_RANK", index),
                       ("LOCAL_WORLD_SIZE", nproc)):
        os.environ[key] = str(value)  # what torchrun would set, for anything that looks
    with initialized(place, device) as world:
        fn(world, *args)


def spawn(nproc: int, device: str, fn: Callable, args: tuple = ()) -> None:
    """Run fn(world, *args) in `nproc` new processes on this machine and wait for them.

    A failing process takes the others down (torch.multiprocessing) and raises
    torch.multiprocessing.ProcessRaisedException or ProcessExitedException here.
    """
    import torch.multiprocessing as mp

    os.environ["MASTER_ADDR"] = "127.0.0.1"
    os.environ["MASTER_PORT"] = str(free_port())
    mp.start_processes(_spawned, args=(nproc, device, fn, args), nprocs=nproc, join=True,
                       start_method="spawn")
