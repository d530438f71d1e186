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


def solve3(m: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with m x = b for 3 x 3 systems m (..., 3, 3), b (..., 3), by cofactors (Cramer):
    written out because np.linalg.solve's per-matrix LAPACK call is most of its cost for
    thousands of 3 x 3 systems. For the symmetric positive definite systems of the
    least-squares solves here (a ridge keeps them regular)."""
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    c00, c01, c02 = m11 * m22 - m12 * m21, m02 * m21 - m01 * m22, m01 * m12 - m02 * m11
    c10, c11, c12 = m12 * m20 - m10 * m22, m00 * m22 - m02 * m20, m02 * m10 - m00 * m12
    c20, c21, c22 = m10 * m21 - m11 * m20, m01 * m20 - m00 * m21, m00 * m11 - m01 * m10
    inv_det = 1.0 / (m00 * c00 + m01 * c10 + m02 * c20)
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([(c00 * b0 + c01 * b1 + c02 * b2) * inv_det,
                     (c10 * b0 + c11 * b1 + c12 * b2) * inv_det,
                     (c20 * b0 + c21 * b1 + c22 * b2) * inv_det], axis=-1)
