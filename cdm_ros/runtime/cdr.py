"""The 1 kHz messages as CDR bytes: decoded and encoded with `struct` and numpy.

rclpy turns every message into Python objects field by field (~15-30 us for a JointState
or a WrenchStamped on a 2-core machine, per message, in each node at 1 kHz). The nodes on
the 1 kHz path subscribe with `raw=True` and publish bytes instead, through this module:
- `JointStateDecoder().decode(data)` -> `JointStateData`, `decode_wrench(data)` ->
  `WrenchData`:
  the fields the pipeline reads, with the attribute names of the messages
  (`header.stamp.sec`, `name`, `position`, ...), so `runtime.validation`'s readers take
  either;
- `JointStateEncoder`, `WrenchEncoder`: bytes of a message whose names and frame are
  fixed per publisher (a template filled with the stamp and the values).

Format: the serialized form rmw_fastrtps gives rclpy (`rclpy.serialization`) and
rosbag2 stores: a 4-byte encapsulation header, then the message in classic CDR
(XCDR1, "PLAIN_CDR"): integers in the header's byte order, each primitive aligned to its
size counted from the end of the encapsulation header, strings as uint32 length
(with the NUL) + bytes + NUL, sequences as uint32 count + elements. Anything else (XCDR2
encapsulations, a truncated buffer) raises `CdrError`; the nodes then fall back to
rclpy's own deserializer, so an unusual peer costs time, never data. test_runtime_cdr
holds both directions to rclpy's serializer.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from cdm_ros.runtime.stamps import ns_to_sec_nanosec

_ENCAPSULATIONS = {b"\x00\x00": ">", b"\x00\x01": "<"}
"""CDR_BE and CDR_LE (XCDR1) encapsulation identifiers and their byte order."""
_HEADER_LE = b"\x00\x01\x00\x00"


class CdrError(ValueError):
    """Bytes this module does not decode (another encapsulation, too short)."""


class Stamp(NamedTuple):
    sec: int
    nanosec: int


class Header(NamedTuple):
    stamp: Stamp
    frame_id: str


class JointStateData(NamedTuple):
    """sensor_msgs/JointState's fields: name (tuple of str), position (rad), velocity
    (rad/s), effort (N m), each (len,) float64 in the message's order."""

    header: Header
    name: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


class WrenchData(NamedTuple):
    """geometry_msgs/WrenchStamped: values (6,) [force x y z N, torque x y z N m]."""

    header: Header
    values: np.ndarray


class _Reader:
    """Sequential CDR reader over one buffer (alignment from the body's start)."""

    __slots__ = ("data", "end", "order", "pos")

    def __init__(self, data: bytes) -> None:
        if len(data) < 4:
            raise CdrError(f"{len(data)} bytes: no CDR encapsulation header")
        order = _ENCAPSULATIONS.get(bytes(data[:2]))
        if order is None:
            raise CdrError(f"encapsulation {bytes(data[:2]).hex()} is not XCDR1 CDR")
        self.data, self.order, self.pos, self.end = data, order, 4, len(data)

    def _align(self, size: int) -> None:
        self.pos += -(self.pos - 4) % size

    def _need(self, size: int) -> None:
        if self.pos + size > self.end:
            raise CdrError("buffer too short for the message")

    def uint32(self) -> int:
        self._align(4)
        self._need(4)
        (value,) = struct.unpack_from(self.order + "I", self.data, self.pos)
        self.pos += 4
        return value

    def stamp(self) -> Stamp:
        self._align(4)
        self._need(8)
        sec, nanosec = struct.unpack_from(self.order + "iI", self.data, self.pos)
        self.pos += 8
        return Stamp(sec, nanosec)

    def raw_string(self) -> bytes:
        """A string's bytes without the NUL."""
        n = self.uint32()
        self._need(n)
        value = bytes(self.data[self.pos:self.pos + n - 1]) if n else b""
        self.pos += n
        return value

    def header(self) -> Header:
        stamp = self.stamp()
        return Header(stamp, self.raw_string().decode("utf-8", "replace"))

    def doubles(self, n: int | None = None) -> np.ndarray:
        """A sequence<double> (n None: count read first) or n doubles."""
        if n is None:
            n = self.uint32()
        if n:
            self._align(8)
        self._need(8 * n)
        values = np.frombuffer(self.data, dtype=self.order + "f8", count=n, offset=self.pos)
        self.pos += 8 * n
        return values


class JointStateDecoder:
    """sensor_msgs/JointState CDR bytes -> JointStateData (CdrError if not decodable).

    The name list is decoded once per distinct byte content: a driver sends the same
    names every time, so their bytes are first compared with the last list seen."""

    def __init__(self) -> None:
        self._cache: dict[bytes, tuple[str, ...]] = {}
        self._last: tuple[bytes, tuple[str, ...]] = (b"\xff", ())

    def decode(self, data: bytes) -> JointStateData:
        r = _Reader(data)
        header = r.header()
        names = self._names(r)
        return JointStateData(header, names, r.doubles(), r.doubles(), r.doubles())

    def _names(self, reader: _Reader) -> tuple[str, ...]:
        start = reader.pos
        key, names = self._last
        if reader.data[start:start + len(key)] == key:
            reader.pos += len(key)
            return names
        for _ in range(reader.uint32()):  # walk to the end of the list
            n = reader.uint32()
            reader._need(n)
            reader.pos += n
        key = bytes(reader.data[start:reader.pos])
        names = self._cache.get(key)
        if names is None:
            end, reader.pos = reader.pos, start
            names = tuple(reader.raw_string().decode("utf-8", "replace")
                          for _ in range(reader.uint32()))
            reader.pos = end
            if len(self._cache) < 64:
                self._cache[key] = names
        self._last = (key, names)
        return names


def decode_joint_state(data: bytes) -> JointStateData:
    """One JointState (no cache kept between calls: `JointStateDecoder` for a stream)."""
    return JointStateDecoder().decode(data)


def decode_wrench(data: bytes) -> WrenchData:
    """geometry_msgs/WrenchStamped CDR bytes -> WrenchData (CdrError if not decodable)."""
    r = _Reader(data)
    header = r.header()
    return WrenchData(header, r.doubles(6))


# -------------------------------------------------------------------------- encoding
class _Template:
    """Bytes of one message layout with the offsets of what changes per message."""

    def __init__(self) -> None:
        self.buf = bytearray(_HEADER_LE)
        self.stamp_at = 0
        self.doubles_at: list[tuple[int, int]] = []  # (offset, count)

    def _align(self, size: int) -> None:
        self.buf += b"\x00" * (-(len(self.buf) - 4) % size)

    def stamp(self) -> None:
        self._align(4)
        self.stamp_at = len(self.buf)
        self.buf += b"\x00" * 8

    def uint32(self, value: int) -> None:
        self._align(4)
        self.buf += struct.pack("<I", value)

    def string(self, text: str) -> None:
        raw = text.encode("utf-8")
        self.uint32(len(raw) + 1)
        self.buf += raw + b"\x00"

    def doubles(self, n: int, counted: bool = True) -> None:
        if counted:
            self.uint32(n)
        if n:
            self._align(8)
        self.doubles_at.append((len(self.buf), n))
        self.buf += b"\x00" * (8 * n)

    def fill(self, stamp_ns: int, values: Sequence[np.ndarray | None]) -> bytes:
        out = bytearray(self.buf)
        struct.pack_into("<iI", out, self.stamp_at, *ns_to_sec_nanosec(stamp_ns))
        for (at, n), v in zip(self.doubles_at, values):
            if n:
                out[at:at + 8 * n] = np.ascontiguousarray(v, dtype="<f8").tobytes()
        return bytes(out)


class JointStateEncoder:
    """sensor_msgs/JointState bytes with fixed names and frame; a field given as None is
    an empty array (the DOB's output carries only effort). Each given field must have
    one value per name (ValueError otherwise)."""

    def __init__(self, names: Sequence[str], frame_id: str = "") -> None:
        self.names, self.frame_id = tuple(names), frame_id
        self._templates: dict[tuple[bool, bool, bool], _Template] = {}

    def _template(self, present: tuple[bool, bool, bool]) -> _Template:
        t = _Template()
        t.stamp()
        t.string(self.frame_id)
        t.uint32(len(self.names))
        for name in self.names:
            t.string(name)
        for given in present:
            t.doubles(len(self.names) if given else 0)
        return t

    def encode(self, stamp_ns: int, position: np.ndarray | None = None,
               velocity: np.ndarray | None = None, effort: np.ndarray | None = None
               ) -> bytes:
        fields = (position, velocity, effort)
        present = tuple(f is not None for f in fields)
        n = len(self.names)
        for f in fields:
            if f is not None and np.shape(f) != (n,):
                raise ValueError(f"a JointState field needs {n} values, got {np.shape(f)}")
        template = self._templates.get(present)
        if template is None:
            template = self._templates[present] = self._template(present)
        return template.fill(stamp_ns, fields)


class WrenchEncoder:
    """geometry_msgs/WrenchStamped bytes in a fixed frame; wrench (6,) [force x y z N,
    torque x y z N m]."""

    def __init__(self, frame_id: str) -> None:
        self.frame_id = frame_id
        t = _Template()
        t.stamp()
        t.string(frame_id)
        t.doubles(6, counted=False)
        self._template = t

    def encode(self, stamp_ns: int, wrench: np.ndarray) -> bytes:
        wrench = np.asarray(wrench, dtype=float)
        if wrench.shape[0] < 6:
            raise ValueError(f"a wrench needs 6 values, got {wrench.shape}")
        return self._template.fill(stamp_ns, (wrench[:6],))


class CloudEncoder:
    """sensor_msgs/PointCloud2 bytes (height 1, little-endian, dense) in a fixed frame,
    of a packed cloud (`runtime.pointcloud.PackedCloud`: fields with name, offset,
    datatype and count, point_step, width, row_step, data)."""

    def __init__(self, frame_id: str) -> None:
        self._head = _Template()
        self._head.stamp()
        self._head.string(frame_id)
        self._head.uint32(1)  # height
        self._head.uint32(0)  # width, filled per cloud
        self._width_at = len(self._head.buf) - 4
        self._layouts: dict[tuple, bytes] = {}

    def _layout(self, fields, point_step: int) -> bytes:
        """fields..point_step, as they follow the width (same offset for every cloud)."""
        t = _Template()
        t.buf = bytearray(self._head.buf)
        start = len(t.buf)
        t.uint32(len(fields))
        for f in fields:
            t.string(f.name)
            t.uint32(int(f.offset))
            t.buf += struct.pack("<B", int(f.datatype))
            t.uint32(int(f.count))
        t.buf += b"\x00"  # is_bigendian
        t.uint32(point_step)
        return bytes(t.buf[start:])

    def encode(self, stamp_ns: int, packed) -> bytes:
        key = (tuple(packed.fields), packed.point_step)
        layout = self._layouts.get(key)
        if layout is None:
            layout = self._layouts[key] = self._layout(packed.fields, packed.point_step)
        head = bytearray(self._head.buf)
        struct.pack_into("<iI", head, self._head.stamp_at, *ns_to_sec_nanosec(stamp_ns))
        struct.pack_into("<I", head, self._width_at, packed.width)
        data = bytes(packed.data)
        # row_step and the data's count follow point_step, whose end is 4-aligned
        return b"".join((head, layout, struct.pack("<II", packed.row_step, len(data)), data,
                         b"\x01"))
