"""What the four nodes and the recorder share: startup/shutdown, QoS, message builders.

Process life cycle (`run_node`):
- DDS stays on this machine (`configure_local_dds`) unless the user chose otherwise;
- rclpy's own signal handlers are not installed: SIGINT/SIGTERM set a flag, the spin
  loop ends, and the node shuts down in order: it waits (bounded) until its
  subscribers acknowledged everything it published, writes its count file (parameter
  `count_file`: messages published per topic and final statistics, JSON), and only
  then destroys the node. So a recorder that is still running receives every message;
- a `StartupError` (e.g. a missing model file) is printed to stderr and the process
  exits with status 1.

Cost of rclpy's executor at 1 kHz: every entity of a node is added to the wait set on
every wait, so the nodes keep the set small (measured here: 163 -> 119 us of CPU per
message): no parameter services (parameters are read once at startup, from the
command line or the launch file; `ros2 param` does not reach these nodes), and no
default QoS-event handlers on their subscriptions and publishers. Incompatible QoS is
still reported: once per second the node compares the reliability its inputs'
publishers offer with what it requests and warns once per publisher.
"""

from __future__ import annotations

import array
import faulthandler
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState, PointCloud2, PointField

from cdm_ros.ros_env import configure_local_dds
from cdm_ros.runtime import topics as T
from cdm_ros.runtime.pointcloud import PackedCloud
from cdm_ros.runtime.stamps import ns_to_sec_nanosec
from cdm_ros.runtime.stats import WarningThrottle, write_json_atomic

DIAGNOSTICS_PERIOD_S = 1.0
WARN_PERIOD_S = 2.0
"""Throttle of the bad-input warnings: one per kind (topic and reason) per period."""
ACK_TIMEOUT_S = 3.0
"""Longest wait at shutdown for the subscribers to acknowledge what was published."""


class StartupError(RuntimeError):
    """The node cannot start (bad parameter, missing model file): message for the user."""


# ----------------------------------------------------------------------------- QoS
def qos(depth: int, reliability: str = "reliable") -> QoSProfile:
    """KEEP_LAST(depth), VOLATILE; reliability "reliable" or "best_effort"."""
    if reliability not in ("reliable", "best_effort"):
        raise StartupError(f"reliability must be 'reliable' or 'best_effort', got {reliability!r}")
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=(ReliabilityPolicy.RELIABLE if reliability == "reliable"
                     else ReliabilityPolicy.BEST_EFFORT),
        durability=DurabilityPolicy.VOLATILE)


# ------------------------------------------------------------------ message builders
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
class CountingPublisher:
    """A publisher that counts what it published (for the count file and /diagnostics)."""

    def __init__(self, node: CdmNode, msg_type, topic: T.Topic) -> None:
        self.topic = topic.name
        self.publisher = node.create_publisher(
            msg_type, topic.name, qos(topic.depth),
            event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))
        self.counts = node.published
        self.counts.setdefault(topic.name, 0)

    def publish(self, msg) -> None:
        self.publisher.publish(msg)
        self.counts[self.topic] += 1

    def subscribed(self) -> bool:
        return self.publisher.get_subscription_count() > 0


class CdmNode(Node):
    """Base of the pipeline nodes: parameters, publishers that count, /diagnostics.

    Subclasses implement `diagnostic_values()` -> (level, message, values) and may
    override `spin(executor, stop)` (default: spin until stop) and `final_report()`.
    """

    multithreaded = False
    publishes_diagnostics = True

    def __init__(self, name: str, **kwargs) -> None:
        kwargs.setdefault("start_parameter_services", False)
        super().__init__(name, **kwargs)
        self.published: Counter = Counter()
        self._watched: dict[str, str] = {}  # topic -> requested reliability
        self._throttle = WarningThrottle(WARN_PERIOD_S)
        self._qos_warned: set[tuple[str, str]] = set()
        self.exit_code = 0
        self._pubs: list[CountingPublisher] = []
        self.count_file = self.param("count_file", "", "Write counts here (JSON) at exit.")
        self.input_reliability = self.param(
            "input_reliability", "reliable",
            "QoS reliability of the subscriptions: reliable or best_effort (for a driver "
            "that publishes best effort).")
        self._diagnostics = None
        self.diagnostics_level: int | None = None
        """Level of the last /diagnostics report published (None: none yet)."""
        if self.publishes_diagnostics:
            self._diagnostics = self.publisher(DiagnosticArray, T.DIAGNOSTICS)
        self._diag_timer = self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics)
        self.started = time.monotonic()

    # -- helpers
    def param(self, name: str, default: Any, description: str = "") -> Any:
        return self.declare_parameter(
            name, default, ParameterDescriptor(description=description)).value

    def publisher(self, msg_type, topic: T.Topic) -> CountingPublisher:
        pub = CountingPublisher(self, msg_type, topic)
        self._pubs.append(pub)
        return pub

    def input_qos(self, topic: T.Topic) -> QoSProfile:
        return qos(topic.depth, self.input_reliability)

    def subscribe(self, msg_type, topic: T.Topic, callback, profile: QoSProfile | None = None,
                  **kwargs):
        """A subscription without default event handlers; its publishers' QoS watched."""
        profile = profile or self.input_qos(topic)
        self._watched[topic.name] = (
            "reliable" if profile.reliability == ReliabilityPolicy.RELIABLE else "best_effort")
        return self.create_subscription(
            msg_type, topic.name, callback, profile,
            event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False), **kwargs)

    def _check_qos(self) -> None:
        """Warn once per publisher whose reliability cannot reach our subscription."""
        for topic, wanted in self._watched.items():
            if wanted != "reliable":
                continue  # a best-effort subscription matches every publisher
            for info in self.get_publishers_info_by_topic(topic):
                if info.qos_profile.reliability != ReliabilityPolicy.BEST_EFFORT:
                    continue
                key = (topic, f"{info.node_namespace}/{info.node_name}")
                if key not in self._qos_warned:
                    self._qos_warned.add(key)
                    self.get_logger().warning(
                        f"{topic}: publisher {key[1]} offers BEST_EFFORT, this node "
                        "subscribes RELIABLE: no data will arrive. Start this node with "
                        "-p input_reliability:=best_effort, or publish reliably.")

    def warn_throttled(self, key: str, message: str) -> None:
        """Warn about `key` (e.g. "/joint_states non_finite") at most once per 2 s."""
        suppressed = self._throttle.allow(key, time.monotonic())
        if suppressed is not None:
            more = f" ({suppressed} more since the last warning)" if suppressed else ""
            self.get_logger().warning(message + more)

    def now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    # -- diagnostics
    def diagnostic_values(self) -> tuple[int, str, dict[str, Any]]:
        return 0, "", {}

    def with_rejections(self, values: dict[str, Any], rejected
                        ) -> tuple[int, str, dict[str, Any]]:
        """A diagnostics triple: `values` plus the counts of rejected inputs (a
        ReasonCounter); WARN level when inputs were rejected since the last report."""
        total = rejected.total_count()
        new = total - getattr(self, "_warned_rejections", 0)
        self._warned_rejections = total
        values = {**values, "rejected_inputs": total,
                  **{f"rejected.{k}": v for k, v in sorted(rejected.items())}}
        return (1, "rejected inputs", values) if new else (0, "ok", values)

    def _publish_diagnostics(self) -> None:
        """The 1 Hz report. Its level and message are `diagnostic_values()`'s, as is."""
        self._check_qos()
        self._send_diagnostics()

    def _send_diagnostics(self) -> None:
        # Published only when someone listens: nothing is lost that nobody would get,
        # and a recorder started first sees this node's first diagnostics.
        if self._diagnostics is None or not self._diagnostics.subscribed():
            return
        level, message, values = self.diagnostic_values()
        values = {**values, **{f"published{k}": v for k, v in sorted(self.published.items())}}
        status = diagnostic_status(self.get_name(), values, level, message, "kinova_gen3")
        self._diagnostics.publish(diagnostic_array(self.now_ns(), [status]))
        self.diagnostics_level = level

    def publish_diagnostics_if_worse(self, level: int) -> None:
        """Report now, between the 1 Hz reports, when `level` (what the node's checks
        say at this moment) is worse than the level last published: a stall is then
        on /diagnostics when it is detected, not up to a period later. Call it from the
        executor's thread (where the 1 Hz timer runs too)."""
        if self.diagnostics_level is None or level > self.diagnostics_level:
            self._send_diagnostics()

    # -- life cycle
    def spin(self, executor, stop: threading.Event) -> None:
        while not stop.is_set() and rclpy.ok(context=self.context):
            executor.spin_once(timeout_sec=0.1)

    def final_report(self) -> dict[str, Any]:
        """Extra content of the count file (final statistics)."""
        return self.diagnostic_values()[2]

    def finish(self) -> None:
        """Wait for acknowledgements (bounded), then write the count file."""
        self.destroy_timer(self._diag_timer)
        deadline = time.monotonic() + ACK_TIMEOUT_S
        unacked = []
        for pub in self._pubs:
            left = max(0.0, deadline - time.monotonic())
            if not pub.publisher.wait_for_all_acked(Duration(seconds=left)):
                unacked.append(pub.topic)
        if unacked:
            self.get_logger().warning(f"not acknowledged by every subscriber: {unacked}")
        if self.count_file:
            write_json_atomic(self.count_file, {
                "node": self.get_name(), "published": dict(self.published),
                "unacknowledged_topics": unacked, "final": self.final_report(),
                "uptime_s": time.monotonic() - self.started, "cpu_s": time.process_time()})


def run_node(factory: Callable[[], CdmNode], name: str, args: list[str] | None = None) -> int:
    """Create the node with `factory`, spin until SIGINT/SIGTERM, shut down in order."""
    faulthandler.enable()  # a crash in native code (DDS, onnxruntime) prints the stacks
    configure_local_dds()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    node = None
    try:
        try:
            node = factory()
        except StartupError as err:
            print(f"{name}: error: {err}", file=sys.stderr, flush=True)
            return 1
        executor = (MultiThreadedExecutor(num_threads=2) if node.multithreaded
                    else SingleThreadedExecutor())
        executor.add_node(node)
        try:
            node.spin(executor, stop)
        finally:
            node.finish()
            executor.shutdown(timeout_sec=1.0)
        return node.exit_code
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
