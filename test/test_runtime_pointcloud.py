"""PointCloud2 layouts: pack/unpack round trip, datatype codes equal sensor_msgs', and
unreadable clouds rejected with a reason."""

from __future__ import annotations

import numpy as np
import pytest
from sensor_msgs.msg import PointField

from cdm_ros.runtime import pointcloud as pc
from cdm_ros.runtime.validation import REASONS, InputRejected


def test_codes_match_sensor_msgs() -> None:
    assert (pc.INT8, pc.UINT8, pc.INT32, pc.FLOAT32, pc.FLOAT64) == (
        PointField.INT8, PointField.UINT8, PointField.INT32, PointField.FLOAT32,
        PointField.FLOAT64)


def as_msg(packed: pc.PackedCloud):
    class Msg:
        height, width, is_bigendian = 1, packed.width, False
        point_step, row_step, data = packed.point_step, packed.row_step, packed.data
        fields = packed.fields
    return Msg


def test_samples_and_truth_round_trip() -> None:
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(64, 3))
    packed = pc.pack_xyz(pts)
    assert packed.point_step == 12 and packed.width == 64 and len(packed.data) == 768
    assert [(f.name, f.offset, f.datatype) for f in packed.fields] == [
        ("x", 0, 7), ("y", 4, 7), ("z", 8, 7)]
    np.testing.assert_allclose(pc.unpack_xyz(as_msg(packed)), pts, rtol=1e-6, atol=1e-6)

    forces = rng.normal(size=(2, 3))
    truth = pc.pack_truth(pts[:2], forces, np.array([3, 5]))
    assert truth.point_step == 28
    cols = pc.unpack(as_msg(truth))
    np.testing.assert_array_equal(cols["link"], [3, 5])
    np.testing.assert_allclose(np.stack([cols["fx"], cols["fy"], cols["fz"]], 1), forces,
                               rtol=1e-6)
    empty = pc.pack_truth(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
    assert empty.width == 0 and pc.unpack_xyz(as_msg(empty)).shape == (0, 3)


def bad_cloud(**changes):
    """The /contact_samples layout of 4 points with some fields or attributes changed."""
    msg = as_msg(pc.pack_xyz(np.zeros((4, 3))))
    fields = changes.pop("fields", None)
    if fields is not None:
        msg.fields = fields
    for key, value in changes.items():
        setattr(msg, key, value)
    return msg


def rejected(reason: str, fn, msg) -> str:
    with pytest.raises(InputRejected) as info:
        fn(msg)
    assert info.value.reason == reason and reason in REASONS
    assert isinstance(info.value, ValueError)  # what callers that predate the reason catch
    return str(info.value)


def test_unreadable_clouds_are_rejected_with_a_reason_not_a_key_error() -> None:
    """Each way a subscriber's cloud can be unreadable is an InputRejected naming why
    (never a KeyError, which would escape qp_checker_node's callback and end it)."""
    x, y = (pc.FieldSpec(a, 4 * i, pc.FLOAT32) for i, a in enumerate("xy"))
    for code in (0, 9, 255):  # unset, and codes sensor_msgs does not define
        msg = bad_cloud(fields=(x, y, pc.FieldSpec("z", 8, code)))
        assert f"datatype {code}" in rejected("cloud_datatype", pc.unpack, msg)
        rejected("cloud_datatype", pc.unpack_xyz, msg)
    assert "'z'" in rejected("cloud_fields", pc.unpack_xyz, bad_cloud(fields=(x, y)))
    assert pc.unpack(bad_cloud(fields=(x, y))).keys() == {"x", "y"}  # unpack itself reads it
    rejected("cloud_fields", pc.unpack, bad_cloud(fields=(x, y, pc.FieldSpec("y", 8, 7))))
    rejected("cloud_layout", pc.unpack,
             bad_cloud(fields=(x, y, pc.FieldSpec("z", 8, pc.FLOAT32, count=3))))
    rejected("cloud_layout", pc.unpack,
             bad_cloud(fields=(x, y, pc.FieldSpec("z", 10, pc.FLOAT32))))  # past byte 12
    rejected("cloud_layout", pc.unpack, bad_cloud(data=b"\0" * 40))  # 48 bytes needed
    rejected("cloud_layout", pc.unpack, bad_cloud(row_step=52))  # row padding
    rejected("cloud_layout", pc.unpack, bad_cloud(fields=(), point_step=0))
