"""Eq. (1) and its derivative with respect to the contact point."""

from __future__ import annotations

import numpy as np

from cdm_ros.robot.contact_wrench import (
    BASE_F,
    BASE_T,
    JTS,
    contact_wrench,
    wrench_point_derivative,
)
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.loaders import joint_sampling_limits
from cdm_ros.robot.surface import robot_surface, to_base


def _setup(seed: int = 0):
    rng = np.random.default_rng(seed)
    lim = joint_sampling_limits()
    kin = Kinematics()
    kin.update(rng.uniform(lim[:, 0], lim[:, 1]))
    pos, rot = kin.link_poses()
    links, pts, _ = robot_surface().sample(6, rng)
    return kin, links, to_base(links, pts, pos, rot), rng.normal(0, 10, (6, 3))


def test_base_rows_are_total_force_and_moment_about_the_origin():
    kin, links, points, forces = _setup()
    w = contact_wrench(kin, links, points, forces)
    assert np.allclose(w[BASE_F], forces.sum(0))
    assert np.allclose(w[BASE_T], np.cross(points, forces).sum(0))


def test_joint_rows_equal_virtual_work_of_the_forces():
    kin, links, points, forces = _setup(1)
    w = contact_wrench(kin, links, points, forces)
    jac = kin.point_jacobians(links, points)
    assert np.allclose(w[JTS], np.einsum("nij,ni->j", jac, forces))


def test_point_derivative_matches_finite_differences():
    kin, links, points, forces = _setup(2)
    analytic = wrench_point_derivative(kin, links, points, forces)
    h = 1e-6
    for i in range(len(links)):
        for axis in range(3):
            dp = np.zeros(3)
            dp[axis] = h
            plus = contact_wrench(kin, links[i:i + 1], points[i:i + 1] + dp, forces[i:i + 1])
            minus = contact_wrench(kin, links[i:i + 1], points[i:i + 1] - dp, forces[i:i + 1])
            assert np.allclose((plus - minus) / (2 * h), analytic[i, :, axis], atol=1e-6)
