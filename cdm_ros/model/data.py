"""Training windows in memory and the per-batch inputs and targets built from them.

A `WindowData` holds the dataset fields the networks need (`dataset.shards`
SAMPLE_FIELDS) as NumPy arrays; batches are drawn by index and converted with the one
observation layout (`observation.global_features`) and the one point normalisation
(`observation.Normalization`).

Targets (paper, "Dataset of CDM"): X_t^[0] (P, 3) duplicates the contact points r_t in
normalised coordinates: n_c = 1 -> every point is r_1; n_c = 2 -> points alternate
r_1, r_2, r_1, ... (P even gives half each).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cdm_ros.constants import CONTACT_STATES, STATE_SINGLE
from cdm_ros.dataset.shards import load_dataset
from cdm_ros.model.features import quat_to_rotation
from cdm_ros.observation import Normalization, global_features

FIELDS: tuple[str, ...] = ("wrench", "q", "link_pos", "link_quat", "contact_points",
                           "n_contacts", "state", "trajectory")
"""The dataset fields training reads (the others stay on disk)."""

NORM_MAX_WINDOWS = 50_000
"""Normalisation statistics are computed over at most this many windows (a seeded
subset: the statistics are then exact to well below their own spread)."""


@dataclass
class WindowData:
    """Dataset windows: arrays by field name (leading axis: window), see FIELDS."""

    arrays: dict[str, np.ndarray]

    @classmethod
    def load(cls, folder: Path) -> WindowData:
        return cls(load_dataset(Path(folder), FIELDS))

    def __len__(self) -> int:
        return len(self.arrays["state"])

    def subset(self, index: np.ndarray) -> WindowData:
        return WindowData({k: v[index] for k, v in self.arrays.items()})

    def split_by_trajectory(self, fraction: float, seed: int) -> tuple[WindowData, WindowData]:
        """(train, held-out): a random `fraction` of trajectories (seeded) is held out,
        so no held-out window shares a trajectory with a training window."""
        ids = np.unique(self.arrays["trajectory"])
        rng = np.random.default_rng(seed)
        n_out = max(1, round(fraction * len(ids)))
        held = rng.choice(ids, size=n_out, replace=False)
        mask = np.isin(self.arrays["trajectory"], held)
        return self.subset(np.flatnonzero(~mask)), self.subset(np.flatnonzero(mask))

    def summary(self) -> dict:
        """Counts for logs and the model card."""
        states, counts = np.unique(self.arrays["state"], return_counts=True)
        return {"samples": len(self),
                "trajectories": len(np.unique(self.arrays["trajectory"])),
                "samples_per_state": {CONTACT_STATES[s]: int(c) for s, c in zip(states, counts)}}

    def normalization(self, seed: int = 0) -> Normalization:
        """Statistics of the wrench window and the contact points of these windows."""
        n = len(self)
        rows = np.sort(np.random.default_rng(seed).choice(
            n, size=min(n, NORM_MAX_WINDOWS), replace=False))
        points = self.arrays["contact_points"][rows].reshape(-1, 3)
        points = points[np.isfinite(points).all(axis=1)]
        return Normalization.from_arrays(self.arrays["wrench"][rows], points)

    # --- per batch --------------------------------------------------------------------
    def global_features(self, idx: np.ndarray, norm: Normalization) -> np.ndarray:
        """(n, GLOBAL_FEATURE_DIM) float32 conditioning vectors of windows idx."""
        a = self.arrays
        return global_features(a["wrench"][idx], a["q"][idx], a["link_pos"][idx],
                               a["link_quat"][idx], norm)

    def link_poses(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Link positions (n, 7, 3) m and rotations (n, 7, 3, 3), base_link, float32."""
        return self.arrays["link_pos"][idx], quat_to_rotation(self.arrays["link_quat"][idx])

    def target_points(self, idx: np.ndarray, n_points: int, norm: Normalization) -> np.ndarray:
        """X^[0] (n, n_points, 3) normalised: r_1 everywhere, or r_1/r_2 alternating."""
        return norm.normalize_points(self.duplicated_contacts(idx, n_points)).astype(np.float32)

    def duplicated_contacts(self, idx: np.ndarray, n_points: int) -> np.ndarray:
        """Contact points (n, n_points, 3) m, base_link, duplicated as the targets are."""
        cp = self.arrays["contact_points"][idx]  # (n, 2, 3), NaN where n_c = 1
        dual = self.arrays["n_contacts"][idx] == 2
        which = np.arange(n_points) % 2  # 0, 1, 0, 1, ...
        pick = np.where(dual[:, None], which[None, :], 0)  # (n, P)
        return np.take_along_axis(cp, pick[..., None], axis=1)

    def first_contacts(self, idx: np.ndarray, norm: Normalization) -> np.ndarray:
        """r_{t,1} (n, 3) normalised (the historical result's source, Algorithm 1)."""
        return norm.normalize_points(self.arrays["contact_points"][idx, 0]).astype(np.float32)

    def dual_labels(self, idx: np.ndarray) -> np.ndarray:
        """(n,) int64: 0 single, 1 dual (trans_dual and steady_dual), the classifier's y."""
        return (self.arrays["state"][idx] != STATE_SINGLE).astype(np.int64)
