"""sensor_msgs/PointCloud2 <-> numpy, for the clouds this package publishes.

A cloud is unorganised (height 1, width N), little-endian, dense, with named scalar
fields at fixed offsets: `pack` turns columns into (fields, point_step, data) and
`unpack` reads any cloud whose fields have count 1 (duck-typed: works on an rclpy
message and on one deserialised by rosbags). A cloud it cannot read (an unknown datatype
code, a field outside the point, a missing x/y/z for `unpack_xyz`, too little data)
raises `InputRejected` with a reason (`cloud_datatype`, `cloud_fields`, `cloud_layout`),
never a KeyError: a subscriber counts and drops it like any other bad input.

Layouts used (msg_conventions.md):
- /contact_samples: x y z float32 (m, base_link); point_step 12.
- /contact_truth: x y z float32 (m), fx fy fz float32 (N, force applied to the robot,
  base_link axes), link int32 (0..6 = shoulder_link..bracelet_link); point_step 28.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from cdm_ros.runtime.validation import InputRejected

# sensor_msgs/PointField datatype codes.
INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)
_NUMPY = {INT8: "i1", UINT8: "u1", INT16: "i2", UINT16: "u2", INT32: "i4", UINT32: "u4",
          FLOAT32: "f4", FLOAT64: "f8"}

SAMPLES_FIELDS: tuple[tuple[str, int], ...] = (("x", FLOAT32), ("y", FLOAT32), ("z", FLOAT32))
TRUTH_FIELDS: tuple[tuple[str, int], ...] = (
    ("x", FLOAT32), ("y", FLOAT32), ("z", FLOAT32),
    ("fx", FLOAT32), ("fy", FLOAT32), ("fz", FLOAT32), ("link", INT32))


@dataclass(frozen=True)
class FieldSpec:
    """One sensor_msgs/PointField: name, byte offset, datatype code, count (1)."""

    name: str
    offset: int
    datatype: int
    count: int = 1


@dataclass(frozen=True)
class PackedCloud:
    """What a PointCloud2 needs: fields, point_step (bytes), width (points), data."""

    fields: tuple[FieldSpec, ...]
    point_step: int
    width: int
    data: bytes

    @property
    def row_step(self) -> int:
        return self.point_step * self.width


def _dtype(layout: Sequence[tuple[str, int]]) -> np.dtype:
    return np.dtype([(name, "<" + _NUMPY[code]) for name, code in layout])


def pack(columns: Mapping[str, np.ndarray], layout: Sequence[tuple[str, int]]) -> PackedCloud:
    """Columns (each (N,)) -> packed little-endian points with the given field layout."""
    dtype = _dtype(layout)
    n = len(next(iter(columns.values()))) if columns else 0
    rec = np.zeros(n, dtype=dtype)
    for name, _ in layout:
        rec[name] = np.asarray(columns[name]).reshape(n)
    fields = tuple(FieldSpec(name, dtype.fields[name][1], code) for name, code in layout)
    return PackedCloud(fields, dtype.itemsize, n, rec.tobytes())


def pack_xyz(points: np.ndarray) -> PackedCloud:
    """(N, 3) points (m) -> the /contact_samples layout."""
    p = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    return pack({"x": p[:, 0], "y": p[:, 1], "z": p[:, 2]}, SAMPLES_FIELDS)


def pack_truth(points: np.ndarray, forces: np.ndarray, links: np.ndarray) -> PackedCloud:
    """(N, 3) points (m), (N, 3) forces (N), (N,) link ids -> the /contact_truth layout."""
    p = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    f = np.asarray(forces, dtype=np.float32).reshape(-1, 3)
    return pack({"x": p[:, 0], "y": p[:, 1], "z": p[:, 2], "fx": f[:, 0], "fy": f[:, 1],
                 "fz": f[:, 2], "link": np.asarray(links, dtype=np.int32).reshape(-1)},
                TRUTH_FIELDS)


def _field_format(field, endian: str) -> str:
    """numpy format of one PointField; InputRejected for what this reader cannot read."""
    code = int(field.datatype)
    if code not in _NUMPY:  # 0 (unset) or a code sensor_msgs does not define
        raise InputRejected(
            "cloud_datatype", f"field {field.name!r} has datatype {code}, not a "
            "sensor_msgs/PointField code (1..8)")
    if int(field.count) != 1:
        raise InputRejected(
            "cloud_layout", f"field {field.name!r} has count {field.count}; only 1 is "
            "supported")
    return endian + _NUMPY[code]


def _cloud_dtype(msg) -> np.dtype:
    """The structured dtype of one point of `msg` (fields checked to lie in the point)."""
    endian = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for f in msg.fields:
        names.append(str(f.name))
        formats.append(_field_format(f, endian))
        offsets.append(int(f.offset))
    if len(set(names)) != len(names):
        raise InputRejected("cloud_fields", f"duplicated field names in {names}")
    point_step = int(msg.point_step)
    for name, fmt, offset in zip(names, formats, offsets):
        if offset < 0 or offset + np.dtype(fmt).itemsize > point_step:
            raise InputRejected(
                "cloud_layout", f"field {name!r} (offset {offset}, {np.dtype(fmt).itemsize}"
                f" bytes) does not fit in point_step {point_step}")
    return np.dtype({"names": names, "formats": formats, "offsets": offsets,
                     "itemsize": point_step})


def unpack(msg) -> dict[str, np.ndarray]:
    """Fields of a PointCloud2-like message as arrays (height * width,), native order.

    Raises InputRejected (a ValueError) with reason `cloud_datatype`, `cloud_fields` or
    `cloud_layout` for a cloud it cannot read.
    """
    n = int(msg.width) * int(msg.height)
    dtype = _cloud_dtype(msg)
    raw = bytes(msg.data) if not isinstance(msg.data, np.ndarray) else msg.data.tobytes()
    if n and int(msg.point_step) <= 0:
        raise InputRejected("cloud_layout", f"point_step {msg.point_step} for {n} points")
    if n and int(msg.row_step) != int(msg.point_step) * int(msg.width):
        raise InputRejected("cloud_layout", "row padding is not supported")
    if len(raw) < n * int(msg.point_step):
        raise InputRejected("cloud_layout", f"cloud data has {len(raw)} bytes for {n} points")
    rec = np.frombuffer(raw, dtype=dtype, count=n)
    return {name: rec[name].astype(rec[name].dtype.newbyteorder("=")) for name in dtype.names}


def unpack_xyz(msg) -> np.ndarray:
    """(N, 3) float64 x y z of a cloud; InputRejected('cloud_fields') without them."""
    cols = unpack(msg)
    missing = [axis for axis in "xyz" if axis not in cols]
    if missing:
        raise InputRejected("cloud_fields", f"cloud has no field {missing} (fields: "
                            f"{list(cols)})")
    return np.stack([cols["x"], cols["y"], cols["z"]], axis=1).astype(float)
