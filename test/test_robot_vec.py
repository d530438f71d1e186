"""The written-out vector helpers (cdm_ros/robot/vec.py) agree with numpy's general ones."""

from __future__ import annotations

import numpy as np

from cdm_ros.robot.vec import cross, skew, solve3


def test_solve3_matches_numpy_on_symmetric_positive_definite_batches():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(4, 50, 3, 3))
    m = a @ a.swapaxes(-1, -2) + 1e-3 * np.eye(3)  # down to condition ~1e4
    b = rng.normal(size=(4, 50, 3))
    want = np.linalg.solve(m, b[..., None])[..., 0]
    np.testing.assert_allclose(solve3(m, b), want, rtol=1e-8, atol=1e-10)


def test_cross_and_skew_agree_with_numpy():
    rng = np.random.default_rng(1)
    u, v = rng.normal(size=(2, 20, 3))
    np.testing.assert_allclose(cross(u, v), np.cross(u, v), atol=1e-15)
    np.testing.assert_allclose((skew(u) @ v[..., None])[..., 0], np.cross(u, v), atol=1e-15)
