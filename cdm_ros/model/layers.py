"""Small building blocks shared by the networks: MLPs and Fourier-feature encodings."""

from __future__ import annotations

import itertools
import math

import torch
from torch import nn


def mlp(dims: list[int], out_activation: bool = False) -> nn.Sequential:
    """Linear layers dims[0] -> ... -> dims[-1] with SiLU between (and at the end if asked)."""
    layers: list[nn.Module] = []
    for i, (d_in, d_out) in enumerate(itertools.pairwise(dims)):
        layers.append(nn.Linear(d_in, d_out))
        if i < len(dims) - 2 or out_activation:
            layers.append(nn.SiLU())
    return nn.Sequential(*layers)


class FourierFeatures(nn.Module):
    """x (..., D) -> [x, sin(w_j x), cos(w_j x)] (..., D (1 + 2 n_freq)), w_j = pi 2^j / scale.

    Axis-aligned octaves (Tancik et al. 2020): the finest wavelength is
    2 scale / 2^(n_freq - 1), which sets how finely a small MLP can resolve positions.
    Computed as sin(x W + phi) with cos = sin(. + pi/2): one matmul and one sin, which
    keeps the exported graph small.
    """

    def __init__(self, d_in: int, n_freq: int, scale: float = 1.0) -> None:
        super().__init__()
        freqs = math.pi * 2.0 ** torch.arange(n_freq).float() / scale
        w = torch.zeros(d_in, d_in * n_freq)
        for axis in range(d_in):  # column axis * n_freq + j holds w_j for that axis
            w[axis, axis * n_freq:(axis + 1) * n_freq] = freqs
        self.register_buffer("weight", torch.cat([w, w], dim=1))
        n = d_in * n_freq
        self.register_buffer("phase", torch.cat([torch.zeros(n), torch.full((n,), math.pi / 2)]))
        self.out_dim = d_in * (1 + 2 * n_freq)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat([x, torch.sin(x @ self.weight + self.phase)], dim=-1)


class TimestepEmbedding(nn.Module):
    """Diffusion step k (B,) -> sinusoidal embedding (B, dim) (Vaswani et al.; DDPM).

    [sin(k f_i), cos(k f_i)] with f_i = 1 / 10000^(i / (dim/2)), over the integer k.
    """

    def __init__(self, dim: int) -> None:
        super().__init__()
        half = dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half) / half)
        self.register_buffer("freqs", torch.cat([freqs, freqs]))
        self.register_buffer("phase", torch.cat([torch.zeros(half),
                                                 torch.full((half,), math.pi / 2)]))

    def forward(self, k: torch.Tensor) -> torch.Tensor:
        return torch.sin(k.float()[:, None] * self.freqs + self.phase)
