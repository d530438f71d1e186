"""PointCloud2 layouts: pack/unpack round trip, datatype codes equal sensor_msgs'."""

from __future__ import annotations

import numpy as np
from sensor_msgs.msg import PointField

from cdm_ros.runtime import pointcloud as pc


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
