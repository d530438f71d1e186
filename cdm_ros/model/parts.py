"""The four trainable parts: their batches, losses, validation and default settings.

- `sdf`: the seven link SDF nets, on points with exact distances (sdf_data.py).
- `classifier`: single/dual contact from the observation, cross-entropy.
- `denoiser` / `denoiser_nosdf`: eps-prediction (paper Algorithm 1) with historical
  conditioning; the first uses the trained SDF nets (frozen) for its pointwise FiLM.

Parts are built from a `TrainData` (windows, split, normalisation) and write into
OUT/<part>/ through `train.train_part`. `load_trained` rebuilds a trained network
(its EMA weights) from its checkpoint, for the next parts and for export.

Distributed training (`Part.shard`): a rank keeps a contiguous block of 1/N of the
training windows (classifier, denoisers) or of the SDF point pools, disjoint from the
other ranks'; the held-out data stays whole (rank 0 validates on all of it).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch import nn

from cdm_ros.constants import CONTACT_STATES, N_SAMPLES
from cdm_ros.diffusion import NoiseSchedule
from cdm_ros.model import checkpoint
from cdm_ros.model.classifier import ClassifierConfig, ContactClassifier
from cdm_ros.model.data import WindowData
from cdm_ros.model.denoiser import Denoiser, DenoiserConfig
from cdm_ros.model.sdf import LinkSDF, training_boxes
from cdm_ros.model.sdf_data import link_bounds, sample_sdf_points, sdf_metrics
from cdm_ros.model.train import Hyper, Part
from cdm_ros.model.validation import evaluate, stratified_windows
from cdm_ros.observation import N_LINKS, Normalization
from cdm_ros.robot.surface import RobotSurface

PART_NAMES: tuple[str, ...] = ("sdf", "classifier", "denoiser_nosdf", "denoiser")
"""In training order: the denoiser needs the trained SDF nets, and goes last so that
under one time budget it, the largest part, absorbs the fixed overheads (data loading,
final validations) of the others."""


@dataclass
class TrainData:
    """What the window-based parts train and validate on."""

    train: WindowData
    val: WindowData
    norm: Normalization
    source: dict
    """Dataset description for checkpoints and the model card (folder, counts, seed)."""


def _tensor(a: np.ndarray, device: torch.device) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(a)).to(device)


# --- SDF ----------------------------------------------------------------------------------
SDF_WIDTH = 32
"""Hidden width of each link's SDF MLP (2 hidden layers): the widest whose ONNX call
(64 points, 1 thread) fits the runtime's 0.1 ms budget, and wide enough for the 1 mm
distance target; figures: docs/eval/settings.md#sdf-width."""

SDF_NORMAL_WEIGHT = 2.0
"""Weight of the normal term (1 - cos) against the distance term (|error| in cm)."""


class SdfPart(Part):
    """The link SDF ensemble on near/far points with exact targets (fixed pools)."""

    name = "sdf"

    def __init__(self, surface: RobotSurface, seed: int, device: torch.device,
                 width: int = SDF_WIDTH, depth: int = 2, n_freq: int = 7,
                 n_near: int = 150_000, n_far: int = 50_000, batch: int = 1024,
                 steps: int = 30_000, n_held_out: int = 25_000) -> None:
        self.hyper = Hyper(lr=3e-3, batch=batch, steps=steps, warmup_steps=200,
                           ema_decay=0.999, val_every_s=1e9)
        self.device = device
        self.sizes = {"width": width, "depth": depth, "n_freq": n_freq,
                      "n_near": n_near, "n_far": n_far}
        lo, hi = training_boxes(*link_bounds(surface))
        torch.manual_seed(seed)
        self.model = LinkSDF(lo, hi, width, depth, n_freq).to(device)
        rng = np.random.default_rng([seed, 7])  # point pools: fixed by the seed
        pool = sample_sdf_points(surface, n_near, n_far, rng)
        self.pool = {k: _tensor(pool[k], device) for k in ("x", "d", "n")}
        # held-out points: same mix (80 % near, 20 % far), other draws
        n_far_held = n_held_out // 5
        self.held_out = sample_sdf_points(surface, n_held_out - n_far_held, n_far_held, rng)

    def config(self) -> dict:
        return dict(self.sizes)

    def shard(self, rank: int, size: int) -> None:
        """Rank `rank`'s block of every link's point pool (x, d, n: (7, n, .))."""
        n = self.pool["x"].shape[1]
        lo, hi = rank * n // size, (rank + 1) * n // size
        self.pool = {k: v[:, lo:hi] for k, v in self.pool.items()}

    def batch(self, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        """`hyper.batch` pool points per link: x (7, B, 3) m, link frame; d (7, B) m;
        n (7, B, 3) unit normals."""
        n = self.pool["x"].shape[1]
        idx = _tensor(rng.integers(0, n, (N_LINKS, self.hyper.batch)), self.device)
        rows = torch.arange(N_LINKS, device=self.device)[:, None]
        return {k: self.pool[k][rows, idx] for k in ("x", "d", "n")}

    def batch_loss(self, model: nn.Module, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        d_pred, n_pred = model.forward_link(batch["x"])
        distance_cm = (d_pred - batch["d"]).abs().mean() * 100
        return distance_cm + SDF_NORMAL_WEIGHT * (1 - (n_pred * batch["n"]).sum(-1)).mean()

    @torch.no_grad()
    def validate(self, model: nn.Module) -> dict:
        x = _tensor(self.held_out["x"], self.device)
        d, g = model.query_link(x)
        rows = sdf_metrics(d.cpu().numpy(), g.cpu().numpy(), self.held_out)
        mean = {key: float(np.mean([r[key] for r in rows])) for key in rows[0]}
        return {**{f"{key}_mean": v for key, v in mean.items()}, "per_link": rows}

    @staticmethod
    def progress(metrics: dict) -> str:
        return (f"|d| error within 5 cm {metrics['mae_near_mm_mean']:.3f} mm, "
                f"g angle {metrics['angle_g_deg_mean']:.1f} deg")


# --- classifier ---------------------------------------------------------------------------
class ClassifierPart(Part):
    """Single vs dual contact from the global features (cross-entropy)."""

    name = "classifier"

    def __init__(self, data: TrainData, seed: int, device: torch.device,
                 config: ClassifierConfig | None = None, batch: int = 512,
                 steps: int = 6000) -> None:
        self.hyper = Hyper(lr=1e-3, batch=batch, steps=steps, weight_decay=1e-4,
                           warmup_steps=200, ema_decay=0.998, val_every_s=120.0)
        self.data, self.device = data, device
        torch.manual_seed(seed)
        self.model = ContactClassifier(config).to(device)
        rng = np.random.default_rng([seed, 11])
        n_val = min(len(data.val), 20_000)
        self.val_idx = np.sort(rng.choice(len(data.val), size=n_val, replace=False))

    def config(self) -> dict:
        return {"classifier": self.model.config.to_dict(), "data": self.data.source}

    def shard(self, rank: int, size: int) -> None:
        self.data = replace(self.data, train=self.data.train.shard(rank, size))

    def batch(self, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        """gf (B, GLOBAL_FEATURE_DIM) float32, y (B,) int64 (1: dual)."""
        idx = rng.integers(0, len(self.data.train), self.hyper.batch)
        gf = _tensor(self.data.train.global_features(idx, self.data.norm), self.device)
        return {"gf": gf, "y": _tensor(self.data.train.dual_labels(idx), self.device)}

    def batch_loss(self, model: nn.Module, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return nn.functional.cross_entropy(model(batch["gf"]), batch["y"])

    @torch.no_grad()
    def validate(self, model: nn.Module) -> dict:
        val, idx = self.data.val, self.val_idx
        logits = torch.cat([model(_tensor(val.global_features(idx[i:i + 4096], self.data.norm),
                                          self.device)).cpu()
                            for i in range(0, len(idx), 4096)])
        wrong = (logits.argmax(1).numpy() != val.dual_labels(idx))
        state = val.arrays["state"][idx]
        out = {"windows": len(idx), "failure_rate_pct": float(100 * wrong.mean())}
        for code, name in enumerate(CONTACT_STATES):
            if (state == code).any():
                out[f"failure_rate_{name}_pct"] = float(100 * wrong[state == code].mean())
        return out

    @staticmethod
    def progress(metrics: dict) -> str:
        return f"failure rate {metrics['failure_rate_pct']:.2f} %"


# --- denoiser -----------------------------------------------------------------------------
@dataclass
class DenoiserSettings:
    """Training-only settings of the denoiser parts (saved with their config)."""

    points_per_window: int = 16
    """P: target points per training window (alternating r_1 / r_2 when dual)."""
    history_points: int = N_SAMPLES
    """Points of the noised first contact X_hat_Ts, as many as at run time (the max pool
    of the history PointNet depends on the count)."""
    history_null_prob: float = 0.3
    """Probability of a pure N(0, I) history (Remark 1's null-conditioning) on top of
    the paper's k_h ~ U(1, K). Needed when alpha_bar_K is far from 0 (the paper's
    schedule); with the cosine schedule it puts more of the training on the case the
    held-out metrics (and every first contact) use: 0.3 gave the lower null-conditioned
    M-RMSE than 0.1 in short runs (docs/eval/settings.md#history-null-probability)."""
    val_windows_per_state: int = 200


class DenoiserPart(Part):
    """eps_theta, trained per Algorithm 1 with historical conditioning."""

    def __init__(self, data: TrainData, schedule: NoiseSchedule, sdf: LinkSDF | None,
                 surface: RobotSurface, seed: int, device: torch.device,
                 config: DenoiserConfig | None = None, settings: DenoiserSettings | None = None,
                 batch: int = 256, steps: int = 40_000) -> None:
        config = config or DenoiserConfig()
        self.name = "denoiser" if config.use_sdf else "denoiser_nosdf"
        if config.use_sdf and sdf is None:
            raise ValueError("the denoiser with pointwise FiLM needs the trained SDF nets")
        self.hyper = Hyper(lr=1e-3, batch=batch, steps=steps, weight_decay=1e-4,
                           warmup_steps=500, ema_decay=0.999, val_every_s=600.0)
        self.data, self.schedule, self.surface, self.device = data, schedule, surface, device
        self.settings = settings or DenoiserSettings()
        self.sdf = sdf.eval() if (sdf is not None and config.use_sdf) else None
        torch.manual_seed(seed)
        self.model = Denoiser(config).to(device)
        self.val_idx = stratified_windows(data.val, self.settings.val_windows_per_state, seed)
        self.seed = seed

    def config(self) -> dict:
        return {"denoiser": self.model.config.to_dict(),
                "settings": self.settings.__dict__.copy(),
                "schedule": self.schedule.config(), "data": self.data.source}

    def batch(self, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        """One training batch (Algorithm 1): inputs and the noise eps to predict."""
        d, s, norm = self.data.train, self.settings, self.data.norm
        b, p, K = self.hyper.batch, s.points_per_window, self.schedule.steps
        idx = rng.integers(0, len(d), b)
        x0 = d.target_points(idx, p, norm)
        k = rng.integers(1, K + 1, b)
        eps = rng.standard_normal(x0.shape).astype(np.float32)
        x_k = self.schedule.add_noise(x0, eps, k).astype(np.float32)
        # X_hat_Ts = sqrt(abar_kh) r_1 + sqrt(1 - abar_kh) eps_h, duplicated to P_h points
        r1 = np.repeat(d.first_contacts(idx, norm)[:, None, :], s.history_points, axis=1)
        k_h = rng.integers(1, K + 1, b)
        eps_h = rng.standard_normal(r1.shape).astype(np.float32)
        history = self.schedule.add_noise(r1, eps_h, k_h).astype(np.float32)
        null = rng.random(b) < s.history_null_prob
        history[null] = eps_h[null]  # pure N(0, I): no information about r_1
        out = {"gf": d.global_features(idx, norm), "history": history, "x_k": x_k,
               "k": k, "eps": eps}
        batch = {key: _tensor(v, self.device) for key, v in out.items()}
        if self.sdf is not None:
            pos, rot = d.link_poses(idx)
            metres = _tensor(norm.denormalize_points(x_k).astype(np.float32), self.device)
            with torch.no_grad():
                batch["sdf_feat"] = self.sdf.features(metres, _tensor(pos, self.device),
                                                      _tensor(rot, self.device))
        return batch

    def shard(self, rank: int, size: int) -> None:
        self.data = replace(self.data, train=self.data.train.shard(rank, size))

    def batch_loss(self, model: nn.Module, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        eps_pred = model(batch["gf"], batch["history"], batch["x_k"], batch.get("sdf_feat"),
                         batch["k"])
        return nn.functional.mse_loss(eps_pred, batch["eps"])

    def validate(self, model: nn.Module) -> dict:
        model.eval()
        return evaluate(model, self.sdf, self.schedule, self.data.val, self.val_idx,
                        self.data.norm, self.surface, seed=self.seed)

    @staticmethod
    def progress(metrics: dict) -> str:
        parts = [f"M-RMSE {metrics['m_rmse_cm']:.2f} cm"]
        for name in ("single", "trans_dual", "steady_dual"):
            if f"m_rmse_{name}_cm" in metrics:
                parts.append(f"{name} {metrics[f'm_rmse_{name}_cm']:.2f}")
        parts.append(f"surface {metrics['surface_distance_cm']:.2f} cm")
        return ", ".join(parts)


# --- trained networks back from checkpoints -----------------------------------------------
def load_trained(out_dir: Path, part: str) -> tuple[nn.Module, dict]:
    """(network with EMA weights, in eval mode, on CPU; checkpoint settings)."""
    path = checkpoint.ckpt_path(out_dir, part)
    if not path.exists():
        raise FileNotFoundError(f"{path} missing: train it with `cdm train --part {part}`")
    ckpt = checkpoint.load(path)
    cfg = ckpt["settings"]["config"]
    if part == "sdf":
        zeros = np.zeros((N_LINKS, 3))
        model = LinkSDF(zeros, zeros + 1, cfg["width"], cfg["depth"], cfg["n_freq"])
    elif part == "classifier":
        model = ContactClassifier(ClassifierConfig.from_dict(cfg["classifier"]))
    else:
        model = Denoiser(DenoiserConfig.from_dict(cfg["denoiser"]))
    model.load_state_dict(ckpt["ema"])
    return model.eval(), ckpt["settings"]
