"""Shared helpers of the model tests: tiny networks and synthetic windows (no tests here)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
import torch

from cdm_ros.constants import WINDOW_STEPS
from cdm_ros.model.data import WindowData
from cdm_ros.model.sdf import LinkSDF
from cdm_ros.observation import N_LINKS

TINY_DENOISER = {"widths": (16, 8), "cond_dim": 16, "obs_hidden": (32,),
                 "history_hidden": (8, 8), "point_freqs": 3, "time_dim": 8}
"""DenoiserConfig sizes of the tiny test denoisers."""


@pytest.fixture
def one_torch_thread() -> Iterator[None]:
    """Tiny networks are latency-bound: on a busy 2-core machine one thread is several
    times faster than two (no OpenMP barriers waiting for a descheduled thread)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def tiny_sdf(seed: int = 0) -> LinkSDF:
    """An untrained small SDF ensemble with made-up training boxes."""
    torch.manual_seed(seed)
    lo = -0.35 - 0.05 * np.arange(N_LINKS)[:, None] * np.ones((1, 3))
    return LinkSDF(lo, -lo + 0.02, width=16, depth=2, n_freq=3).eval()


def synthetic_windows(n: int, seed: int) -> WindowData:
    """Windows with the dataset's fields and shapes (random values, no simulation)."""
    rng = np.random.default_rng(seed)
    n_contacts = rng.integers(1, 3, n).astype(np.int8)
    state = np.where(n_contacts == 1, 0, rng.integers(1, 3, n)).astype(np.int8)
    points = rng.normal([0, 0, 0.4], 0.2, (n, 2, 3)).astype(np.float32)
    points[n_contacts == 1, 1] = np.nan
    return WindowData({
        "wrench": rng.standard_normal((n, WINDOW_STEPS, 13)).astype(np.float32),
        "q": rng.uniform(-2, 2, (n, 7)).astype(np.float32),
        "link_pos": rng.normal(0, 0.3, (n, N_LINKS, 3)).astype(np.float32),
        "link_quat": rng.standard_normal((n, N_LINKS, 4)).astype(np.float32),
        "contact_points": points, "n_contacts": n_contacts, "state": state,
        "trajectory": np.arange(n) // 4})
