"""Small vector helpers shared by the kinematics, eq. (1) and the solvers.

Row-wise over leading axes. Written out because np.cross has a fixed cost per call that
dominates at the sizes used here, a few to a few hundred vectors
(docs/eval/settings.md#written-out-vector-helpers).
"""

from __future__ import annotations

import numpy as np


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis (broadcasting)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def skew(v: np.ndarray) -> np.ndarray:
    """(..., 3, 3) cross-product matrices of vectors (..., 3): skew(a) b = a x b."""
    v = np.asarray(v, dtype=float)
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def tangent_basis(normal: np.ndarray) -> np.ndarray:
    """Orthonormal tangents (..., 2, 3) of unit normals (..., 3)."""
    n = normal / np.linalg.norm(normal, axis=-1, keepdims=True)
    use_y = np.abs(n[..., :1]) >= 0.9  # pick a helper axis not parallel to n
    helper = np.where(use_y, [0.0, 1.0, 0.0], [1.0, 0.0, 0.0])
    t1 = cross(n, helper)
    t1 /= np.linalg.norm(t1, axis=-1, keepdims=True)
    return np.stack([t1, cross(n, t1)], axis=-2)


def quat_wxyz(rot: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions (w, x, y, z), w >= 0, of rotation matrices (N, 3, 3)."""
    m = rot
    w = np.sqrt(np.maximum(0.0, 1.0 + m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2])) / 2
    x = np.sqrt(np.maximum(0.0, 1.0 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2])) / 2
    y = np.sqrt(np.maximum(0.0, 1.0 - m[:, 0, 0] + m[:, 1, 1] - m[:, 2, 2])) / 2
    z = np.sqrt(np.maximum(0.0, 1.0 - m[:, 0, 0] - m[:, 1, 1] + m[:, 2, 2])) / 2
    x = np.copysign(x, m[:, 2, 1] - m[:, 1, 2])
    y = np.copysign(y, m[:, 0, 2] - m[:, 2, 0])
    z = np.copysign(z, m[:, 1, 0] - m[:, 0, 1])
    q = np.stack([w, x, y, z], axis=1)
    return q / np.linalg.norm(q, axis=1, keepdims=True)
