"""A node with `input_batch_s` takes every queued input message per wake, in order."""

from __future__ import annotations

import threading

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from std_msgs.msg import Int32

from cdm_ros.nodes.common import BaseNode, input_batch_param, qos
from cdm_ros.nodes.testing import Probe
from cdm_ros.runtime.topics import Topic

TOPIC_A = Topic("/batch_test_a", "std_msgs/msg/Int32", 500, 1000.0)
TOPIC_B = Topic("/batch_test_b", "std_msgs/msg/Int32", 500, 1000.0)
N = 300


class _BatchingNode(BaseNode):
    PARAMS = (input_batch_param(0.05),)
    publishes_diagnostics = False

    def __init__(self, context: Context) -> None:
        super().__init__("batch_test_node", context=context,
                         parameter_overrides=[Parameter("input_batch_s", value=0.05)])
        self.got: dict[str, list[int]] = {"a": [], "b": []}
        self.batches: list[int] = []
        self.subscribe(Int32, TOPIC_A, lambda m: self.got["a"].append(m.data))
        self.subscribe(Int32, TOPIC_B, lambda m: self.got["b"].append(m.data))

    def take_inputs(self, limit: int = 1000) -> int:
        taken = super().take_inputs(limit)
        self.batches.append(taken)
        return taken


def test_queued_messages_of_every_input_are_taken_in_one_wake_in_order() -> None:
    context = Context()
    rclpy.init(context=context)
    probe = Probe("batch_test_probe")
    node = _BatchingNode(context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    stop = threading.Event()
    try:
        pubs = [probe.node.create_publisher(Int32, t.name, qos(t.depth))
                for t in (TOPIC_A, TOPIC_B)]
        assert probe.spin_until(lambda: all(p.get_subscription_count() for p in pubs), 20.0)
        for i in range(N):  # all queued before the node first wakes
            pubs[0].publish(Int32(data=i))
            pubs[1].publish(Int32(data=-i))
        assert probe.spin_until(lambda: all(p.wait_for_all_acked() for p in pubs), 20.0)
        thread = threading.Thread(target=node.spin, args=(executor, stop))
        thread.start()
        done = threading.Event()
        for _ in range(400):  # up to 20 s on a busy machine
            if len(node.got["a"]) == N and len(node.got["b"]) == N:
                done.set()
                break
            stop.wait(0.05)
        stop.set()
        thread.join(timeout=10.0)
        assert done.is_set(), {k: len(v) for k, v in node.got.items()}
        assert node.got["a"] == list(range(N)) and node.got["b"] == [-i for i in range(N)]
        # the executor delivered one message, the first wake's take the other 2N - 1
        assert node.batches[0] == 2 * N - 1, node.batches[:5]
    finally:
        stop.set()
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
        probe.close()
