"""ROS messages of the package's topics built from numpy (and the builders that reuse
one message per topic): stamps, JointState, WrenchStamped, PointCloud2, diagnostics; and
the readers of raw (CDR) subscriptions on the 1 kHz topics."""

from __future__ import annotations

import array
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState, PointCloud2, PointField

from cdm_ros.runtime import topics as T
from cdm_ros.runtime.cdr import CdrError, JointStateDecoder, decode_wrench
from cdm_ros.runtime.pointcloud import PackedCloud
from cdm_ros.runtime.stamps import ns_to_sec_nanosec
from cdm_ros.runtime.validation import InputRejected


class RawReader:
    """Reads the bytes of a raw subscription (`subscribe(..., raw=True)`) of a
    JointState or WrenchStamped topic: `runtime.cdr`'s decoder first, rclpy's own
    deserializer for what it does not decode (another CDR encapsulation); bytes neither
    reads raise InputRejected("encoding")."""

    def __init__(self, msg_type) -> None:
        self.msg_type = msg_type
        if msg_type is JointState:
            self.decode = JointStateDecoder().decode
        elif msg_type is WrenchStamped:
            self.decode = decode_wrench
        else:
            raise TypeError(f"no CDR decoder for {msg_type.__name__}")

    def __call__(self, data: bytes):
        try:
            return self.decode(data)
        except CdrError:
            pass
        from rclpy.serialization import deserialize_message

        try:
            return deserialize_message(data, self.msg_type)
        except Exception as err:  # rclpy raises several kinds for bad bytes
            raise InputRejected("encoding", f"{len(data)} bytes do not decode as "
                                f"{self.msg_type.__name__}: {err}") from None


def stamp_msg(stamp_ns: int) -> Time:
    sec, nanosec = ns_to_sec_nanosec(stamp_ns)
    return Time(sec=sec, nanosec=nanosec)


def _doubles(values: np.ndarray) -> array.array:
    """A float64 array as array('d'): rosidl's fast path for double[] fields."""
    return array.array("d", np.ascontiguousarray(values, dtype=np.float64).tobytes())


class JointStateBuilder:
    """Reuses one JointState (names set once); fills stamp and arrays per sample."""

    def __init__(self, names: Sequence[str] = T.JOINT_NAMES) -> None:
        self.msg = JointState()
        self.msg.name = list(names)

    def build(self, stamp_ns: int, position: np.ndarray | None = None,
              velocity: np.ndarray | None = None, effort: np.ndarray | None = None
              ) -> JointState:
        m = self.msg
        m.header.stamp = stamp_msg(stamp_ns)
        m.position = _doubles(position) if position is not None else array.array("d")
        m.velocity = _doubles(velocity) if velocity is not None else array.array("d")
        m.effort = _doubles(effort) if effort is not None else array.array("d")
        return m


class WrenchBuilder:
    """Reuses one WrenchStamped (frame set once): publish serialises it immediately."""

    def __init__(self, frame_id: str = T.BASE_FRAME) -> None:
        self.msg = WrenchStamped()
        self.msg.header.frame_id = frame_id

    def build(self, stamp_ns: int, wrench: np.ndarray) -> WrenchStamped:
        """wrench (6,) [force x y z N, torque x y z N m]."""
        m = self.msg
        m.header.stamp = stamp_msg(stamp_ns)
        f, t = m.wrench.force, m.wrench.torque
        f.x, f.y, f.z, t.x, t.y, t.z = (float(v) for v in wrench[:6])
        return m


def wrench_msg(stamp_ns: int, wrench: np.ndarray, frame_id: str = T.BASE_FRAME
               ) -> WrenchStamped:
    """A new WrenchStamped; wrench (6,) [force x y z N, torque x y z N m]."""
    return WrenchBuilder(frame_id).build(stamp_ns, wrench)


class CloudBuilder:
    """Reuses one PointCloud2 per field layout (fields built once)."""

    def __init__(self, frame_id: str = T.BASE_FRAME) -> None:
        self.msg = PointCloud2()
        self.msg.header.frame_id = frame_id
        self.msg.height, self.msg.is_bigendian, self.msg.is_dense = 1, False, True
        self._fields = None

    def build(self, stamp_ns: int, packed: PackedCloud) -> PointCloud2:
        m = self.msg
        m.header.stamp = stamp_msg(stamp_ns)
        if packed.fields != self._fields:
            m.fields = [PointField(name=f.name, offset=f.offset, datatype=f.datatype,
                                   count=f.count) for f in packed.fields]
            self._fields = packed.fields
        m.width = packed.width
        m.point_step, m.row_step = packed.point_step, packed.row_step
        m.data = array.array("B", packed.data)
        return m


def cloud_msg(stamp_ns: int, packed: PackedCloud, frame_id: str = T.BASE_FRAME) -> PointCloud2:
    """A new PointCloud2 (height 1, little-endian, dense) of a packed cloud."""
    return CloudBuilder(frame_id).build(stamp_ns, packed)


def _format(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def diagnostic_status(name: str, values: Mapping[str, Any], level: int = 0,
                      message: str = "", hardware_id: str = "") -> DiagnosticStatus:
    """level: 0 OK, 1 WARN, 2 ERROR, 3 STALE (DiagnosticStatus constants)."""
    return DiagnosticStatus(
        level=bytes([level]), name=name, message=message, hardware_id=hardware_id,
        values=[KeyValue(key=str(k), value=_format(v)) for k, v in values.items()])


def diagnostic_array(stamp_ns: int, statuses: Sequence[DiagnosticStatus],
                     frame_id: str = "") -> DiagnosticArray:
    m = DiagnosticArray()
    m.header.stamp = stamp_msg(stamp_ns)
    m.header.frame_id = frame_id
    m.status = list(statuses)
    return m


# ------------------------------------------------------------------------ the node
