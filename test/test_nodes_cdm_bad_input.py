"""cdm_node end to end over DDS with bad input: nothing is published from it, the node
keeps running, and it publishes again once a full window of good data has arrived.

The inputs are a simulated contact with its DOB estimate computed offline, published by
the test as dob_node would. Needs exported models (skips, saying so, without any).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import Int8
from visualization_msgs.msg import MarkerArray

from cdm_ros.estimation.dob import DisturbanceObserver
from cdm_ros.nodes.common import qos
from cdm_ros.nodes.messages import JointStateBuilder, wrench_msg
from cdm_ros.nodes.testing import Probe, find_models, start_node, stop_node
from cdm_ros.runtime import topics as T
from cdm_ros.runtime.pointcloud import unpack_xyz
from cdm_ros.runtime.stamps import stamp_to_ns
from cdm_ros.sim.stream import SimStream

MS = 1_000_000
T0 = 9_000 * MS
GOOD_A, BAD, GOOD_C = range(0, 120), range(120, 180), range(180, 300)


def test_cdm_node_bad_input(tmp_path) -> None:
    model_dir, why_not = find_models()
    if model_dir is None:
        pytest.skip(why_not)
    seg = next(s for s in SimStream(seed=4, scenarios=1, pause_s=0.0).segments())
    w = DisturbanceObserver().run(seg.q, seg.qd, seg.tau_joint, seg.wrench_mount)
    proc = start_node("cdm_ros.nodes.cdm_node", tmp_path / "cdm.log",
                      {"model_dir": model_dir})
    probe = Probe("cdm_bad_input_probe")
    try:
        node = probe.node
        pubs = {name: node.create_publisher(t, name, qos(1000)) for name, t in (
            ("/joint_states", JointState), ("/external_joint_torque", JointState),
            ("/external_base_wrench", WrenchStamped))}
        states, clouds, markers = [], [], []
        node.create_subscription(Int8, "/contact_state", states.append, qos(100))
        node.create_subscription(PointCloud2, "/contact_samples", clouds.append, qos(100))
        node.create_subscription(MarkerArray, "/contact_markers", markers.append, qos(100))
        assert probe.spin_until(lambda: all(p.get_subscription_count() for p in pubs.values())
                                and node.count_publishers("/contact_samples"), 60.0), \
            (tmp_path / "cdm.log").read_text()
        js, tau = JointStateBuilder(), JointStateBuilder()

        def send(k: int, bad: bool) -> None:
            stamp = T0 + k * MS
            q = seg.q[k].copy()
            msg = js.build(stamp, q, seg.qd[k], seg.tau_joint[k])
            if bad:  # wrong joint names on one topic, NaN on another
                msg.name = [*T.JOINT_NAMES[:6], "gripper"]
            pubs["/joint_states"].publish(msg)
            js.msg.name = list(T.JOINT_NAMES)
            pubs["/external_joint_torque"].publish(tau.build(stamp, effort=w[k, :7]))
            wrench = w[k, 7:].copy()
            if bad:
                wrench[1] = math.nan
            pubs["/external_base_wrench"].publish(wrench_msg(stamp, wrench))

        for phase, bad in ((GOOD_A, False), (BAD, True), (GOOD_C, False)):
            for k in phase:
                send(k, bad)
                probe.spin_for(0.002)  # 0.5 x real time: cdm_node's 16 ms cycles see it
        probe.spin_for(1.0)
        assert proc.poll() is None, "cdm_node died:\n" + (tmp_path / "cdm.log").read_text()
    finally:
        status = stop_node(proc)
        probe.close()
    log = (tmp_path / "cdm.log").read_text()
    assert status == 0, log
    stamps = [(stamp_to_ns(c.header.stamp) - T0) // MS for c in clouds]
    assert stamps, log
    in_bad = [s for s in stamps if s in BAD]
    assert not in_bad, f"published from bad input: {in_bad}"
    assert any(s in GOOD_A for s in stamps) and any(s in GOOD_C for s in stamps), stamps
    # After the bad stretch (a gap for the window) a full new window of 60 samples.
    assert min(s for s in stamps if s >= GOOD_C.start) >= GOOD_C.start + 59
    for c in clouds:
        points = unpack_xyz(c)
        assert points.shape == (64, 3) and np.isfinite(points).all()
        assert c.header.frame_id == "base_link"
    assert all(s.data in (1, 2) for s in states)  # in contact throughout
    assert len(markers) == len(states)
    assert "/joint_states: dropped (joint_names)" in log
    assert "/external_base_wrench: dropped (non_finite)" in log
    assert log.count("/external_base_wrench: dropped (non_finite)") <= 2  # throttled

