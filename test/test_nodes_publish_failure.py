"""A failed publish (rclpy raises RCLError, a RuntimeError) is counted and survived."""

from __future__ import annotations

from collections import Counter

from cdm_ros.nodes.common import CountingPublisher


class _Node:
    def __init__(self) -> None:
        self.published, self.publish_failures = Counter(), Counter()
        self.warnings: list[str] = []

    def warn_throttled(self, key: str, message: str) -> None:
        self.warnings.append(message)


class _FailingPublisher:
    def publish(self, msg) -> None:
        raise RuntimeError("Failed to publish: client will not receive data")


class _Publisher:
    def publish(self, msg) -> None:
        pass


def _counting(node: _Node, publisher) -> CountingPublisher:
    pub = object.__new__(CountingPublisher)  # no rclpy node needed for the bookkeeping
    pub.topic, pub.node, pub.publisher, pub.counts = "/t", node, publisher, node.published
    node.published["/t"] = 0
    return pub


def test_a_failed_publish_is_counted_warned_and_not_raised() -> None:
    node = _Node()
    pub = _counting(node, _FailingPublisher())
    pub.publish(object())
    assert node.published["/t"] == 0 and node.publish_failures["/t"] == 1
    assert node.warnings and "publish failed" in node.warnings[0]


def test_a_good_publish_is_counted() -> None:
    node = _Node()
    _counting(node, _Publisher()).publish(object())
    assert node.published["/t"] == 1 and not node.publish_failures
