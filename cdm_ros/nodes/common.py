"""What the four nodes and the recorder share: the base node class, startup/shutdown, QoS.

Process life cycle (`run_node`):
- `--help` prints the node's parameters (`params.Param` tables: COMMON below and the
  node class's PARAMS); a wrong command line, a parameter of the wrong type or out of
  range, or a `StartupError` (e.g. a missing model file) is one line on stderr and exit
  status 1 (2 for an argument the node does not know), never a traceback;
- DDS stays on this machine (`configure_local_dds`) unless the user chose otherwise;
- rclpy's own signal handlers are not installed: SIGINT/SIGTERM set a flag (installed
  before rclpy.init, so a stop during startup is a flag too; during the imports before
  that, `cdm_ros.nodes` ends the process quietly), the spin loop ends, and the node shuts
  down in order: it waits (bounded) until its subscribers acknowledged everything it
  published, writes its count file (parameter `count_file`: messages published per
  topic and final statistics, JSON), and only then destroys the node. So a recorder that
  is still running receives every message.

Parameters: declared from the tables with a ParameterDescriptor (description with
unit, FloatingPointRange / IntegerRange, read_only: every parameter is read once at
startup), and the parameter services are on, so `ros2 param list/get/describe` reach
every node. Their cost: rclpy's executor adds every entity of a node to the wait set on
every wait, and the services add six; on dob_node at 1 kHz that was within the
run-to-run spread of the node's CPU per sample, so they stay on (figures and method:
docs/eval/settings.md#parameter-services). The subscriptions
and publishers still get no default QoS-event handlers; incompatible QoS is still
reported: once per second the node compares the reliability its inputs' publishers
offer with what it requests and warns once per publisher.
"""

from __future__ import annotations

import faulthandler
import os
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from cdm_ros.files import write_json_atomic
from cdm_ros.nodes.messages import (
    diagnostic_array,
    diagnostic_status,
)
from cdm_ros.nodes.params import Param, ParameterError, check_unique, help_lines
from cdm_ros.ros_env import configure_local_dds
from cdm_ros.runtime import topics as T
from cdm_ros.runtime.stats import WarningThrottle

DIAGNOSTICS_PERIOD_S = 1.0
WARN_PERIOD_S = 2.0
"""Throttle of the bad-input warnings: one per kind (topic and reason) per period."""
TAKE_LIMIT = 1000
"""Most messages `take_inputs` takes from one subscription per wake (1 s at 1 kHz), so
that a flood cannot starve the timers."""
ACK_TIMEOUT_S = 3.0
"""Longest wait at shutdown for the subscribers to acknowledge what was published."""


HELP_FLAGS = ("-h", "--help")
EXIT_USAGE = 2
"""Exit status of a command line the node does not understand (1: it cannot start)."""

COMMON = check_unique((
    Param("count_file", "", "Write the counts of published messages and the final "
          "statistics here (JSON) at exit; '' = none."),
    Param("input_reliability", "reliable", "QoS reliability of the subscriptions "
          "(best_effort for a driver that publishes best effort).",
          choices=("reliable", "best_effort")),
))
"""Parameters of every node."""


def input_batch_param(default_s: float) -> Param:
    """The `input_batch_s` parameter of a node with 1 kHz inputs (see `BaseNode.spin`)."""
    return Param("input_batch_s", default_s, "Longest time input messages queue before "
                 "the node takes all of them at once: rclpy's cost per wake (~0.1-0.2 ms "
                 "on a 2-core machine) is paid once per batch instead of once per "
                 "message; each message waits at most this long (0 = each as it arrives).",
                 "s", 0.0, 0.1)


class StartupError(RuntimeError):
    """The node cannot start (bad parameter, missing model file): message for the user."""


def all_params(node_class: type) -> tuple[Param, ...]:
    """COMMON + the node class's PARAMS (names unique)."""
    return check_unique((*COMMON, *getattr(node_class, "PARAMS", ())))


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


class CountingPublisher:
    """A publisher that counts what it published (for the count file and /diagnostics)."""

    def __init__(self, node: BaseNode, msg_type, topic: T.Topic) -> None:
        self.topic = topic.name
        self.node = node
        self.publisher = node.create_publisher(
            msg_type, topic.name, qos(topic.depth),
            event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))
        self.counts = node.published
        self.counts.setdefault(topic.name, 0)

    def publish(self, msg) -> None:
        """Publish and count; a failed publish (rclpy's RCLError, a RuntimeError: e.g. a
        reliable subscriber that stopped reading while the history is full) is counted
        in `publish_failures/<topic>`, warned (throttled) and survived, not raised."""
        try:
            self.publisher.publish(msg)
        except RuntimeError as err:
            self.node.publish_failures[self.topic] += 1
            self.node.warn_throttled(f"publish {self.topic}",
                                     f"{self.topic}: publish failed ({err}); message lost")
            return
        self.counts[self.topic] += 1

    def subscribed(self) -> bool:
        return self.publisher.get_subscription_count() > 0


class BaseNode(Node):
    """Base of the pipeline nodes: parameters, publishers that count, /diagnostics.

    Subclasses implement `diagnostic_values()` -> (level, message, values) and may
    override `spin(executor, stop)` (default: spin until stop) and `final_report()`.
    """

    multithreaded = False
    publishes_diagnostics = True
    PARAMS: tuple[Param, ...] = ()
    """The node's own parameters (`COMMON` come first, for every node)."""

    def __init__(self, name: str, **kwargs) -> None:
        super().__init__(name, **kwargs)
        self.published: Counter = Counter()
        self.publish_failures: Counter = Counter()
        self._watched: dict[str, str] = {}  # topic -> requested reliability
        self._throttle = WarningThrottle(WARN_PERIOD_S)
        self._qos_warned: set[tuple[str, str]] = set()
        self.exit_code = 0
        self._pubs: list[CountingPublisher] = []
        self._inputs: list[tuple[Any, Callable[[Any], None]]] = []
        self._specs = {p.name: p for p in all_params(type(self))}
        self.count_file = self.param("count_file")
        self.input_reliability = self.param("input_reliability")
        self.input_batch_s = self.param("input_batch_s") if "input_batch_s" in self._specs else 0.0
        self._diagnostics = None
        self.diagnostics_level: int | None = None
        """Level of the last /diagnostics report published (None: none yet)."""
        if self.publishes_diagnostics:
            self._diagnostics = self.publisher(DiagnosticArray, T.DIAGNOSTICS)
        self._diag_timer = self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics)
        self.started = time.monotonic()

    # -- parameters
    def param(self, name: str, default: Any = None) -> Any:
        """Declare parameter `name` of the node's table (`PARAMS`, `COMMON`) and return
        its value, checked: ParameterError (one line naming it and what it expects) for
        a wrong type or an out-of-range value. `default` replaces the table's when the
        node derives it (e.g. from other parameters)."""
        spec = self._specs[name]
        if default is not None:
            spec = replace(spec, default=default)
        # rclpy keeps the command line's and the parameter files' values in
        # Node._parameter_overrides (Jazzy's 7.1 as later releases). Reading the value
        # here lets the table check it (and turn an integer given for a double into a
        # double) before rclpy's statically typed declaration, which would raise
        # InvalidParameterTypeException / InvalidParameterValueException tracebacks.
        overrides = getattr(self, "_parameter_overrides", None)
        if overrides is None:  # another rclpy: let it apply the override, report a refusal
            return self._declare_by_rclpy(spec)
        override = overrides.get(name)
        value = spec.check(spec.default if override is None else override.value)
        self.declare_parameter(name, value, spec.descriptor(), ignore_override=True)
        return value

    def _declare_by_rclpy(self, spec: Param) -> Any:
        """Declaration with rclpy applying the override (no integer-for-double then)."""
        from rclpy.exceptions import (
            InvalidParameterTypeException,
            InvalidParameterValueException,
        )

        try:
            value = self.declare_parameter(spec.name, spec.check(spec.default),
                                           spec.descriptor()).value
        except (InvalidParameterTypeException, InvalidParameterValueException) as err:
            raise ParameterError(f"parameter '{spec.name}' expects {spec.expects()} "
                                 f"({' '.join(str(err).split())})") from None
        return spec.check(value)

    def warn_unknown_parameters(self, others: Sequence[str] = ()) -> None:
        """One warning naming values given for parameters this node does not have (a
        typo would otherwise be ignored silently); `others`: parameters of the other
        nodes of the process (a global -p reaches every node of it)."""
        given = set(getattr(self, "_parameter_overrides", {}))
        unknown = sorted(given - set(self._specs) - set(others) - {"use_sim_time"})
        if unknown:
            self.get_logger().warning(
                f"ignoring unknown parameters {unknown} (the node's --help lists its "
                "parameters)")

    # -- helpers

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
        sub = self.create_subscription(
            msg_type, topic.name, callback, profile,
            event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False), **kwargs)
        self._inputs.append((sub, callback))
        return sub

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
        values = {**values, **{f"published{k}": v for k, v in sorted(self.published.items())},
                  **{f"publish_failures{k}": v
                     for k, v in sorted(self.publish_failures.items())}}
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
        """Serve callbacks until `stop`. With `input_batch_s` > 0 the node wakes at most
        once per that period and then takes everything queued on every input
        (`take_inputs`): rclpy's cost per wake (building the wait set, ~0.1-0.2 ms of
        Python) is paid once per batch instead of once per message."""
        spin_batched(executor, stop, self.context, self.input_batch_s, self.take_inputs)

    def take_inputs(self, limit: int = TAKE_LIMIT) -> int:
        """Take the messages already queued on every subscription (at most `limit` per
        subscription) and run their callbacks, in the executor's thread (every node's
        executor is single-threaded). Returns how many were taken.

        The take is rclpy's own (`Subscription.handle.take_message`, what the executor
        calls, in Jazzy as in later releases); the messages of one topic keep their
        order, topics are taken one after the other (the nodes join streams by stamp).
        """
        taken = 0
        for sub, callback in self._inputs:
            for _ in range(limit):
                with sub.handle:
                    got = sub.handle.take_message(sub.msg_type, sub.raw)
                if got is None:
                    break
                callback(got[0])
                taken += 1
        return taken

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
                "publish_failures": dict(self.publish_failures),
                "unacknowledged_topics": unacked, "final": self.final_report(),
                "uptime_s": time.monotonic() - self.started, "cpu_s": time.process_time()})


def spin_batched(executor, stop: threading.Event, context, period_s: float,
                 take: Callable[[], int]) -> None:
    """Serve the executor's callbacks until `stop`; with period_s > 0 wake at most once
    per period_s and then `take()` everything queued (`BaseNode.take_inputs`)."""
    while not stop.is_set() and rclpy.ok(context=context):
        executor.spin_once(timeout_sec=0.1)
        if period_s > 0:
            woke = time.monotonic()
            take()
            rest = woke + period_s - time.monotonic()
            if rest > 0:
                stop.wait(rest)


def spin_group(nodes: Sequence[BaseNode], executor, stop: threading.Event) -> None:
    """Spin nodes that share one executor (one thread): a single node by its own
    `spin`; several batched together at the shortest `input_batch_s` among them."""
    if len(nodes) == 1:
        nodes[0].spin(executor, stop)
        return
    periods = [n.input_batch_s for n in nodes if n.input_batch_s > 0]
    spin_batched(executor, stop, nodes[0].context, min(periods, default=0.0),
                 lambda: sum(n.take_inputs() for n in nodes))


def split_args(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """(the node's own arguments, the ROS arguments) of a command line without the
    program name: ROS arguments are those of each `--ros-args ... [--]` section."""
    own, ros, in_ros = [], [], False
    for arg in argv:
        if arg == "--ros-args":
            in_ros = True
        elif in_ros and arg == "--":
            in_ros = False
        else:
            (ros if in_ros else own).append(arg)
    return own, ros


def node_help(node_class: type, name: str, executable: str) -> str:
    """`--help`: what the node is, how to give parameters, each with type and default."""
    doc = (sys.modules[node_class.__module__].__doc__ or "").strip().splitlines()
    lines = [f"usage: {executable} [--help] [--ros-args [-p NAME:=VALUE] "
             "[--params-file FILE] [-r FROM:=TO] ...]", ""]
    if doc:
        lines += [doc[0], ""]
    lines += [f"Node name '{name}'. Parameters (read once at startup, so read-only;",
              "`ros2 param list/get/describe` show them):"]
    lines += help_lines(all_params(node_class))
    lines += ["", "Every parameter is documented in the package's parameter file,",
              "share/cdm_ros/config/cdm_ros.yaml (what `ros2 launch cdm_ros cdm.launch.py`",
              "uses; give it to one node with --ros-args --params-file FILE)."]
    return "\n".join(lines)


def _error(name: str, message: str) -> None:
    print(f"{name}: error: {message}", file=sys.stderr, flush=True)


def run_node(factory: Callable[[], BaseNode], name: str, args: list[str] | None = None) -> int:
    """Create the node with `factory` (its class), spin until SIGINT/SIGTERM, shut down
    in order. `args`: the command line without the program name (default: sys.argv's).

    `--help` / `-h` (also after --ros-args) prints the parameters, status 0. Arguments
    of the node's own (before --ros-args) other than those: one line, status 2. A
    command line rcl refuses, a parameter of the wrong type or out of range, and any
    StartupError: one line on stderr, status 1. A SIGINT or SIGTERM at any point of
    the startup stops the node as soon as it is constructed (status 0)."""
    return run_nodes(lambda: [[factory()]], name, args,
                     lambda executable: node_help(factory, name, executable))


def run_nodes(build: Callable[[], list[list[BaseNode]]], name: str,
              args: list[str] | None, help_text: Callable[[str], str]) -> int:
    """`run_node` for several nodes in one process (`composed_node`): `build()` returns
    groups of nodes; each group shares one executor and one thread (the first group
    the main thread), so nodes that call each other directly go in one group. Every
    node is finished in order at the end (acknowledgements, count file); the exit
    status is the worst node's (1 if a group's thread raised)."""
    faulthandler.enable()  # a crash in native code (DDS, onnxruntime) prints the stacks
    argv = list(sys.argv[1:] if args is None else args)
    own, ros = split_args(argv)
    executable = os.path.basename(sys.argv[0]).removesuffix(".py") or name
    if any(a in HELP_FLAGS for a in own + ros):
        try:
            print(help_text(executable), flush=True)
        except BrokenPipeError:  # `cdm_node --help | head`
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    if own:
        _error(name, f"unknown argument {own[0]!r} (parameters go after --ros-args as "
               f"-p NAME:=VALUE; `{executable} --help` lists them)")
        return EXIT_USAGE
    # Our handlers first (before rclpy.init, the node's construction and the model
    # loading): a stop request during startup is then a flag, not a traceback.
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    configure_local_dds()
    try:
        rclpy.init(args=[sys.argv[0], *argv], signal_handler_options=SignalHandlerOptions.NO)
    except RuntimeError as err:  # rcl's UnknownROSArgsError, RCLError (bad params file)
        what = ("unknown ROS arguments" if type(err).__name__ == "UnknownROSArgsError"
                else "ROS arguments")
        _error(name, f"{what}: {str(err).splitlines()[0] if str(err) else type(err).__name__}")
        return 1
    groups: list[list[BaseNode]] = []
    try:
        try:
            groups = build()
        except (StartupError, ParameterError) as err:
            _error(name, str(err))
            return 1
        nodes = [n for group in groups for n in group]
        for node in nodes:
            node.warn_unknown_parameters([p for other in nodes if other is not node
                                          for p in other._specs])
        return _spin_groups(groups, stop)
    finally:
        for node in (n for group in groups for n in group):
            node.destroy_node()
        rclpy.try_shutdown()


def _spin_groups(groups: list[list[BaseNode]], stop: threading.Event) -> int:
    """Spin every group (the first here, the others in threads) until `stop`, then
    finish every node and shut the executors down; the exit status."""
    executors = []
    for group in groups:
        executor = (MultiThreadedExecutor(num_threads=2)
                    if any(n.multithreaded for n in group) else SingleThreadedExecutor())
        for node in group:
            executor.add_node(node)
        executors.append(executor)
    failed = threading.Event()

    def spin(group: list[BaseNode], executor) -> None:
        try:
            spin_group(group, executor, stop)
        except BaseException:
            failed.set()
            raise
        finally:
            stop.set()  # one group ending ends the process

    threads = [threading.Thread(target=spin, args=(g, e), name=g[0].get_name(), daemon=True)
               for g, e in zip(groups[1:], executors[1:])]
    for thread in threads:
        thread.start()
    try:
        spin(groups[0], executors[0])
    finally:
        for thread in threads:
            thread.join(timeout=5.0)
        for group in groups:
            for node in group:
                node.finish()
        for executor in executors:
            executor.shutdown(timeout_sec=1.0)
    return max([1 if failed.is_set() else 0, *(n.exit_code for g in groups for n in g)])
