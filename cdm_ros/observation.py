"""The observation layout, defined once (paper, "Dataset of CDM").

An observation O_{t-T:t} at time t (the window's last 1 kHz sample) holds
- `wrench`: (T, 13) the DOB estimate W_ext over the last T = 60 samples, oldest first;
  channels: external joint torques tau_ext 1..7 (N m), base force F_ext x y z (N), base
  torque T_ext x y z (N m) about the base origin, base_link axes;
- `q`: (7,) joint angles at t (rad);
- `link_pos`: (7, 3) link frame origins at t, base_link (m);
- `link_quat`: (7, 4) link frame orientations at t, (w, x, y, z);
- `q_first`: (7,) joint angles at the window's oldest sample (rad), or None; not a
  model input: the physics refinement uses it to check the window's oldest sample;
- `base_innovation`: (6,) [N, N m] the base F/T innovation at t
  (`cdm_ros.estimation.innovation`), or None; not a model input: the refinement reads
  a contact that began at t, which the DOB does not show yet, from it.

The dataset writer, the training code, the ONNX export and cdm_node all build their
inputs with the functions here; the normalisation statistics are computed from a
dataset, saved beside the exported models (`models/normalization.json`) and loaded from
there, never written in code.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from cdm_ros.constants import N_JOINTS, WINDOW_STEPS
from cdm_ros.files import write_json_atomic
from cdm_ros.robot.contact_wrench import BASE_WRENCH_DIM, WRENCH_DIM

N_LINKS = N_JOINTS

WRENCH_CHANNELS: tuple[str, ...] = (
    *(f"tau_ext_{j + 1}" for j in range(N_JOINTS)),
    "force_x", "force_y", "force_z", "torque_x", "torque_y", "torque_z")

GLOBAL_FEATURE_DIM = WINDOW_STEPS * WRENCH_DIM + 2 * N_JOINTS + N_LINKS * 7
"""Length of `global_features`: normalised window, sin/cos q, link positions+quaternions."""


@dataclass
class Observation:
    """O_{t-T:t}: what the estimator sees at time t (see the module docstring)."""

    wrench: np.ndarray
    """(T, 13) DOB estimate W_ext over the window, oldest first."""
    q: np.ndarray
    """(7,) joint angles (rad) at t."""
    link_pos: np.ndarray
    """(7, 3) link frame origins (m) in base_link at t."""
    link_quat: np.ndarray
    """(7, 4) link orientations (w, x, y, z) at t."""
    q_first: np.ndarray | None = None
    """(7,) joint angles (rad) at the window's oldest sample, or None (not known)."""
    base_innovation: np.ndarray | None = None
    """(6,) [N, N m] base F/T innovation at t, base_link, or None (not known)."""

    def __post_init__(self) -> None:
        shapes = {"wrench": (WINDOW_STEPS, WRENCH_DIM), "q": (N_JOINTS,),
                  "link_pos": (N_LINKS, 3), "link_quat": (N_LINKS, 4)}
        if self.q_first is not None:
            shapes["q_first"] = (N_JOINTS,)
        if self.base_innovation is not None:
            shapes["base_innovation"] = (BASE_WRENCH_DIM,)
        for name, shape in shapes.items():
            value = np.asarray(getattr(self, name), dtype=np.float32)
            if value.shape != shape:
                raise ValueError(f"Observation.{name}: shape {value.shape}, expected {shape}")
            if not np.all(np.isfinite(value)):
                raise ValueError(f"Observation.{name}: contains NaN or Inf")
            setattr(self, name, value)


@dataclass
class Normalization:
    """Per-channel statistics of the wrench window and the contact points (base_link)."""

    wrench_mean: list[float]
    wrench_std: list[float]
    point_mean: list[float]
    point_std: float
    """Contact points are scaled isotropically, so distances keep their meaning."""

    def save(self, path: Path) -> None:
        write_json_atomic(path, asdict(self), sort_keys=False)

    @classmethod
    def load(cls, path: Path) -> Normalization:
        return cls(**json.loads(Path(path).read_text()))

    @classmethod
    def from_arrays(cls, wrench: np.ndarray, points: np.ndarray) -> Normalization:
        """wrench (N, T, 13); points (M, 3) contact points in base_link."""
        flat = wrench.reshape(-1, WRENCH_DIM).astype(np.float64)
        return cls(flat.mean(0).tolist(), (flat.std(0) + 1e-6).tolist(),
                   points.mean(0).tolist(), float(points.std(0).mean()))

    def normalize_points(self, points: np.ndarray) -> np.ndarray:
        return (points - np.asarray(self.point_mean)) / self.point_std

    def denormalize_points(self, x: np.ndarray) -> np.ndarray:
        return x * self.point_std + np.asarray(self.point_mean)


def global_features(wrench: np.ndarray, q: np.ndarray, link_pos: np.ndarray,
                    link_quat: np.ndarray, norm: Normalization) -> np.ndarray:
    """Flat float32 conditioning vector(s) (..., GLOBAL_FEATURE_DIM) of observations.

    Works on one observation or a batch (leading dimensions broadcast).
    """
    w = (wrench - np.asarray(norm.wrench_mean, np.float32)) / np.asarray(norm.wrench_std,
                                                                           np.float32)
    lead = w.shape[:-2]
    parts = [w.reshape((*lead, -1)), np.sin(q), np.cos(q),
             link_pos.reshape((*lead, -1)), link_quat.reshape((*lead, -1))]
    return np.concatenate(parts, axis=-1).astype(np.float32)
