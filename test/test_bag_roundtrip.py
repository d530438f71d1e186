"""rosbag2 written with rosbags (mcap, version 9, Jazzy types) reads back identically."""

from __future__ import annotations

import json

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from ruamel.yaml import YAML

from cdm_ros.bag.reader import BagReader
from cdm_ros.bag.writer import CUSTOM_PUBLISHED, CUSTOM_RECORDED, BagWriter
from cdm_ros.nodes.messages import (
    JointStateBuilder,
    cloud_msg,
    diagnostic_array,
    diagnostic_status,
    wrench_msg,
)
from cdm_ros.runtime import topics as T
from cdm_ros.runtime.pointcloud import pack_xyz, unpack_xyz
from cdm_ros.runtime.stamps import stamp_to_ns
from cdm_ros.runtime.validation import JointStateReader, read_wrench


def test_round_trip_and_metadata(tmp_path) -> None:
    bag = tmp_path / "bag"
    topics = [T.JOINT_STATES, T.BASE_FT, T.CONTACT_SAMPLES, T.DIAGNOSTICS]
    writer = BagWriter(bag, topics)
    js = JointStateBuilder()
    rng = np.random.default_rng(0)
    q = rng.normal(size=(5, 7))
    for k in range(5):
        stamp = 1_000_000_000 + k * 1_000_000
        writer.write(T.JOINT_STATES.name, stamp + 10,
                     serialize_message(js.build(stamp, q[k], q[k], q[k])))
        writer.write(T.BASE_FT.name, stamp + 20,
                     serialize_message(wrench_msg(stamp, np.arange(6.0) + k)))
    points = rng.normal(size=(64, 3))
    writer.write(T.CONTACT_SAMPLES.name, 2_000_000_000,
                 serialize_message(cloud_msg(1_004_000_000, pack_xyz(points))))
    writer.write(T.DIAGNOSTICS.name, 2_000_000_001, serialize_message(diagnostic_array(
        1, [diagnostic_status("cdm", {"deadline_misses": 3, "p50_ms": 1.5})])))
    writer.close(published={"sim_driver": {"node": "sim_driver", "published": {"/base_ft": 5}}})
    with pytest.raises(FileExistsError):
        BagWriter(bag, topics)

    meta = YAML(typ="safe").load((bag / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"][0].endswith(".mcap")
    for t in info["topics_with_message_count"]:
        md = t["topic_metadata"]
        assert md["type_description_hash"].startswith("RIHS01_")
        assert md["offered_qos_profiles"][0]["reliability"] == "reliable"
        assert md["serialization_format"] == "cdr"

    with BagReader(bag) as reader:
        assert reader.counts == {"/joint_states": 5, "/base_ft": 5, "/contact_samples": 1,
                                 "/diagnostics": 1}
        assert reader.types["/base_ft"] == "geometry_msgs/msg/WrenchStamped"
        assert reader.recorded_counts()["/joint_states"] == 5
        assert reader.published_counts()["sim_driver"]["published"]["/base_ft"] == 5
        assert json.loads(reader.custom_data()[CUSTOM_RECORDED])["/base_ft"] == 5
        assert CUSTOM_PUBLISHED in reader.custom_data()
        msgs = list(reader.messages())
    joints = [m.msg for m in msgs if m.topic == "/joint_states"]
    assert next(m.timestamp_ns for m in msgs if m.topic == "/joint_states") == 1_000_000_010
    for k, msg in enumerate(joints):  # the runtime readers decode rosbags messages too
        assert stamp_to_ns(msg.header.stamp) == 1_000_000_000 + k * 1_000_000
        np.testing.assert_array_equal(JointStateReader().read(msg)[0], q[k])
    ft = [m.msg for m in msgs if m.topic == "/base_ft"]
    np.testing.assert_array_equal(read_wrench(ft[2]), np.arange(6.0) + 2)
    cloud = next(m.msg for m in msgs if m.topic == "/contact_samples")
    np.testing.assert_allclose(unpack_xyz(cloud), points, rtol=1e-6, atol=1e-6)
    diag = next(m.msg for m in msgs if m.topic == "/diagnostics")
    assert {kv.key: kv.value for kv in diag.status[0].values}["deadline_misses"] == "3"
