"""SDF networks f_phi_l (paper eq. 8): per link, signed distance and direction to its surface.

One small MLP per link l maps a point in link l's frame to (d_l, n_l): the signed distance
to the link surface (m, negative inside) and the outward unit normal of the nearest
surface feature (the SDF gradient, continuous across the surface, so easy to fit). The
direction toward the nearest surface point that the paper uses is g_l = -sign(d_l) n_l.

The seven MLPs are evaluated as one batched ensemble (weights stacked on a leading link
axis), so a call is a handful of batched matmuls whatever the number of links.

Inputs are encoded as Fourier features of the point's position u in the link's
training box (link bounding box + `SDF_BOX_MARGIN_M`, scaled to [-1, 1]^3):
sin(w_j u), cos(w_j u), w_j = pi/2 2^j (the lowest is monotone over the box, so no raw
u is needed). ReLU hidden layers: on these shapes they fit distances more accurately
than SiLU for the same steps (docs/eval/settings.md#sdf-activation). Outside the box
the point is clamped to the box and the distance to the box is added: a sane, monotone
far field instead of the periodic extrapolation Fourier features would give.

Frames: `points_base` (..., N, 3), link_pos (..., 7, 3) and link_rot (..., 7, 3, 3) in
base_link (R maps link vectors to base); outputs distance (..., N, 7) m and direction
(..., N, 7, 3) in base_link.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import torch
from torch import nn

from cdm_ros.model.features import sdf_feature_vector
from cdm_ros.observation import N_LINKS

SDF_BOX_MARGIN_M = 0.3
"""The SDF nets are trained in the link's bounding box grown by this much (m)."""


NORMAL_EPS = 1e-12
"""Added to |n|^2 before normalising the normal head's output."""

GAP_EPS_M = 1e-6
"""Smoothing of the point-to-box distance (m), keeps its gradient finite at 0."""


class LinkSDF(nn.Module):
    """Seven SDF MLPs (Fourier features -> `depth` hidden layers of `width` -> (d, n)).

    box_lo, box_hi: (7, 3) corners of each link's training box in its link frame (m).
    n_freq: octaves of Fourier features per coordinate (frequencies pi/2 2^j, j < n_freq,
    over the box scaled to [-1, 1]).
    """

    def __init__(self, box_lo: np.ndarray, box_hi: np.ndarray, width: int = 64,
                 depth: int = 2, n_freq: int = 7) -> None:
        super().__init__()
        self.config = {"width": width, "depth": depth, "n_freq": n_freq}
        lo = torch.as_tensor(np.asarray(box_lo), dtype=torch.float32)
        hi = torch.as_tensor(np.asarray(box_hi), dtype=torch.float32)
        self.register_buffer("box_lo", lo[:, None, :])  # (7, 1, 3)
        self.register_buffer("box_hi", hi[:, None, :])
        self.register_buffer("center", (lo + hi)[:, None, :] / 2)
        self.register_buffer("inv_half", 2 / (hi - lo)[:, None, :])
        freqs = math.pi / 2 * 2.0 ** torch.arange(n_freq).float()
        # phase = u @ fourier + shift: columns (axis, j) for sin, then the same + pi/2 (cos)
        fourier = torch.block_diag(*[freqs[None, :]] * 3)  # (3, 3 n_freq)
        self.register_buffer("fourier", torch.cat([fourier, fourier], dim=1))
        self.register_buffer("shift", torch.cat([torch.zeros(3 * n_freq),
                                                 torch.full((3 * n_freq,), math.pi / 2)]))
        dims = [6 * n_freq, *([width] * depth), 4]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for d_in, d_out in itertools.pairwise(dims):
            w = torch.empty(N_LINKS, d_in, d_out)
            for link_w in w:  # per-link default init of nn.Linear, transposed
                nn.init.kaiming_uniform_(link_w.T, a=math.sqrt(5))
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(torch.zeros(N_LINKS, 1, d_out)))

    def forward_link(self, x_link: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw network in the link frames, inside the box: x (..., 7, N, 3) ->
        signed distance (..., 7, N) m and outward unit normal (..., 7, N, 3)."""
        u = (x_link - self.center) * self.inv_half  # box -> [-1, 1]^3
        h = torch.sin(u @ self.fourier + self.shift)  # (..., 7, N, 6 n_freq)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            h = h @ w + b
            if i < last:
                h = torch.relu(h)
        normal = h[..., 1:]
        normal = normal / torch.sqrt((normal * normal).sum(-1, keepdim=True) + NORMAL_EPS)
        return h[..., 0], normal

    def query_link(self, x_link: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Signed distance (..., 7, N) m and direction toward the surface g (..., 7, N, 3)
        in the link frames, for points x (..., 7, N, 3) anywhere (box clamp applied)."""
        inside = torch.maximum(torch.minimum(x_link, self.box_hi), self.box_lo)
        d_in, normal = self.forward_link(inside)
        # Outside the box (>= 0.3 m from the link): d ~ d(clamped point) + distance to
        # the box, g ~ g(clamped point). Inside, the gap is 0.
        offset = inside - x_link
        gap = torch.sqrt((offset * offset).sum(-1) + GAP_EPS_M**2) - GAP_EPS_M
        return d_in + gap, -torch.sign(d_in)[..., None] * normal

    def forward(self, points_base: torch.Tensor, link_pos: torch.Tensor,
                link_rot: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """points (..., N, 3), link_pos (..., 7, 3), link_rot (..., 7, 3, 3), base_link ->
        distance (..., N, 7) m, direction toward each link (..., N, 7, 3) base_link."""
        # Row vectors: x_link^T = (x - p)^T R, for all links at once.
        x_link = points_base.unsqueeze(-3) @ link_rot - (link_pos.unsqueeze(-2) @ link_rot)
        # The ensemble's matmuls want the link axis first: (7, everything else, 3).
        lead, n = x_link.shape[:-3], x_link.shape[-2]
        flat = x_link.reshape(-1, N_LINKS, n, 3).transpose(0, 1).reshape(N_LINKS, -1, 3)
        d, g_link = self.query_link(flat)  # (7, M), (7, M, 3)
        d = d.reshape(N_LINKS, -1, n).transpose(0, 1).reshape(*lead, N_LINKS, n)
        g_link = g_link.reshape(N_LINKS, -1, n, 3).transpose(0, 1).reshape(*lead, N_LINKS, n, 3)
        g_base = g_link @ link_rot.transpose(-1, -2)
        return d.transpose(-1, -2), g_base.transpose(-2, -3)

    def features(self, points_base: torch.Tensor, link_pos: torch.Tensor,
                 link_rot: torch.Tensor) -> torch.Tensor:
        """The denoiser's pointwise input (..., N, 28) (`features.sdf_feature_vector`)."""
        return sdf_feature_vector(*self(points_base, link_pos, link_rot))


def training_boxes(link_lo: np.ndarray, link_hi: np.ndarray,
                   margin: float = SDF_BOX_MARGIN_M) -> tuple[np.ndarray, np.ndarray]:
    """(7, 3) corners of the training boxes from the link meshes' bounding boxes."""
    return np.asarray(link_lo) - margin, np.asarray(link_hi) + margin
