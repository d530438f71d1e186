"""qp_checker_node end to end over DDS with bad clouds: each one is dropped and counted
with its reason, the node keeps running, and the next good cloud is scored.

The bad clouds are those a naive decoder would fail on inside the node's callback (and
so end the process): a field with datatype 0 or an undefined code, and a cloud without
`z`; plus a cloud in another frame than base_link, which must not be scored as if it
were in base_link.
"""

from __future__ import annotations

import json

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState, PointCloud2, PointField
from visualization_msgs.msg import Marker, MarkerArray

from cdm_ros.nodes.common import qos
from cdm_ros.nodes.messages import JointStateBuilder, cloud_msg, stamp_msg, wrench_msg
from cdm_ros.nodes.testing import Probe, start_node, stop_node
from cdm_ros.runtime.pointcloud import pack_xyz
from cdm_ros.runtime.stamps import stamp_to_ns

MS = 1_000_000
T0 = 7_000 * MS
Q = np.array([0.0, 0.3, 0.0, 1.2, 0.0, 0.5, 0.0])
POINTS = np.random.default_rng(0).normal([0.0, 0.0, 0.6], 0.02, (64, 3))


def markers(stamp_ns: int) -> MarkerArray:
    """One SPHERE (n_c = 1) at the cloud's stamp, as cdm_node publishes with a cloud."""
    m = Marker(ns="cdm_contacts", id=0, type=Marker.SPHERE, action=Marker.ADD)
    m.header.stamp, m.header.frame_id = stamp_msg(stamp_ns), "base_link"
    return MarkerArray(markers=[m])


def bad_clouds(stamp_ns: int) -> dict[str, PointCloud2]:
    """reason -> a cloud qp_checker_node must reject with it."""
    out = {}
    for reason in ("datatype_0", "datatype_9", "no_z", "frame"):
        out[reason] = cloud_msg(stamp_ns, pack_xyz(POINTS))
    out["datatype_0"].fields[2] = PointField(name="z", offset=8, datatype=0, count=1)
    out["datatype_9"].fields[2] = PointField(name="z", offset=8, datatype=9, count=1)
    out["no_z"].fields = out["no_z"].fields[:2]
    out["frame"].header.frame_id = "world"
    return out


def test_qp_checker_survives_bad_clouds(tmp_path) -> None:
    counts = tmp_path / "qp.json"
    log = tmp_path / "qp.log"
    proc = start_node("cdm_ros.nodes.qp_checker_node", log, {"count_file": str(counts),
                                                              "inputs": "streams"})
    probe = Probe("qp_bad_input_probe")
    try:
        node = probe.node
        pubs = {name: node.create_publisher(t, name, qos(1000)) for name, t in (
            ("/joint_states", JointState), ("/external_joint_torque", JointState),
            ("/external_base_wrench", WrenchStamped))}
        pub_cloud = node.create_publisher(PointCloud2, "/contact_samples", qos(100))
        pub_markers = node.create_publisher(MarkerArray, "/contact_markers", qos(100))
        scores: list[DiagnosticArray] = []
        node.create_subscription(DiagnosticArray, "/contact_score", scores.append, qos(100))
        every = [*pubs.values(), pub_cloud, pub_markers]
        assert probe.spin_until(lambda: all(p.get_subscription_count() for p in every)
                                and node.count_publishers("/contact_score"), 60.0), \
            log.read_text()
        js, tau = JointStateBuilder(), JointStateBuilder()
        for k in range(1, 31):  # q and the DOB estimate at rest, stamps 1..30 ms
            stamp = T0 + k * MS
            pubs["/joint_states"].publish(js.build(stamp, Q, np.zeros(7), np.zeros(7)))
            pubs["/external_joint_torque"].publish(tau.build(stamp, effort=np.zeros(7)))
            pubs["/external_base_wrench"].publish(wrench_msg(stamp, np.zeros(6)))
        # Each bad cloud at its own stamp, with its markers: only the cloud is bad.
        for i, cloud in enumerate(bad_clouds(0).values()):
            stamp = T0 + (10 + i) * MS
            cloud.header.stamp = stamp_msg(stamp)
            pub_markers.publish(markers(stamp))
            pub_cloud.publish(cloud)
        good = T0 + 20 * MS
        pub_markers.publish(markers(good))
        pub_cloud.publish(cloud_msg(good, pack_xyz(POINTS)))
        assert probe.spin_until(lambda: scores, 60.0), log.read_text()
        probe.spin_for(0.5)
        assert proc.poll() is None, "qp_checker_node died:\n" + log.read_text()
    finally:
        status = stop_node(proc)
        probe.close()
    text = log.read_text()
    assert status == 0, text
    assert [stamp_to_ns(s.header.stamp) for s in scores] == [good]  # the good one only
    for reason in ("cloud_datatype", "cloud_fields", "frame_id"):
        assert f"/contact_samples: dropped ({reason})" in text, (reason, text)
    assert "Traceback" not in text, text
    final = json.loads(counts.read_text())["final"]
    assert final["rejected.cloud_datatype"] == 2 and final["rejected.cloud_fields"] == 1
    assert final["rejected.frame_id"] == 1 and final["rejected_inputs"] == 4
    assert final["scored"] == 1
