"""Validation of incoming sensor messages, before anything reaches the observer or model.

Every check raises `InputRejected` with a short machine-readable `reason` (counted in
/diagnostics, see `REASONS`) and a human message (logged, throttled). A rejected message
produces no output: the nodes never publish what they computed from bad input.

Readers are duck-typed: `msg.name`, `msg.position`, ... as in sensor_msgs/JointState and
geometry_msgs/WrenchStamped, from rclpy, from rosbags or from `runtime.cdr`'s decoders.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from cdm_ros.runtime.cdr import WrenchData
from cdm_ros.runtime.stamps import stamp_to_ns
from cdm_ros.runtime.topics import BASE_FRAME, JOINT_NAMES

REASONS: tuple[str, ...] = (
    "non_finite",      # NaN or Inf in a used field
    "joint_names",     # a required joint missing, or duplicated
    "field_length",    # a used array's length differs from name's
    "frame_id",        # wrench or cloud in another frame than base_link
    "out_of_order",    # stamp not newer than the stream's previous one
    "stale",           # stamp older than the newest sample already processed
    "zero_stamp",      # header.stamp not set
    "cloud_datatype",  # PointCloud2 field with a datatype code outside 1..8 (e.g. 0)
    "cloud_fields",    # PointCloud2 without x, y or z, or with a duplicated field
    "cloud_layout",    # PointCloud2 field count != 1, field outside the point, short data
    "out_of_bounds",   # a wrench or joint torque beyond what the arm can physically see
    "spacing_short",   # joined sample closer to the previous one than the sample period
    "spacing_long",    # joined sample further from the previous one (not yet a gap)
    "encoding",        # serialized bytes that do not decode as the topic's type
)


class InputRejected(ValueError):
    """A message that must not be used. `reason` is one of REASONS."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


def _finite(values: np.ndarray, what: str) -> np.ndarray:
    if not np.all(np.isfinite(values)):
        raise InputRejected("non_finite", f"{what} contains NaN or Inf")
    return values


def header_stamp_ns(msg) -> int:
    """msg.header.stamp in ns; a zero stamp (never set by the driver) is rejected."""
    ns = stamp_to_ns(msg.header.stamp)
    if ns <= 0:
        raise InputRejected("zero_stamp", "header.stamp is zero (not set by the publisher)")
    return ns


class JointStateReader:
    """Reads the 7 arm joints of a JointState by name, in `joint_names` order.

    Extra joints (e.g. a gripper's) are ignored; a missing or duplicated arm joint, an
    array whose length differs from `name`'s, or a non-finite value rejects the message.
    Index maps are cached per name list, so a driver with a fixed order costs one tuple
    comparison per message.
    """

    def __init__(self, joint_names: Sequence[str] = JOINT_NAMES) -> None:
        self.joint_names = tuple(joint_names)
        self._cache: dict[tuple[str, ...], np.ndarray] = {}

    def index(self, names: Sequence[str]) -> np.ndarray:
        """Positions (7,) of `joint_names` within the message's `names`."""
        key = tuple(names)
        idx = self._cache.get(key)
        if idx is not None:
            return idx
        if len(set(key)) != len(key):
            raise InputRejected("joint_names", f"duplicated joint names in {list(key)}")
        missing = [n for n in self.joint_names if n not in key]
        if missing:
            raise InputRejected(
                "joint_names", f"joints {missing} missing (got {list(key)}, expected "
                f"{list(self.joint_names)})")
        idx = np.array([key.index(n) for n in self.joint_names], dtype=int)
        if len(self._cache) < 16:
            self._cache[key] = idx
        return idx

    def read(self, msg, fields: Sequence[str] = ("position", "velocity", "effort")
             ) -> tuple[np.ndarray, ...]:
        """The requested fields, each (7,) float64 in `joint_names` order.

        Units as in sensor_msgs/JointState: position rad, velocity rad/s, effort N m.
        """
        idx = self.index(msg.name)
        n = len(msg.name)
        out = []
        for field in fields:
            values = np.asarray(getattr(msg, field), dtype=float)
            if values.shape != (n,):
                raise InputRejected(
                    "field_length", f"JointState.{field} has {values.size} values for "
                    f"{n} names")
            out.append(_finite(values[idx], f"JointState.{field}"))
        return tuple(out)


def require_frame(msg, frame_id: str = BASE_FRAME, what: str = "message") -> None:
    """InputRejected('frame_id') unless msg.header.frame_id is `frame_id`: the nodes do
    no transforms, so data in another frame would be used as if it were in base_link."""
    if msg.header.frame_id != frame_id:
        raise InputRejected("frame_id", f"{what} in frame {msg.header.frame_id!r}, "
                            f"expected {frame_id!r}")


def read_wrench(msg, frame_id: str = BASE_FRAME) -> np.ndarray:
    """(6,) [force x y z (N), torque x y z (N m)] of a WrenchStamped in `frame_id`."""
    require_frame(msg, frame_id, "wrench")
    if isinstance(msg, WrenchData):
        values = np.array(msg.values, dtype=float)
    else:
        f, t = msg.wrench.force, msg.wrench.torque
        values = np.array([f.x, f.y, f.z, t.x, t.y, t.z], dtype=float)
    return _finite(values, "WrenchStamped.wrench")


DEFAULT_MAX_FORCE_N = 1000.0
"""Largest plausible |F_ext| (N). The contacts this package estimates apply 10-25 N each
(README), and ISO/TS 15066 allows transient contacts of collaborative operation twice
its quasi-static limits (65-220 N by body region), so at most 440 N. 1000 N is 20 times
the largest trained total and twice that: a larger value is a unit error (mN, raw
counts), a runaway estimate, or a corrupted message, not a contact."""
DEFAULT_MAX_TORQUE_NM = 300.0
"""Largest plausible |T_ext| about the base origin (N m): 1000 N about 0.3 m, or about
three times the largest actuator's saturation torque (105 N m), which also bounds what
the arm resists without being driven back."""
DEFAULT_JOINT_TORQUE_FACTOR = 2.0
"""Largest plausible |tau_ext_j| as a multiple of joint j's actuator saturation torque
(`cdm_ros.robot.loaders.torque_limits()`: 105 / 52 N m): beyond saturation the joint
cannot hold the contact, so an estimate at twice it is not a measurement."""


class PhysicalBounds:
    """Magnitude limits on cdm_node's inputs; beyond them InputRejected('out_of_bounds').

    joint_torque_nm: (7,) largest |tau_ext_j| (N m), joint order joint_1..7; force_n:
    largest |F_ext| (N, Euclidean norm); torque_nm: largest |T_ext| (N m, norm), both
    of the external base wrench in base_link. Checked after finiteness: a NaN is
    `non_finite`, not out of bounds.
    """

    def __init__(self, joint_torque_nm: Sequence[float], force_n: float = DEFAULT_MAX_FORCE_N,
                 torque_nm: float = DEFAULT_MAX_TORQUE_NM) -> None:
        self.joint_torque_nm = np.asarray(joint_torque_nm, dtype=float).reshape(-1)
        if (len(self.joint_torque_nm) != len(JOINT_NAMES) or not force_n > 0
                or not torque_nm > 0 or not np.all(self.joint_torque_nm > 0)):
            raise ValueError("bounds must be > 0, one joint torque bound per arm joint")
        self.force_n, self.torque_nm = float(force_n), float(torque_nm)

    @classmethod
    def for_gen3(cls, joint_torque_factor: float = DEFAULT_JOINT_TORQUE_FACTOR,
                 force_n: float = DEFAULT_MAX_FORCE_N,
                 torque_nm: float = DEFAULT_MAX_TORQUE_NM) -> PhysicalBounds:
        """The defaults: `joint_torque_factor` times the Gen3's actuator limits."""
        from cdm_ros.robot.loaders import torque_limits  # the robot model, on demand

        return cls(joint_torque_factor * torque_limits(), force_n, torque_nm)

    def check_joint_torque(self, tau: np.ndarray) -> np.ndarray:
        """tau (7,) N m in joint_1..7 order, returned; out_of_bounds beyond the limits."""
        over = np.flatnonzero(np.abs(tau) > self.joint_torque_nm)
        if len(over):
            j = int(over[0])
            raise InputRejected(
                "out_of_bounds", f"|tau_ext| of {JOINT_NAMES[j]} is {abs(tau[j]):.1f} N m, "
                f"above {self.joint_torque_nm[j]:g} N m")
        return tau

    def check_wrench(self, wrench: np.ndarray) -> np.ndarray:
        """wrench (6,) [force N, torque N m], returned; out_of_bounds beyond the limits."""
        f, t = wrench[:3], wrench[3:6]  # 1 kHz: a dot product costs a fifth of norm()
        force, torque = math.sqrt(f @ f), math.sqrt(t @ t)
        if force > self.force_n:
            raise InputRejected("out_of_bounds", f"|F_ext| is {force:.1f} N, above "
                                f"{self.force_n:g} N")
        if torque > self.torque_nm:
            raise InputRejected("out_of_bounds", f"|T_ext| is {torque:.1f} N m, above "
                                f"{self.torque_nm:g} N m")
        return wrench


class StreamClock:
    """Per-stream stamp order: each new stamp must be newer than the stream's last one.

    A stamp more than `restart_s` older than the last one is not an out-of-order sample
    but a restarted source (a driver or bag replay started again): the clock accepts it,
    and `check` returns True so the caller can drop its state (the "jump back in time"
    of tf). Smaller steps back are rejected as out of order.
    """

    def __init__(self, restart_s: float = 1.0) -> None:
        self.restart_ns = int(restart_s * 1e9)
        self.last_ns: int | None = None

    def check(self, stamp_ns: int) -> bool:
        """Accept stamp_ns (and remember it); True when it restarts the stream.

        Raises InputRejected('out_of_order') for a stamp not after the previous one.
        """
        last = self.last_ns
        if last is not None and stamp_ns <= last:
            if last - stamp_ns > self.restart_ns:
                self.last_ns = stamp_ns
                return True
            raise InputRejected(
                "out_of_order", f"stamp {stamp_ns * 1e-9:.6f} s is not after the previous "
                f"one ({last * 1e-9:.6f} s)")
        self.last_ns = stamp_ns
        return False

    def reset(self) -> None:
        self.last_ns = None


class StreamClocks:
    """The `StreamClock`s of a node's input streams, restarted together: a source that
    restarts (one stream's stamps jump back) makes the others' last stamps meaningless."""

    def __init__(self, streams, restart_s: float = 1.0) -> None:
        self.clocks = {s: StreamClock(restart_s) for s in streams}

    def check(self, stream, stamp_ns: int) -> bool:
        """`StreamClock.check` on `stream`; on a restart every clock starts again from
        this stamp's stream (True returned: the caller drops its state)."""
        if not self.clocks[stream].check(stamp_ns):
            return False
        for clock in self.clocks.values():
            clock.reset()
        self.clocks[stream].check(stamp_ns)
        return True
