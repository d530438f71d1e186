"""Contacts remembered from history (cdm_ros/inference/tracked.py)."""

from __future__ import annotations

import numpy as np

from cdm_ros.inference.tracked import Anchor, force_jump
from cdm_ros.robot.kinematics import Kinematics


def test_anchor_moves_with_its_link():
    kin = Kinematics()
    q = np.zeros(7)
    kin.update(q)
    pos, rot = kin.link_poses()
    point = pos[5] + rot[5] @ np.array([0.0, 0.05, -0.05])
    anchor = Anchor.from_base(kin, 5, point)
    q2 = q.copy()
    q2[2] = 0.7
    kin.update(q2)
    pos2, rot2 = kin.link_poses()
    expected = pos2[5] + rot2[5] @ anchor.point_link
    assert np.allclose(expected, pos2[5] + rot2[5] @ np.array([0.0, 0.05, -0.05]))
    assert not np.allclose(expected, point, atol=1e-3)


def test_force_jump_compares_with_the_remembered_force_grown_by_its_age():
    kin = Kinematics()
    kin.update(np.zeros(7))
    old = Anchor.from_base(kin, 6, np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 10.0]), 0.1)
    new = Anchor.from_base(kin, 6, np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 12.0]), 0.1)
    assert force_jump(old, new, 10.0)  # 2 N against a std of 0.14 N: a jump
    assert not force_jump(old.aged(0.5), new, 10.0)  # 0.5 s at 10 N/s: 5 N std, no jump
    assert not force_jump(old, new, None)  # without the prior nothing is a jump
    assert not force_jump(old, Anchor(6, new.point_link), 10.0)  # nor without a force
