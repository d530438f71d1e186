"""The CDR codec of the 1 kHz messages agrees with rclpy's serializer both ways."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from geometry_msgs.msg import WrenchStamped
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from cdm_ros.runtime.cdr import (
    CdrError,
    JointStateEncoder,
    WrenchEncoder,
    decode_joint_state,
    decode_wrench,
)
from cdm_ros.runtime.stamps import ns_to_sec_nanosec, stamp_to_ns
from cdm_ros.runtime.topics import JOINT_NAMES


def _joint_state(rng: np.random.Generator, names, lengths, frame: str) -> JointState:
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(rng.integers(0, 2**31)), int(
        rng.integers(0, 10**9))
    msg.header.frame_id = frame
    msg.name = list(names)
    msg.position, msg.velocity, msg.effort = (rng.normal(size=n).tolist() for n in lengths)
    return msg


CASES = [
    (JOINT_NAMES, (7, 7, 7), ""),
    (JOINT_NAMES, (0, 0, 7), "base_link"),
    (("a", "bb", "ccc"), (3, 0, 3), "x"),
    ((), (0, 0, 0), ""),
    (("joint_1", "gripper_finger_joint", "joint_2"), (3, 3, 1), "gen3/base_link"),
    (("j",) * 2, (2, 2, 2), "ü"),  # duplicated names and a non-ASCII frame pass through
]


@pytest.mark.parametrize("names, lengths, frame", CASES)
def test_joint_state_bytes_from_rclpy_decode_to_the_same_fields(names, lengths, frame):
    msg = _joint_state(np.random.default_rng(len(names) + sum(lengths)), names, lengths, frame)
    got = decode_joint_state(serialize_message(msg))
    assert (got.header.stamp.sec, got.header.stamp.nanosec) == (
        msg.header.stamp.sec, msg.header.stamp.nanosec)
    assert got.header.frame_id == frame and got.name == tuple(names)
    for field in ("position", "velocity", "effort"):
        assert np.array_equal(getattr(got, field), np.asarray(getattr(msg, field), float))


@pytest.mark.parametrize("present", [(True, True, True), (False, False, True),
                                     (True, False, True), (False, False, False)])
@pytest.mark.parametrize("names", [JOINT_NAMES, ("a", "bcd")])
def test_encoded_joint_states_deserialize_in_rclpy_to_what_was_given(present, names):
    rng = np.random.default_rng(3)
    enc = JointStateEncoder(names, "f")
    for stamp_ns in (1, 1_700_000_000_123_456_789, 5 * 10**9):
        fields = [rng.normal(size=len(names)) if p else None for p in present]
        msg = deserialize_message(enc.encode(stamp_ns, *fields), JointState)
        assert stamp_to_ns(msg.header.stamp) == stamp_ns and msg.header.frame_id == "f"
        assert list(msg.name) == list(names)
        for value, field in zip(fields, ("position", "velocity", "effort")):
            want = np.zeros(0) if value is None else value
            assert np.array_equal(np.asarray(getattr(msg, field)), want)


def test_joint_state_encoder_refuses_a_field_of_the_wrong_length():
    with pytest.raises(ValueError, match="needs 7 values"):
        JointStateEncoder(JOINT_NAMES).encode(1, effort=np.zeros(6))


@pytest.mark.parametrize("frame", ["base_link", "", "a_much_longer_frame_name_x"])
def test_wrench_bytes_round_trip_through_rclpy_both_ways(frame):
    values = np.random.default_rng(len(frame)).normal(size=6) * 30
    data = WrenchEncoder(frame).encode(123_456_789_012, values)
    msg = deserialize_message(data, WrenchStamped)
    f, t = msg.wrench.force, msg.wrench.torque
    assert np.array_equal([f.x, f.y, f.z, t.x, t.y, t.z], values)
    assert stamp_to_ns(msg.header.stamp) == 123_456_789_012 and msg.header.frame_id == frame
    got = decode_wrench(serialize_message(msg))
    assert np.array_equal(got.values, values) and got.header.frame_id == frame
    assert (got.header.stamp.sec, got.header.stamp.nanosec) == ns_to_sec_nanosec(123_456_789_012)


def test_big_endian_cdr_decodes_too():
    body = struct.pack(">iI", 7, 8) + struct.pack(">I", 2) + b"b\x00" + b"\x00" * 2  # to 16
    body += struct.pack(">6d", 1, 2, 3, 4, 5, 6)
    got = decode_wrench(b"\x00\x00\x00\x00" + body)
    assert got.header.frame_id == "b" and (got.header.stamp.sec, got.header.stamp.nanosec) == (7, 8)
    assert np.array_equal(got.values, [1, 2, 3, 4, 5, 6])


def test_other_encapsulations_and_short_buffers_raise_cdr_error():
    data = serialize_message(WrenchStamped())
    with pytest.raises(CdrError, match="not XCDR1"):
        decode_wrench(b"\x00\x07" + data[2:])  # XCDR2 little endian
    with pytest.raises(CdrError, match="too short"):
        decode_wrench(data[:30])
    with pytest.raises(CdrError, match="too short"):
        decode_joint_state(serialize_message(JointState(name=["joint_1"]))[:20])
    with pytest.raises(CdrError):
        decode_joint_state(b"\x00")


def test_one_decoder_follows_a_stream_whose_names_change():
    """The decoder's name cache never returns the previous message's names."""
    from cdm_ros.runtime.cdr import JointStateDecoder

    rng = np.random.default_rng(5)
    decoder = JointStateDecoder()
    lists = [JOINT_NAMES, JOINT_NAMES[:6], ("joint_1", "joint_2x"), JOINT_NAMES, ("a",), ()]
    for names in lists + lists[::-1]:
        msg = _joint_state(rng, names, (len(names),) * 3, "")
        got = decoder.decode(serialize_message(msg))
        assert got.name == tuple(names)
        assert np.array_equal(got.effort, np.asarray(msg.effort, float))


@pytest.mark.parametrize("n", [0, 1, 2, 64])
@pytest.mark.parametrize("frame", ["base_link", "ab"])
def test_encoded_clouds_deserialize_in_rclpy_to_the_packed_cloud(n, frame):
    from sensor_msgs.msg import PointCloud2

    from cdm_ros.runtime.cdr import CloudEncoder
    from cdm_ros.runtime.pointcloud import pack_truth, pack_xyz, unpack

    rng = np.random.default_rng(n)
    enc = CloudEncoder(frame)
    for packed in (pack_xyz(rng.normal(size=(n, 3))),
                   pack_truth(rng.normal(size=(n, 3)), rng.normal(size=(n, 3)),
                              rng.integers(0, 7, n))):
        msg = deserialize_message(enc.encode(42_000_000_007, packed), PointCloud2)
        assert stamp_to_ns(msg.header.stamp) == 42_000_000_007 and msg.header.frame_id == frame
        assert (msg.height, msg.width, msg.point_step, msg.row_step) == (
            1, n, packed.point_step, packed.row_step)
        assert not msg.is_bigendian and msg.is_dense and bytes(msg.data) == packed.data
        assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields] == [
            (f.name, f.offset, f.datatype, f.count) for f in packed.fields]
        cols = unpack(msg)
        assert set(cols) == {f.name for f in packed.fields}
