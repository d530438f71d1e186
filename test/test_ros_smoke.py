"""rclpy from the pip wheels really moves a sensor_msgs/JointState over local DDS."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time

import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from cdm_ros.ros_env import configure_local_dds

TIMEOUT_S = 10.0
JOINT_NAMES = [f"joint_{i}" for i in range(1, 8)]
POSITION = [0.1, -0.2, 0.3, -0.4, 0.5, -0.6, 0.7]
VELOCITY = [0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07]
EFFORT = [1.5, -2.5, 3.5, -4.5, 5.5, -6.5, 7.5]
QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE
)


def make_joint_state() -> JointState:
    msg = JointState()
    msg.name = list(JOINT_NAMES)
    msg.position = list(POSITION)
    msg.velocity = list(VELOCITY)
    msg.effort = list(EFFORT)
    return msg


def assert_joint_state(msg: JointState) -> None:
    assert list(msg.name) == JOINT_NAMES
    assert list(msg.position) == POSITION
    assert list(msg.velocity) == VELOCITY
    assert list(msg.effort) == EFFORT
    assert msg.header.frame_id == "base_link"


def test_dds_environment_is_local() -> None:
    """conftest pinned this session to its own domain; discovery defaults to localhost."""
    assert os.environ["ROS_DOMAIN_ID"] == str(1 + os.getpid() % 100)  # see conftest.py
    assert os.environ[
        "ROS_AUTOMATIC_DISCOVERY_RANGE"
    ]  # LOCALHOST unless the user chose
    assert os.environ["RMW_IMPLEMENTATION"]


def test_joint_state_round_trip_over_local_dds() -> None:
    context = Context()
    rclpy.init(context=context)
    executor = None
    nodes = []
    try:
        executor = SingleThreadedExecutor(context=context)
        pub_node = rclpy.create_node("cdm_smoke_publisher", context=context)
        sub_node = rclpy.create_node("cdm_smoke_subscriber", context=context)
        nodes = [pub_node, sub_node]
        received: list[JointState] = []
        sub_node.create_subscription(
            JointState, "cdm_smoke/joint_states", received.append, QOS
        )
        publisher = pub_node.create_publisher(JointState, "cdm_smoke/joint_states", QOS)
        for node in nodes:
            executor.add_node(node)

        deadline = time.monotonic() + TIMEOUT_S
        sent = 0
        while not received and time.monotonic() < deadline:
            msg = make_joint_state()
            msg.header.stamp = pub_node.get_clock().now().to_msg()
            msg.header.frame_id = "base_link"
            publisher.publish(msg)
            sent += 1
            executor.spin_once(timeout_sec=0.05)
        assert received, (
            f"no JointState received within {TIMEOUT_S:.0f} s after {sent} publishes on "
            f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID')} "
            f"RMW_IMPLEMENTATION={os.environ.get('RMW_IMPLEMENTATION')} "
            f"ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE')}"
        )
        assert_joint_state(received[0])
    finally:
        if executor is not None:
            executor.shutdown()
        for node in nodes:
            node.destroy_node()
        if context.ok():
            rclpy.shutdown(context=context)


PUBLISHER_SCRIPT = textwrap.dedent(
    """
    import sys, time
    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = rclpy.create_node("cdm_smoke_remote_publisher")
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                     reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(JointState, "cdm_smoke/remote_joint_states", qos)
    msg = JointState()
    msg.header.frame_id = "base_link"
    msg.name = {names!r}
    msg.position = {position!r}
    msg.velocity = {velocity!r}
    msg.effort = {effort!r}
    print("publishing", flush=True)
    deadline = time.monotonic() + {lifetime!r}
    while time.monotonic() < deadline:
        pub.publish(msg)
        time.sleep(0.05)
    node.destroy_node()
    rclpy.shutdown()
    """
).format(
    names=JOINT_NAMES,
    position=POSITION,
    velocity=VELOCITY,
    effort=EFFORT,
    lifetime=TIMEOUT_S + 5.0,
)


def test_joint_state_between_processes_over_local_dds() -> None:
    """A second process on the same domain reaches us (discovery over localhost)."""
    proc = subprocess.Popen(
        [sys.executable, "-c", PUBLISHER_SCRIPT],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    context = Context()
    rclpy.init(context=context)
    node = None
    try:
        node = rclpy.create_node("cdm_smoke_remote_subscriber", context=context)
        received: list[JointState] = []
        node.create_subscription(
            JointState, "cdm_smoke/remote_joint_states", received.append, QOS
        )
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + TIMEOUT_S
        while not received and time.monotonic() < deadline and proc.poll() is None:
            executor.spin_once(timeout_sec=0.05)
        executor.shutdown()
        if not received:
            proc.kill()
            output, _ = proc.communicate(timeout=5)
            pytest.fail(
                f"no JointState from the publisher process within {TIMEOUT_S:.0f} s "
                f"(exit status {proc.returncode}); its output:\n{output}"
            )
        assert_joint_state(received[0])
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if node is not None:
            node.destroy_node()
        if context.ok():
            rclpy.shutdown(context=context)


def test_configure_local_dds_respects_user_settings(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    monkeypatch.setenv("RMW_IMPLEMENTATION", "rmw_cyclonedds_cpp")
    monkeypatch.setenv("ROS_DOMAIN_ID", "42")
    configure_local_dds()
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    assert os.environ["RMW_IMPLEMENTATION"] == "rmw_cyclonedds_cpp"
    assert os.environ["ROS_DOMAIN_ID"] == "42"
    configure_local_dds(domain_id=7)
    assert os.environ["ROS_DOMAIN_ID"] == "7"


def test_configure_local_dds_defaults(monkeypatch: pytest.MonkeyPatch) -> None:
    for var in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION", "ROS_DOMAIN_ID"):
        monkeypatch.delenv(var, raising=False)
    configure_local_dds()
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert os.environ["RMW_IMPLEMENTATION"] == "rmw_fastrtps_cpp"
    assert "ROS_DOMAIN_ID" not in os.environ
    with pytest.raises(ValueError):
        configure_local_dds(domain_id=500)
