"""Training points for the SDF networks, with exact targets, and their accuracy metrics.

Points are drawn per link in the link frame, two kinds (brief of the SDF nets):
- near: area-uniform samples of the whole closed link surface moved by a Gaussian offset
  whose scale is log-uniform in `NEAR_SIGMA_RANGE_M` (a few mm to a few cm);
- far: uniform in the training box (link bounding box + SDF_BOX_MARGIN_M).
Targets come from `RobotSurface.signed_distance_link` (exact mesh distance).
"""

from __future__ import annotations

import numpy as np

from cdm_ros.model.sdf import training_boxes
from cdm_ros.robot.mesh_geometry import sample_surface
from cdm_ros.robot.surface import RobotSurface

NEAR_SIGMA_RANGE_M: tuple[float, float] = (0.002, 0.05)
"""Range of the Gaussian offset scale of near points (m), drawn log-uniformly."""

NEAR_BAND_M = 0.05
"""Metrics 'near the surface' are taken over points with |d| below this (m)."""

SIGN_BAND_M = 0.002
"""Angular errors are also reported without points this close to the surface, where the
direction flips with the sign of d (m)."""


def link_bounds(surface: RobotSurface) -> tuple[np.ndarray, np.ndarray]:
    """(7, 3) lower and upper corners of the link meshes, link frames (m)."""
    lo = np.stack([m.vertices.min(0) for m in surface.meshes])
    hi = np.stack([m.vertices.max(0) for m in surface.meshes])
    return lo, hi


def sample_sdf_points(surface: RobotSurface, n_near: int, n_far: int,
                      rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Points and exact targets for all links, float32.

    Returns x (7, N, 3) link frames, d (7, N) signed distance (m), n (7, N, 3) outward
    normal at the nearest feature (= -sign(d) g), g (7, N, 3) unit vector toward the
    surface; N = n_near + n_far.
    """
    lo, hi = training_boxes(*link_bounds(surface))
    out: dict[str, list[np.ndarray]] = {"x": [], "d": [], "n": [], "g": []}
    for link, mesh in enumerate(surface.meshes):
        surf, _, _ = sample_surface(mesh, n_near, rng)
        log_lo, log_hi = np.log(NEAR_SIGMA_RANGE_M)
        sigma = np.exp(rng.uniform(log_lo, log_hi, (n_near, 1)))
        near = surf + sigma * rng.standard_normal((n_near, 3))
        far = rng.uniform(lo[link], hi[link], (n_far, 3))
        x = np.concatenate([near, far])
        d, _, g = surface.signed_distance_link(link, x)
        # sign(0) = 0 would zero the normal of points lying exactly on the surface
        sign = np.where(d < 0, -1.0, 1.0)
        for key, value in (("x", x), ("d", d), ("n", -sign[:, None] * g), ("g", g)):
            out[key].append(value.astype(np.float32))
    return {k: np.stack(v) for k, v in out.items()}


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (deg) between unit vectors a and b (..., 3)."""
    return np.degrees(np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0)))


def sdf_metrics(d_pred: np.ndarray, g_pred: np.ndarray, data: dict[str, np.ndarray]
                ) -> list[dict[str, float]]:
    """Per link: errors of predictions d (7, N) and g (7, N, 3) against `data`.

    mae_near_mm: mean |d - d_true| over points with |d_true| < 5 cm (target <= 1 mm);
    mae_shell_mm: the same on the shell (|d_true| < 2 mm); mae_2cm_mm: within 2 cm of it;
    mae_far_mm: over the points beyond 5 cm; angle_g_deg: mean angle between g and the
    true g within 5 cm; angle_g_off_surface_deg: the same without |d_true| < 2 mm.
    """
    rows = []
    for link in range(len(d_pred)):
        d_true = data["d"][link]
        near = np.abs(d_true) < NEAR_BAND_M
        off = near & (np.abs(d_true) > SIGN_BAND_M)
        err = np.abs(d_pred[link] - d_true) * 1e3
        ang = angle_deg(g_pred[link], data["g"][link])
        shell, within_2cm = np.abs(d_true) < SIGN_BAND_M, np.abs(d_true) < 0.02
        rows.append({"mae_near_mm": float(err[near].mean()),
                     "mae_shell_mm": float(err[shell].mean()) if shell.any() else None,
                     "mae_2cm_mm": float(err[within_2cm].mean()),
                     "mae_far_mm": float(err[~near].mean()) if (~near).any() else 0.0,
                     "angle_g_deg": float(ang[near].mean()),
                     "angle_g_off_surface_deg": float(ang[off].mean())})
    return rows
