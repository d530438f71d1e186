"""Input validation of the nodes (ROS-free): names, lengths, NaN/Inf, frames, stamp order."""

from __future__ import annotations

from types import SimpleNamespace as NS

import numpy as np
import pytest

from cdm_ros.runtime.topics import JOINT_NAMES
from cdm_ros.runtime.validation import (
    REASONS,
    InputRejected,
    JointStateReader,
    PhysicalBounds,
    StreamClock,
    StreamClocks,
    header_stamp_ns,
    read_wrench,
    require_frame,
)


def joint_state(names=JOINT_NAMES, position=None, velocity=None, effort=None, sec=1, nsec=0):
    n = len(names)
    return NS(header=NS(stamp=NS(sec=sec, nanosec=nsec), frame_id=""), name=list(names),
              position=np.arange(n, dtype=float) if position is None else position,
              velocity=np.zeros(n) if velocity is None else velocity,
              effort=np.ones(n) if effort is None else effort)


def wrench(frame="base_link", values=(1.0, 2.0, 3.0, 0.1, 0.2, 0.3)):
    f = NS(x=values[0], y=values[1], z=values[2])
    t = NS(x=values[3], y=values[4], z=values[5])
    return NS(header=NS(stamp=NS(sec=1, nanosec=5), frame_id=frame), wrench=NS(force=f, torque=t))


def rejected(reason: str, fn, *args):
    with pytest.raises(InputRejected) as info:
        fn(*args)
    assert info.value.reason == reason and reason in REASONS
    return info.value


def test_joint_state_read_in_canonical_order() -> None:
    reader = JointStateReader()
    q, qd, tau = reader.read(joint_state())
    np.testing.assert_array_equal(q, np.arange(7.0))
    np.testing.assert_array_equal(qd, np.zeros(7))
    np.testing.assert_array_equal(tau, np.ones(7))
    # Reordered names (and an extra gripper joint) are matched by name.
    names = ["gripper", *reversed(JOINT_NAMES)]
    msg = joint_state(names, position=np.array([9.0, *range(6, -1, -1)]))
    np.testing.assert_array_equal(reader.read(msg, ("position",))[0], np.arange(7.0))


def test_joint_state_bad_names_lengths_and_values() -> None:
    reader = JointStateReader()
    err = rejected("joint_names", reader.read, joint_state(JOINT_NAMES[:6]))
    assert "joint_7" in str(err)
    rejected("joint_names", reader.read, joint_state([*JOINT_NAMES[:6], "joint_1"]))
    rejected("joint_names", reader.read, joint_state([f"j{i}" for i in range(7)]))
    rejected("field_length", reader.read, joint_state(effort=np.ones(6)))
    rejected("field_length", reader.read, joint_state(velocity=np.zeros(0)))
    for bad in (np.nan, np.inf, -np.inf):
        q = np.zeros(7)
        q[3] = bad
        rejected("non_finite", reader.read, joint_state(position=q))
    # Only the fields asked for are checked (cdm_node needs positions only).
    assert reader.read(joint_state(effort=np.full(7, np.nan)), ("position",))[0].shape == (7,)


def test_wrench_frame_and_values() -> None:
    np.testing.assert_array_equal(read_wrench(wrench()), [1, 2, 3, 0.1, 0.2, 0.3])
    rejected("frame_id", read_wrench, wrench("ft_sensor_link"))
    cloud = NS(header=NS(frame_id="world"))
    assert "cloud in frame 'world'" in str(rejected("frame_id", require_frame, cloud,
                                                    "base_link", "cloud"))
    require_frame(NS(header=NS(frame_id="base_link")))
    rejected("non_finite", read_wrench, wrench(values=(1, np.nan, 3, 0, 0, 0)))


def test_stamps() -> None:
    assert header_stamp_ns(joint_state(sec=2, nsec=7)) == 2_000_000_007
    rejected("zero_stamp", header_stamp_ns, joint_state(sec=0, nsec=0))
    clock = StreamClock(restart_s=1.0)
    assert clock.check(10_000_000) is False
    assert clock.check(11_000_000) is False
    rejected("out_of_order", clock.check, 11_000_000)  # duplicate
    rejected("out_of_order", clock.check, 5_000_000)  # 6 ms back
    assert clock.last_ns == 11_000_000
    # A jump back of more than restart_s is a restarted source, accepted.
    assert clock.check(11_000_000 + 5_000_000_000) is False
    assert clock.check(1_000_000) is True
    assert clock.check(2_000_000) is False


def test_a_restart_of_one_stream_restarts_every_clock() -> None:
    clocks = StreamClocks(("q", "wrench"), restart_s=1.0)
    assert clocks.check("q", 5_000_000_000) is False
    assert clocks.check("wrench", 5_000_000_000) is False
    rejected("out_of_order", clocks.check, "wrench", 4_900_000_000)
    assert clocks.check("q", 1_000_000) is True  # the source restarted
    # the other stream's old last stamp is forgotten: its new stamps are accepted
    assert clocks.check("wrench", 1_000_000) is False
    rejected("out_of_order", clocks.check, "q", 1_000_000)



def test_physical_bounds() -> None:
    """Defaults: 2 x the Gen3 actuator limits (105 / 52 N m), 1000 N, 300 N m."""
    b = PhysicalBounds.for_gen3()
    np.testing.assert_allclose(b.joint_torque_nm, [210, 210, 210, 210, 104, 104, 104])
    assert (b.force_n, b.torque_nm) == (1000.0, 300.0)
    tau = np.array([200.0, -209.0, 0, 0, 100.0, -103.0, 0])
    np.testing.assert_array_equal(b.check_joint_torque(tau), tau)
    tau[5] = -105.0  # joint_6: a small actuator
    assert "joint_6" in str(rejected("out_of_bounds", b.check_joint_torque, tau))
    ok = np.array([600.0, 0.0, 790.0, 0.0, 200.0, -220.0])  # |F| 992 N, |T| 297 N m
    np.testing.assert_array_equal(b.check_wrench(ok), ok)
    err = rejected("out_of_bounds", b.check_wrench, np.array([600.0, 0, 810.0, 0, 0, 0]))
    assert "|F_ext| is 1008.0 N, above 1000 N" in str(err)
    err = rejected("out_of_bounds", b.check_wrench, np.array([0, 0, 0, 0, 250.0, -170.0]))
    assert "|T_ext|" in str(err)
    assert PhysicalBounds.for_gen3(1.0, 50.0, 5.0).joint_torque_nm[0] == 105.0
    for bad in ((np.ones(6),), (np.ones(7), 0.0), (-np.ones(7),)):
        with pytest.raises(ValueError):
            PhysicalBounds(*bad)
