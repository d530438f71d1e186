"""Checkpoints of a training part: atomic writes, everything needed to resume exactly.

OUT/<part>/ckpt.pt holds the model and EMA weights, the optimiser state, the step,
the planned number of steps, the training time spent so far, the RNG states and the
part's configuration (a resume with different settings is refused, not mixed).
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

CKPT_NAME = "ckpt.pt"


def save_atomic(obj: dict, path: Path) -> None:
    """torch.save to `path.tmp`, fsync, then rename over `path` (never a torn file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load(path: Path) -> dict:
    """A checkpoint written by `save_atomic` (CPU tensors)."""
    return torch.load(Path(path), map_location="cpu", weights_only=False)


def ckpt_path(out_dir: Path, part: str) -> Path:
    return Path(out_dir) / part / CKPT_NAME
