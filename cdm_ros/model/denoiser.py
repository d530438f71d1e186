"""The denoiser eps_theta(X^[k], O, X_hat_Ts, k) (paper, "Neural network model").

Split in two so that the runtime computes the conditioning once per inference and runs
only the per-step part `DDIM_STEPS` times:

    cond = encode(global_features (B, 843), history (B, P_h, 3))         once
    eps  = step(x_k (B, P, 3), sdf_feat (B, P, 28), cond (B, C), k (B,))  per DDIM step

All points are in normalised coordinates (`Normalization.normalize_points`); sdf_feat is
`features.sdf_feature_vector` of the SDF nets at the points' de-normalised (metres,
base_link) positions; k is the integer diffusion step 1..K.

encode: cond = MLP([MLP(global_features), PointNet(history)]), where the PointNet is a
per-point MLP followed by mean + max pooling over the P_h history points (order-free,
any P_h).

step: an MLP U-Net over points. Each point goes through the same blocks, independently
of the other points (points are i.i.d. samples of the posterior given O and X_hat_Ts):

    in -> down[0] -> ... -> down[-1] -> up[-1] -> ... -> up[0] -> out (eps, 3)
          (widths[0])    (widths[-1])  (widths[-1])   (widths[0])
    skip connections: up[i] takes cat(previous output, down[i]'s output)

Every block is h <- SiLU(FiLM_global(FiLM_point(h W))) with
    FiLM_point: h * gamma_p + beta_p, (gamma_p, beta_p) = Linear(SDF features of the point,
                [d_l / 0.2 m, tanh(d_l / 1 cm), g_l] per link: the tanh channel makes
                millimetres near a surface visible)
    FiLM_global: h * gamma_g + beta_g, (gamma_g, beta_g) = Linear(SiLU(cond + t(k)))
as in the paper's network figure. The two affine maps compose to one,
h * (gamma_p gamma_g) + (beta_p gamma_g + beta_g), which is how it is computed: the
FiLM parameters of all blocks come from a few matmuls per step and the block linears
need no bias (beta is one), so the exported graph stays small: ONNX Runtime pays about
2 microseconds per node, as much as the arithmetic of a 128-wide layer on 64 points.
`use_sdf=False` drops FiLM_point (Experiment #2 ablation): gamma_p = 1, beta_p = 0, and
there is no sdf_feat input.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from cdm_ros.model.features import SDF_FEATURE_DIM
from cdm_ros.model.layers import FourierFeatures, TimestepEmbedding, mlp
from cdm_ros.observation import GLOBAL_FEATURE_DIM, N_LINKS

SDF_FINE_SCALE_M = 0.01
"""tanh(d / this) is the 'near the surface' channel of each link's distance (m)."""

SDF_COARSE_SCALE_M = 0.2
"""d / this is the coarse channel (m): ~1 over the robot's size."""


@dataclass
class DenoiserConfig:
    """Sizes of the denoiser (saved in checkpoints and the model card)."""

    widths: tuple[int, ...] = (128, 64)
    """U-Net widths, outermost first: down blocks at widths[0], ..., widths[-1], then up
    blocks at widths[-1], ..., widths[0]."""
    cond_dim: int = 256
    """C, the conditioning vector's size."""
    obs_hidden: tuple[int, ...] = (512, 512)
    """Hidden widths of the MLP on the observation's global features."""
    history_hidden: tuple[int, ...] = (32, 64)
    """Per-point widths of the history PointNet (pooled to 2 x the last one)."""
    point_freqs: int = 8
    """Octaves of Fourier features of a point's normalised position (finest wavelength
    2 point_scale / 2^7 = 0.06 normalised units, about 1.3 cm)."""
    point_scale: float = 4.0
    """Normalised positions are divided by this before the Fourier features."""
    time_dim: int = 64
    """Size of the sinusoidal embedding of k."""
    use_sdf: bool = True
    """False: no pointwise FiLM and no SDF input (paper, Experiment #2)."""

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> DenoiserConfig:
        d = dict(d)
        for key in ("widths", "obs_hidden", "history_hidden"):
            d[key] = tuple(d[key])
        return cls(**d)


class PointFiLM(nn.Module):
    """Per point (gamma_p, beta_p) (B, P, F) each, from its SDF features (B, P, 28)."""

    def __init__(self, film_dim: int) -> None:
        super().__init__()
        # Slot 4 l of the 28 features is d_l (features.sdf_feature_vector's layout).
        self.register_buffer("distance_slots", torch.arange(N_LINKS) * 4)
        coarse = torch.ones(SDF_FEATURE_DIM)
        coarse[self.distance_slots] = 1 / SDF_COARSE_SCALE_M
        self.register_buffer("coarse_scale", coarse)
        self.gamma = nn.Linear(SDF_FEATURE_DIM + N_LINKS, film_dim)
        self.beta = nn.Linear(SDF_FEATURE_DIM + N_LINKS, film_dim)

    def forward(self, sdf_feat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        near = torch.tanh(sdf_feat[..., self.distance_slots] / SDF_FINE_SCALE_M)
        enc = torch.cat([sdf_feat * self.coarse_scale, near], dim=-1)
        return self.gamma(enc), self.beta(enc)


def _init_film(gamma: nn.Linear, beta: nn.Linear) -> None:
    """A FiLM that starts near identity: gamma ~ 1, beta ~ 0 (small weights)."""
    for lin, bias in ((gamma, 1.0), (beta, 0.0)):
        nn.init.normal_(lin.weight, std=1e-3)
        nn.init.constant_(lin.bias, bias)


class Denoiser(nn.Module):
    """eps_theta split into `encode` (once per inference) and `step` (per DDIM step)."""

    def __init__(self, config: DenoiserConfig | None = None) -> None:
        super().__init__()
        cfg = self.config = config or DenoiserConfig()
        c = cfg.cond_dim
        # --- encoder: observation MLP + history PointNet -> cond (B, C)
        self.obs_mlp = mlp([GLOBAL_FEATURE_DIM, *cfg.obs_hidden, c])
        self.history_mlp = mlp([3, *cfg.history_hidden], out_activation=True)
        self.cond_mlp = mlp([c + 2 * cfg.history_hidden[-1], c, c])
        # --- step: U-Net blocks (in -> out features), down then up
        w = list(cfg.widths)
        down = [(w[0], w[0])] + [(w[i - 1], w[i]) for i in range(1, len(w))]
        up = [(w[i] + w[min(i + 1, len(w) - 1)], w[i]) for i in reversed(range(len(w)))]
        self.block_io = down + up
        self.n_down = len(down)
        self.point_fourier = FourierFeatures(3, cfg.point_freqs, cfg.point_scale)
        self.in_proj = nn.Linear(self.point_fourier.out_dim, w[0])
        self.blocks = nn.ModuleList(nn.Linear(i, o, bias=False) for i, o in self.block_io)
        self.out_proj = nn.Linear(w[0], 3)
        # --- FiLM parameters of all blocks at once: F = sum of the block widths
        self.film_sizes = [o for _, o in self.block_io]
        film_dim = sum(self.film_sizes)
        self.time_embed = TimestepEmbedding(cfg.time_dim)
        self.time_mlp = mlp([cfg.time_dim, c, c])
        self.global_gamma = nn.Linear(c, film_dim)
        self.global_beta = nn.Linear(c, film_dim)
        _init_film(self.global_gamma, self.global_beta)
        self.point_film = PointFiLM(film_dim) if cfg.use_sdf else None
        if self.point_film is not None:
            _init_film(self.point_film.gamma, self.point_film.beta)

    @property
    def cond_dim(self) -> int:
        return self.config.cond_dim

    def encode(self, global_features: torch.Tensor, history: torch.Tensor) -> torch.Tensor:
        """global_features (B, 843), history X_hat_Ts (B, P_h, 3) normalised -> cond (B, C)."""
        h = self.history_mlp(history)  # (B, P_h, H)
        pooled = torch.cat([h.mean(dim=1), h.amax(dim=1)], dim=-1)
        return self.cond_mlp(torch.cat([self.obs_mlp(global_features), pooled], dim=-1))

    def film(self, sdf_feat: torch.Tensor | None, cond: torch.Tensor, k: torch.Tensor
             ) -> tuple[torch.Tensor, torch.Tensor]:
        """gamma, beta of all blocks: (B, P, F), or (B, 1, F) without SDF features."""
        emb = nn.functional.silu(cond + self.time_mlp(self.time_embed(k)))
        gamma = self.global_gamma(emb)[:, None, :]  # the same for every point
        beta = self.global_beta(emb)[:, None, :]
        if self.point_film is None:
            return gamma, beta
        if sdf_feat is None:
            raise ValueError("this denoiser uses SDF features: pass sdf_feat")
        gamma_p, beta_p = self.point_film(sdf_feat)
        # FiLM_global(FiLM_point(h)) = h * (gamma_p gamma) + (beta_p gamma + beta)
        return gamma_p * gamma, beta_p * gamma + beta

    def step(self, x_k: torch.Tensor, sdf_feat: torch.Tensor | None, cond: torch.Tensor,
             k: torch.Tensor) -> torch.Tensor:
        """x_k (B, P, 3) normalised, sdf_feat (B, P, 28) or None, cond (B, C), k (B,)
        -> predicted noise eps (B, P, 3)."""
        gamma, beta = self.film(sdf_feat, cond, k)
        gammas = gamma.split(self.film_sizes, dim=-1)
        betas = beta.split(self.film_sizes, dim=-1)
        h = nn.functional.silu(self.in_proj(self.point_fourier(x_k)))
        skips = []
        for i, block in enumerate(self.blocks):
            if i >= self.n_down:  # up blocks also take the matching down block's output
                h = torch.cat([h, skips.pop()], dim=-1)
            out = nn.functional.silu(block(h) * gammas[i] + betas[i])
            h = h + out if i == 0 else out  # residual where the sizes always match
            if i < self.n_down:
                skips.append(h)
        return self.out_proj(h)

    def forward(self, global_features: torch.Tensor, history: torch.Tensor,
                x_k: torch.Tensor, sdf_feat: torch.Tensor | None,
                k: torch.Tensor) -> torch.Tensor:
        """eps_theta(X^[k], O, X_hat_Ts, k) in one call (training)."""
        return self.step(x_k, sdf_feat, self.encode(global_features, history), k)
