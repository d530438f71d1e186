"""The Cramer-Rao bound behaves as the Fisher information says it must."""

from __future__ import annotations

import numpy as np

from cdm_ros.eval.crlb import location_bound
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.loaders import joint_sampling_limits
from cdm_ros.robot.surface import robot_surface, to_base
from cdm_ros.robot.vec import tangent_basis
from cdm_ros.sim.sensors import DEFAULT_NOISE, SensorNoise


def _contact(seed: int):
    rng = np.random.default_rng(seed)
    lim = joint_sampling_limits()
    kin = Kinematics()
    kin.update(rng.uniform(lim[:, 0], lim[:, 1]))
    pos, rot = kin.link_poses()
    links, pts, nrm = robot_surface().sample(1, rng)
    point = to_base(links, pts, pos, rot)[0]
    normal = to_base(links, nrm, pos, rot, points=False)[0]
    return kin, int(links[0]), point, normal, -15.0 * normal


def test_tangent_basis_is_orthonormal_and_tangent():
    n = np.array([0.3, -0.4, 0.866])
    n /= np.linalg.norm(n)
    t = tangent_basis(n)
    assert np.allclose(t @ t.T, np.eye(2)) and np.allclose(t @ n, 0.0)


def test_bound_scales_with_noise_and_window_length():
    kin, link, point, normal, force = _contact(0)
    base = location_bound(kin, link, point, normal, force)
    doubled = SensorNoise(*(2 * np.array([DEFAULT_NOISE.joint_torque_nm,
                                          DEFAULT_NOISE.base_force_n,
                                          DEFAULT_NOISE.base_torque_nm])))
    assert np.isclose(location_bound(kin, link, point, normal, force, doubled), 2 * base)
    assert np.isclose(location_bound(kin, link, point, normal, force, samples=15), 2 * base)


def test_bound_shrinks_with_a_stronger_push():
    kin, link, point, normal, force = _contact(1)
    weak = location_bound(kin, link, point, normal, force)
    strong = location_bound(kin, link, point, normal, 2 * force)
    assert np.isclose(strong, weak / 2, rtol=1e-6)


def test_bound_is_millimetric_for_the_simulated_sensors():
    bounds = [location_bound(*_contact(seed)) for seed in range(20)]
    assert 1e-4 < np.median(bounds) < 5e-3  # 0.1 mm .. 5 mm for a 15 N push
