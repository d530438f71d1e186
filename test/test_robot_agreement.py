"""MuJoCo and Pinocchio load the same Gen3 and agree on its kinematics and dynamics."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from cdm_ros.constants import GRAVITY
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.loaders import (
    FT_FORCE_SENSOR,
    FT_TORQUE_SENSOR,
    LINK_NAMES,
    joint_sampling_limits,
    load_mujoco,
    load_pinocchio,
    sensor_slices,
)
from cdm_ros.robot.surface import robot_surface, to_base, to_link

N_CONFIGS = 20


@pytest.fixture(scope="module")
def configs() -> np.ndarray:
    lim = joint_sampling_limits()
    return np.random.default_rng(7).uniform(lim[:, 0], lim[:, 1], size=(N_CONFIGS, 7))


@pytest.fixture(scope="module")
def mj():
    model = load_mujoco()
    return model, mujoco.MjData(model)


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-12))


def _mj_at(mj, q):
    model, data = mj
    data.qpos[:] = q
    data.qvel[:] = 0.0
    mujoco.mj_forward(model, data)
    return model, data


def test_link_poses_agree(configs, mj):
    kin = Kinematics()
    for q in configs:
        model, data = _mj_at(mj, q)
        kin.update(q)
        pos, rot = kin.link_poses()
        for i, name in enumerate(LINK_NAMES):
            b = model.body(name).id
            assert np.max(np.abs(data.xpos[b] - pos[i])) < 1e-9
            assert np.max(np.abs(data.xmat[b].reshape(3, 3) - rot[i])) < 1e-9


def test_mass_matrix_agrees(configs, mj):
    pm, pd = load_pinocchio()
    m_mj = np.zeros((7, 7))
    for q in configs:
        model, data = _mj_at(mj, q)
        mujoco.mj_fullM(model, data, m_mj)
        m_pin = pin.crba(pm, pd, q)
        m_pin = np.triu(m_pin) + np.triu(m_pin, 1).T
        assert _rel(m_mj, m_pin) < 1e-6


def test_gravity_torques_agree(configs, mj):
    pm, pd = load_pinocchio()
    for q in configs:
        _, data = _mj_at(mj, q)
        assert _rel(data.qfrc_bias, pin.computeGeneralizedGravity(pm, pd, q)) < 1e-6


def test_point_jacobians_on_link_surfaces_agree(configs, mj):
    kin = Kinematics()
    surface = robot_surface()
    rng = np.random.default_rng(3)
    jacp = np.zeros((3, 7))
    for q in configs[:8]:
        model, data = _mj_at(mj, q)
        kin.update(q)
        pos, rot = kin.link_poses()
        links, pts_link, _ = surface.sample(20, rng)
        pts = to_base(links, pts_link, pos, rot)
        jac_pin = kin.point_jacobians(links, pts)
        for k in range(len(links)):
            mujoco.mj_jac(model, data, jacp, None, pts[k], model.body(LINK_NAMES[links[k]]).id)
            assert _rel(jacp, jac_pin[k]) < 1e-6


def test_base_ft_at_rest_reads_weight_and_moment_of_arm(configs, mj):
    pm, pd = load_pinocchio()
    total_mass = sum(inertia.mass for inertia in pm.inertias)
    for q in configs[:8]:
        model, data = _mj_at(mj, q)
        # Hold the arm still: joint torques cancel gravity, so every acceleration is zero.
        data.qfrc_applied[:] = data.qfrc_bias
        mujoco.mj_forward(model, data)
        assert np.max(np.abs(data.qacc)) < 1e-8
        pin.forwardKinematics(pm, pd, q)
        mass_moment = sum(inertia.mass * pd.oMi[j].act(inertia.lever)
                          for j, inertia in enumerate(pm.inertias))
        com = mass_moment / total_mass
        force_expected = -total_mass * GRAVITY  # what the mount must push
        torque_expected = np.cross(com, force_expected)
        s = sensor_slices(model)
        f_ft, t_ft = data.sensordata[s[FT_FORCE_SENSOR]], data.sensordata[s[FT_TORQUE_SENSOR]]
        assert _rel(f_ft, force_expected) < 1e-6
        assert np.max(np.abs(t_ft - torque_expected)) < 1e-6 * np.linalg.norm(force_expected)


def test_points_go_to_their_link_frames_and_back(configs):
    """to_link inverts to_base, and is each point's R^T (p - o) of its own link."""
    kin = Kinematics()
    rng = np.random.default_rng(3)
    links = rng.integers(0, 7, 20)
    local = rng.normal(0.0, 0.05, (20, 3))
    kin.update(configs[0])
    pos, rot = kin.link_poses()
    base = to_base(links, local, pos, rot)
    back = to_link(links, base, pos, rot)
    assert np.max(np.abs(back - local)) < 1e-12
    one = np.stack([rot[k].T @ (p - pos[k]) for k, p in zip(links, base)])
    assert np.max(np.abs(back - one)) < 1e-12


def test_kinematics_at_another_configuration_comes_back_even_after_an_error(configs):
    kin = Kinematics()
    kin.update(configs[0])
    pos0, _ = kin.link_poses()
    pos0 = pos0.copy()
    with kin.at(configs[1]):
        assert np.allclose(kin.q, configs[1])
        assert not np.allclose(kin.link_poses()[0], pos0)
    assert np.allclose(kin.q, configs[0]) and np.allclose(kin.link_poses()[0], pos0)
    with pytest.raises(RuntimeError):
        with kin.at(configs[1]):
            raise RuntimeError("inside")
    assert np.allclose(kin.q, configs[0]) and np.allclose(kin.link_poses()[0], pos0)
