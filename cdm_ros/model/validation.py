"""Held-out evaluation of a denoiser: null-conditioned DDIM sampling and its metrics.

Protocol (paper, Experiment #1): no history (X_hat_Ts ~ N(0, I), Remark 1), x^[K] ~
N(0, I) for N_SAMPLES points, DDIM_STEPS deterministic steps and the DDIM_TAIL ones
(as at run time), then per window
- M-RMSE := (1/n_c) sum_j min_i ||r_j - x_i|| (cm), reported per contact state;
- mean distance of the samples to the robot surface (cm): |exact signed distance| to
  the nearest link (`RobotSurface`), averaged over all samples.
The noise comes from a fixed seed, so successive validations of one run compare the
weights, not the draws.
"""

from __future__ import annotations

import numpy as np
import torch

from cdm_ros.constants import CONTACT_STATES, DDIM_STEPS, DDIM_TAIL, N_SAMPLES
from cdm_ros.diffusion import DEFAULT_CLIP_SAMPLE, DDIMSampler, NoiseSchedule, Sampler, sample
from cdm_ros.model.data import WindowData
from cdm_ros.model.denoiser import Denoiser
from cdm_ros.model.sdf import LinkSDF
from cdm_ros.observation import Normalization
from cdm_ros.robot.surface import RobotSurface


def stratified_windows(data: WindowData, per_state: int, seed: int) -> np.ndarray:
    """Up to `per_state` window indices of each contact state (seeded, sorted)."""
    rng = np.random.default_rng(seed)
    picks = []
    for state in range(len(CONTACT_STATES)):
        rows = np.flatnonzero(data.arrays["state"] == state)
        picks.append(rng.choice(rows, size=min(per_state, len(rows)), replace=False))
    return np.sort(np.concatenate(picks))


@torch.no_grad()
def sample_points(denoiser: Denoiser, sdf: LinkSDF | None, sampler: Sampler,
                  data: WindowData, idx: np.ndarray, norm: Normalization,
                  rng: np.random.Generator, n_samples: int = N_SAMPLES,
                  history: np.ndarray | None = None, batch: int = 256) -> np.ndarray:
    """Samples (n, n_samples, 3) m, base_link, for windows idx.

    history: (n, P_h, 3) normalised X_hat_Ts, or None for null-conditioning (N(0, I)).
    The runtime's sampling loop (`diffusion.sample`) in NumPy; only eps comes from the
    torch networks.
    """
    device = next(denoiser.parameters()).device
    out = []
    for start in range(0, len(idx), batch):
        rows = idx[start:start + batch]
        n = len(rows)
        hist = (rng.standard_normal((n, n_samples, 3)).astype(np.float32) if history is None
                else history[start:start + batch])
        gf = torch.from_numpy(data.global_features(rows, norm)).to(device)
        cond = denoiser.encode(gf, torch.from_numpy(hist).to(device))
        pos, rot = (torch.from_numpy(a).to(device) for a in data.link_poses(rows))
        eps_at = _eps_of(denoiser, sdf, norm, cond, pos, rot)
        x = rng.standard_normal((n, n_samples, 3)).astype(np.float32)  # x^[K]
        x = sample(sampler, x, eps_at, rng)
        out.append(norm.denormalize_points(x))
    return np.concatenate(out)


def _eps_of(denoiser: Denoiser, sdf: LinkSDF | None, norm: Normalization,
            cond: torch.Tensor, link_pos: torch.Tensor, link_rot: torch.Tensor):
    """eps_at(x (B, P, 3) normalised, k) of the torch denoiser for one batch of windows:
    SDF features of the current points (when the denoiser takes them), the encoded
    condition `cond`, link poses (B, 7, 3) / (B, 7, 3, 3) in base_link."""
    device = cond.device

    def eps_at(x: np.ndarray, k: int) -> np.ndarray:
        feat = None
        if sdf is not None and denoiser.point_film is not None:
            metres = torch.from_numpy(norm.denormalize_points(x).astype(np.float32))
            feat = sdf.features(metres.to(device), link_pos, link_rot)
        kt = torch.full((len(x),), k, dtype=torch.long, device=device)
        return denoiser.step(torch.from_numpy(x).to(device), feat, cond, kt).cpu().numpy()

    return eps_at


def m_rmse(samples: np.ndarray, contacts: np.ndarray, n_contacts: np.ndarray) -> np.ndarray:
    """(n,) M-RMSE (m): samples (n, S, 3), contacts (n, 2, 3) NaN-padded, n_contacts (n,)."""
    dist = np.linalg.norm(samples[:, :, None, :] - contacts[:, None, :, :], axis=-1)
    nearest = np.nanmin(np.where(np.isnan(dist), np.inf, dist), axis=1)  # (n, 2)
    nearest = np.where(np.arange(2)[None, :] < n_contacts[:, None], nearest, 0.0)
    return nearest.sum(1) / n_contacts


def surface_distance(samples: np.ndarray, link_pos: np.ndarray, link_rot: np.ndarray,
                     surface: RobotSurface) -> np.ndarray:
    """(n, S) unsigned distance (m) of each sample to the nearest link surface."""
    out = np.empty(samples.shape[:2])
    for i in range(len(samples)):
        dist, _, _ = surface.signed_distance_base(samples[i], link_pos[i], link_rot[i])
        out[i] = np.abs(dist).min(axis=1)
    return out


def evaluate(denoiser: Denoiser, sdf: LinkSDF | None, schedule: NoiseSchedule,
             data: WindowData, idx: np.ndarray, norm: Normalization, surface: RobotSurface,
             seed: int = 0, n_steps: int = DDIM_STEPS,
             clip_sample: float | None = DEFAULT_CLIP_SAMPLE,
             tail: tuple[int, ...] = DDIM_TAIL) -> dict:
    """Null-conditioned metrics on windows idx: M-RMSE (cm) per state and overall, mean
    and median sample-to-surface distance (cm), window counts."""
    sampler = DDIMSampler(schedule, n_steps, clip_sample=clip_sample, tail=tail)
    rng = np.random.default_rng(seed)
    samples = sample_points(denoiser, sdf, sampler, data, idx, norm, rng)
    a = data.arrays
    err = m_rmse(samples, a["contact_points"][idx], a["n_contacts"][idx].astype(int)) * 100
    pos, rot = data.link_poses(idx)
    surf = surface_distance(samples, pos, rot, surface) * 100
    metrics: dict = {"windows": len(idx), "m_rmse_cm": float(err.mean()),
                     "surface_distance_cm": float(surf.mean()),
                     "surface_distance_median_cm": float(np.median(surf))}
    for code, name in enumerate(CONTACT_STATES):
        sel = a["state"][idx] == code
        if sel.any():
            metrics[f"m_rmse_{name}_cm"] = float(err[sel].mean())
            metrics[f"m_rmse_{name}_median_cm"] = float(np.median(err[sel]))
    return metrics
