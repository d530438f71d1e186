"""Network inputs built from the observation, NumPy only (training and runtime share them).

- `quat_to_rotation`: the observation's link quaternions -> the rotation matrices that
  `sdf.onnx` takes.
- `sdf_feature_vector`: `sdf.onnx`'s outputs -> the per-point SDF features (B, P, 28)
  that `denoiser.onnx` takes (the pointwise FiLM input of the paper's denoiser figure).

Torch-free, so the runtime imports these instead of re-deriving the layouts.
"""

from __future__ import annotations

import numpy as np

from cdm_ros.observation import N_LINKS

SDF_FEATURE_DIM = 4 * N_LINKS
"""Per point: for each link l = 0..6, (d_l, g_l): signed distance (m, negative inside)
and the unit vector toward link l's nearest surface point (base_link), link-major."""


def quat_to_rotation(quat: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of (w, x, y, z) quaternions (..., 4), normalised first.

    R maps link-frame vectors to base_link: v_base = R @ v_link. Keeps the input dtype.
    """
    q = np.asarray(quat)
    u = q.astype(np.float64) / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(u, -1, 0)
    rot = np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], axis=-1)
    return rot.reshape((*q.shape[:-1], 3, 3)).astype(q.dtype)


def sdf_feature_vector(distance: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """(..., 28) features from distance (..., 7) m and direction (..., 7, 3) base_link.

    Layout: [d_0, g_0x, g_0y, g_0z, d_1, g_1x, ...]. Works on NumPy arrays and (the
    same expression) on torch tensors.
    """
    stacked = _concat([distance[..., None], direction], axis=-1)  # (..., 7, 4)
    return stacked.reshape((*stacked.shape[:-2], SDF_FEATURE_DIM))


def _concat(parts: list, axis: int):
    if not isinstance(parts[0], np.ndarray):  # a torch tensor
        import torch

        return torch.cat(parts, dim=axis)
    return np.concatenate(parts, axis=axis)
