"""sensor_msgs/PointCloud2 <-> numpy, for the clouds this package publishes.

A cloud is unorganised (height 1, width N), little-endian, dense, with named scalar
fields at fixed offsets: `pack` turns columns into (fields, point_step, data) and
`unpack` reads any cloud whose fields have count 1 (duck-typed: works on an rclpy
message and on one deserialised by rosbags).

Layouts used (msg_conventions.md):
- /contact_samples: x y z float32 (m, base_link); point_step 12.
- /contact_truth: x y z float32 (m), fx fy fz float32 (N, force applied to the robot,
  base_link axes), link int32 (0..6 = shoulder_link..bracelet_link); point_step 28.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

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


def unpack(msg) -> dict[str, np.ndarray]:
    """Fields of a PointCloud2-like message as arrays (height * width,), native order."""
    n = int(msg.width) * int(msg.height)
    endian = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for f in msg.fields:
        if int(f.count) != 1:
            raise ValueError(f"field {f.name!r} has count {f.count}; only 1 is supported")
        names.append(f.name)
        formats.append(endian + _NUMPY[int(f.datatype)])
        offsets.append(int(f.offset))
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets,
                      "itemsize": int(msg.point_step)})
    raw = bytes(msg.data) if not isinstance(msg.data, np.ndarray) else msg.data.tobytes()
    if n and int(msg.row_step) != int(msg.point_step) * int(msg.width):
        raise ValueError("row padding is not supported")
    if len(raw) < n * int(msg.point_step):
        raise ValueError(f"cloud data has {len(raw)} bytes for {n} points")
    rec = np.frombuffer(raw, dtype=dtype, count=n)
    return {name: rec[name].astype(rec[name].dtype.newbyteorder("=")) for name in names}


def unpack_xyz(msg) -> np.ndarray:
    """(N, 3) float64 x y z of a cloud."""
    cols = unpack(msg)
    return np.stack([cols["x"], cols["y"], cols["z"]], axis=1).astype(float)
