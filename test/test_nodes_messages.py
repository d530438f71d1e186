"""The raw-subscription readers decode what rclpy serializes and refuse what no decoder
reads, with the rejection reason the nodes count."""

from __future__ import annotations

import numpy as np
import pytest
from geometry_msgs.msg import WrenchStamped
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from cdm_ros.nodes.messages import JointStateBuilder, RawReader, wrench_msg
from cdm_ros.runtime.validation import InputRejected, JointStateReader, read_wrench


def test_raw_readers_give_what_the_message_readers_give():
    q = np.arange(7) * 0.1
    js = JointStateBuilder().build(10**9, q, -q, 2 * q)
    got = JointStateReader().read(RawReader(JointState)(serialize_message(js)))
    assert all(np.array_equal(a, b) for a, b in zip(got, (q, -q, 2 * q)))
    w = np.array([1.0, -2, 3, 0.5, 0, -0.25])
    data = serialize_message(wrench_msg(10**9, w))
    assert np.array_equal(read_wrench(RawReader(WrenchStamped)(data)), w)


@pytest.mark.parametrize("msg_type", [JointState, WrenchStamped])
def test_bytes_that_decode_as_nothing_are_rejected_as_encoding(msg_type):
    with pytest.raises(InputRejected) as info:
        RawReader(msg_type)(b"\x00\x01\x00\x00\xff\xff")
    assert info.value.reason == "encoding"
