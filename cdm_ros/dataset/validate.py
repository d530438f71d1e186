"""Check a dataset folder: shapes, units, physics (eq. 1) and the contact-state counts.

`validate_dataset(folder)` returns a report dict and raises `DatasetError` on the first
violated invariant, naming the shard and sample.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from cdm_ros.constants import (
    CONTACT_STATES,
    FORCE_MAGNITUDE_RANGE_N,
    FRICTION_MU,
    SECOND_CONTACT_STEP,
    SIM_DT,
    STATE_SINGLE,
    WINDOW_STEPS,
)
from cdm_ros.dataset.shards import SAMPLE_FIELDS, list_shards, read_shard
from cdm_ros.estimation.dob import observer_gains
from cdm_ros.robot.contact_wrench import contact_wrench
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.surface import robot_surface
from cdm_ros.sim.sensors import DEFAULT_NOISE, SensorNoise

SHAPES = {
    "wrench": (WINDOW_STEPS, 13), "wrench_true": (13,), "q": (7,), "link_pos": (7, 3),
    "link_quat": (7, 4), "contact_points": (2, 3), "contact_forces": (2, 3),
    "contact_normals": (2, 3), "contact_links": (2,), "n_contacts": (), "first_contact": (3,),
    "state": (), "trajectory": (), "step": (),
}
SURFACE_TOL_M = 1e-4
"""Contact points are stored in float32 from exact link-fixed points: well within this."""
LINK_ROTATION_SLACK_RAD = 0.05
"""Bound on the rotation of a loaded link away from its pose at contact onset (the
largest seen in the 50k-trajectory training set: 0.037 rad)."""
DOB_RELATIVE_TOL = 0.02
"""The settled observer matches eq. (1) within 2 % of its norm (lag of a moving arm) ..."""
NOISE_SIGMAS = 6.0
"""... plus this many standard deviations of the filtered sensor noise."""
MAX_OUTLIER_FRACTION = 0.01
SETTLED_STEPS = 50
"""A window end this long after the latest contact onset sees the observer converged
(5 time constants of a 100 1/s observer: 0.7 % left)."""


class DatasetError(ValueError):
    pass


def observer_noise_sigma(noise: SensorNoise = DEFAULT_NOISE) -> np.ndarray:
    """(13,) steady-state std of the DOB output for white sensor noise.

    A discrete first-order observer with gain K passes white noise of std s as
    s * sqrt(K dt / (2 - K dt)).
    """
    k = observer_gains()
    return noise.sigma_wrench() * np.sqrt(k * SIM_DT / (2 - k * SIM_DT))


def _check(cond: bool, where: str, what: str) -> None:
    if not cond:
        raise DatasetError(f"{where}: {what}")


def validate_arrays(a: dict[str, np.ndarray], where: str, kin: Kinematics,
                    max_physics_checks: int = 200) -> dict:
    """Validate one shard's arrays; returns per-shard statistics."""
    n = len(a["state"])
    for key, shape in SHAPES.items():
        _check(a[key].shape == (n, *shape), where, f"{key} has shape {a[key].shape}")
    for key in ("wrench", "wrench_true", "q", "link_pos", "link_quat", "first_contact"):
        _check(bool(np.all(np.isfinite(a[key]))), where, f"{key} has NaN/Inf")
    nc = a["n_contacts"].astype(int)
    _check(bool(np.all((nc == 1) | (nc == 2))), where, "n_contacts outside {1, 2}")
    _check(bool(np.all((a["state"] == STATE_SINGLE) == (nc == 1))), where,
           "state disagrees with n_contacts")
    second = np.arange(2)[None, :] < nc[:, None]
    _check(bool(np.all(np.isfinite(a["contact_points"][second]))
                and np.all(np.isnan(a["contact_points"][~second]))), where, "padding broken")
    _check(bool(np.all((a["contact_links"][second] >= 0) & (a["contact_links"][second] < 7))
                and np.all(a["contact_links"][~second] == -1)), where, "link ids broken")
    _check(bool(np.all(a["contact_links"][nc == 2, 0] != a["contact_links"][nc == 2, 1])),
           where, "two contacts on one link")
    _check(bool(np.allclose(np.linalg.norm(a["link_quat"], axis=-1), 1, atol=1e-5)), where,
           "link quaternions not unit")
    forces = a["contact_forces"][second].astype(float)
    normals = a["contact_normals"][second].astype(float)
    mag = np.linalg.norm(forces, axis=1)
    lo, hi = FORCE_MAGNITUDE_RANGE_N
    _check(bool(np.all((mag > lo - 1e-3) & (mag < hi + 1e-3))), where,
           f"force magnitude outside [{lo}, {hi}] N")
    cos_in = -(forces * normals).sum(1) / mag
    # The force is fixed in base_link while the normal turns with the held link (a few
    # 0.01 rad under load), so the cone is checked with that much slack.
    cone = np.cos(np.arctan(FRICTION_MU) + LINK_ROTATION_SLACK_RAD)
    _check(bool(np.all(cos_in >= cone)), where, "force outside the friction cone")
    _check(bool(np.allclose(a["first_contact"], a["contact_points"][:, 0])), where,
           "first_contact is not contact 1")

    # Physics on a subset (Jacobians per sample): points on their link's surface, the
    # stored eq. (1) matches a recomputation.
    surface = robot_surface()
    idx = np.linspace(0, n - 1, min(n, max_physics_checks)).astype(int)
    for i in idx:
        kin.update(a["q"][i].astype(float))
        pos, rot = kin.link_poses()
        links = a["contact_links"][i, : nc[i]].astype(int)
        pts = a["contact_points"][i, : nc[i]].astype(float)
        for link, p in zip(links, pts):
            d = surface.signed_distance_link(int(link), ((p - pos[link]) @ rot[link])[None])[0]
            _check(abs(float(d[0])) < SURFACE_TOL_M, f"{where} sample {i}",
                   f"contact point {abs(float(d[0])) * 1e3:.3f} mm off link {link}")
        w = contact_wrench(kin, links, pts, a["contact_forces"][i, : nc[i]].astype(float))
        scale = np.linalg.norm(w)
        _check(np.linalg.norm(w - a["wrench_true"][i]) < 1e-4 * scale, f"{where} sample {i}",
               "wrench_true disagrees with eq. (1)")

    # Observer estimate at the window end against eq. (1), where the observer settled.
    settled = _settled(a)
    error = (a["wrench"][settled, -1] - a["wrench_true"][settled]).astype(float)
    scale = np.linalg.norm(a["wrench_true"][settled], axis=1)
    bound = DOB_RELATIVE_TOL * scale + NOISE_SIGMAS * np.linalg.norm(observer_noise_sigma())
    outliers = int((np.linalg.norm(error, axis=1) > bound).sum())
    return {"samples": n, "settled": int(settled.sum()), "outliers": outliers,
            "resid_sq_sum": ((error / observer_noise_sigma()) ** 2).sum(0),
            "states": Counter(int(s) for s in a["state"])}


def _settled(a: dict[str, np.ndarray]) -> np.ndarray:
    """Windows whose end is >= SETTLED_STEPS after every contact onset before it."""
    step = a["step"].astype(int)
    if "onset_step" in a:
        last_onset = a["onset_step"].astype(int)
    else:  # older datasets: contact 1 at 0, contact 2 (if present by the end) at 150
        last_onset = np.where(a["n_contacts"] == 2, SECOND_CONTACT_STEP, 0)
    return step - last_onset >= SETTLED_STEPS


def validate_dataset(folder: Path, max_physics_checks_per_shard: int = 50) -> dict:
    """Validate every shard of a dataset; returns the report (counts, residuals)."""
    shards = list_shards(folder)
    if not shards:
        raise DatasetError(f"{folder}: no shards")
    kin = Kinematics()
    total = {"samples": 0, "settled": 0, "outliers": 0, "resid_sq_sum": np.zeros(13),
             "states": Counter()}
    for path in shards:
        arrays, _ = read_shard(path)
        missing = set(SAMPLE_FIELDS) - set(arrays)
        _check(not missing, str(path), f"missing {missing}")
        stats = validate_arrays(arrays, path.name, kin, max_physics_checks_per_shard)
        for key in ("samples", "settled", "outliers", "resid_sq_sum"):
            total[key] = total[key] + stats[key]
        total["states"].update(stats["states"])
    rms = np.sqrt(total["resid_sq_sum"] / max(total["settled"], 1))
    report = {
        "shards": len(shards), "samples": total["samples"],
        "samples_per_state": {name: total["states"].get(i, 0)
                              for i, name in enumerate(CONTACT_STATES)},
        "settled_windows": total["settled"],
        "dob_outlier_fraction": total["outliers"] / max(total["settled"], 1),
        "dob_residual_rms_in_sigma": {
            "joint_torques": float(np.sqrt(np.mean(rms[:7] ** 2))),
            "base_force": float(np.sqrt(np.mean(rms[7:10] ** 2))),
            "base_torque": float(np.sqrt(np.mean(rms[10:] ** 2)))},
        "dob_noise_sigma": observer_noise_sigma().round(5).tolist(),
    }
    _check(report["dob_outlier_fraction"] <= MAX_OUTLIER_FRACTION, str(folder),
           f"{report['dob_outlier_fraction']:.1%} of settled windows violate eq. (1) "
           "beyond the observer's tolerance")
    return report
