"""Contact-state classifier g_psi(O) (paper, "Contact state classifier").

An MLP on the observation's global features (`observation.global_features`, (B, 843))
giving 2 logits: 0 single contact, 1 dual contact (trans_dual and steady_dual alike).
Trained with cross-entropy. At run time it decides whether the latest samples become
the historical result X_hat_Ts (Algorithm 2: only after a single-contact window).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from cdm_ros.model.layers import mlp
from cdm_ros.observation import GLOBAL_FEATURE_DIM

CLASS_NAMES: tuple[str, ...] = ("single", "dual")
"""Meaning of the logits, in order."""


@dataclass
class ClassifierConfig:
    hidden: tuple[int, ...] = (512, 256)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ClassifierConfig:
        return cls(hidden=tuple(d["hidden"]))


class ContactClassifier(nn.Module):
    """global_features (B, 843) -> logits (B, 2) over CLASS_NAMES."""

    def __init__(self, config: ClassifierConfig | None = None) -> None:
        super().__init__()
        self.config = config or ClassifierConfig()
        self.net = mlp([GLOBAL_FEATURE_DIM, *self.config.hidden, len(CLASS_NAMES)])

    def forward(self, global_features: torch.Tensor) -> torch.Tensor:
        return self.net(global_features)
