"""dob_node end to end over DDS: bad input is dropped with throttled warnings, nothing
garbage is published, the observer restarts after a gap, and good data recovers."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState

from cdm_ros.nodes.common import qos
from cdm_ros.nodes.messages import JointStateBuilder, wrench_msg
from cdm_ros.nodes.testing import Probe, start_node, stop_node
from cdm_ros.runtime import topics as T
from cdm_ros.runtime.stamps import stamp_to_ns

MS = 1_000_000
T0 = 5_000 * MS
REST_FT = np.array([0.0, 0.0, 80.3, 0.0, 0.0, 0.0])


@pytest.fixture
def probe():
    p = Probe("dob_bad_input_probe")
    yield p
    p.close()


def test_dob_node_bad_input(tmp_path, probe) -> None:
    counts = tmp_path / "dob.json"
    proc = start_node("cdm_ros.nodes.dob_node", tmp_path / "dob.log",
                      {"count_file": str(counts)})
    try:
        node = probe.node
        pub_js = node.create_publisher(JointState, "/joint_states", qos(1000))
        pub_ft = node.create_publisher(WrenchStamped, "/base_ft", qos(1000))
        out: list[JointState] = []
        wrenches: list[WrenchStamped] = []
        node.create_subscription(JointState, "/external_joint_torque", out.append, qos(1000))
        node.create_subscription(WrenchStamped, "/external_base_wrench", wrenches.append,
                                 qos(1000))
        assert probe.spin_until(
            lambda: pub_js.get_subscription_count() and pub_ft.get_subscription_count()
            and node.count_publishers("/external_joint_torque"), 30.0), \
            "dob_node not discovered:\n" + (tmp_path / "dob.log").read_text()
        probe.spin_for(0.3)
        js = JointStateBuilder()
        q = np.array([0.0, 0.3, 0.0, 1.2, 0.0, 0.5, 0.0])

        def send(k: int, names=T.JOINT_NAMES, position=q, ft=REST_FT, frame="base_link",
                 joints=True, wrench=True) -> None:
            stamp = T0 + k * MS
            if joints:
                msg = js.build(stamp, position, np.zeros(len(position)),
                               np.zeros(len(position)))
                msg.name = list(names)
                pub_js.publish(msg)
                js.msg.name = list(T.JOINT_NAMES)
            if wrench:
                pub_ft.publish(wrench_msg(stamp, ft, frame))

        for k in range(1, 21):
            send(k)
        bad_q = q.copy()
        bad_q[2] = math.nan
        for _ in range(40):  # a burst of NaN: one warning per throttle period
            send(21, position=bad_q, wrench=False)
        send(21, joints=False)
        send(22, names=[*T.JOINT_NAMES[:6], "gripper"])  # wrong name
        pub_js.publish(js.build(T0 + 23 * MS, q[:6], q, q))  # 6 positions for 7 names
        send(23, joints=False, frame="ft_sensor_link")  # F/T not in base_link
        send(24, names=T.JOINT_NAMES[:6], position=q[:6],  # 6 joints
             ft=np.array([0, 0, math.inf, 0, 0, 0]))
        for k in range(25, 31):
            send(k)
        send(28)  # out of order (both topics)
        for k in range(31, 35):
            send(k)
        send(35, wrench=False)  # its /base_ft partner is lost
        send(36)
        send(35, joints=False)  # late: older than the stream's last sample
        for k in range(37, 41):
            send(k)
        for k in range(60, 81):  # a 20 ms gap, then good data again
            send(k)
        expected = [*range(1, 21), *range(25, 35), *range(36, 41), *range(60, 81)]
        assert probe.spin_until(lambda: len(out) >= len(expected), 20.0), \
            (len(out), (tmp_path / "dob.log").read_text())
        probe.spin_for(0.3)
        stamps = [(stamp_to_ns(m.header.stamp) - T0) // MS for m in out]
        assert stamps == expected
        assert [(stamp_to_ns(m.header.stamp) - T0) // MS for m in wrenches] == expected
        for m in out:
            assert list(m.name) == list(T.JOINT_NAMES) and len(m.effort) == 7
            assert np.all(np.isfinite(m.effort)) and len(m.position) == 0
        for m in wrenches:
            assert m.header.frame_id == "base_link"
            f = m.wrench.force
            assert np.isfinite([f.x, f.y, f.z]).all()
        assert proc.poll() is None, "dob_node died"
    finally:
        status = stop_node(proc)
    log = (tmp_path / "dob.log").read_text()
    assert status == 0, log
    for reason in ("non_finite", "joint_names", "field_length", "frame_id", "out_of_order"):
        assert f"dropped ({reason})" in log, (reason, log)
    assert "gap of 20.0 ms in the input stream: observer restarted" in log
    assert log.count("/joint_states: dropped (non_finite)") == 1, "warnings not throttled"
    final = json.loads(counts.read_text())
    rejected = {k.split(".", 1)[1]: v for k, v in final["final"].items()
                if k.startswith("rejected.")}
    assert rejected["non_finite"] == 41 and rejected["joint_names"] == 2
    assert rejected["field_length"] == 1
    assert rejected["frame_id"] == 1 and rejected["out_of_order"] == 3
    assert final["final"]["stream_gaps"] == 1 and final["final"]["observer_restarts"] == 2
    assert final["published"]["/external_joint_torque"] == len(expected)
