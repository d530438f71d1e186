"""The recorder: every topic of the pipeline into a rosbag2, nothing decoded, nothing lost.

    python -m cdm_ros.nodes.recorder_node --ros-args -p bag:=DIR [-p topics:=[...]]
        [-p storage:=mcap] [-p published_counts_dir:=DIR] [-p count_file:=F]

One RAW subscription per topic (rclpy `create_subscription(..., raw=True)`: the
callback gets the CDR bytes), RELIABLE (`input_reliability:=best_effort` to record a
best-effort driver), KEEP_LAST depth 5000 (5 s at 1 kHz), written
with `cdm_ros.bag.writer.BagWriter` (mcap, bag version 9, Jazzy types). On SIGINT or
SIGTERM it stops taking new work only once the queues are drained (no callback for
0.3 s), closes the bag, and stores in its metadata the counts per topic it recorded
and, from `published_counts_dir` (the nodes' count files, `*.json`), what each node
published, for `cdm score` to compare. Stop it after the nodes it records.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path

from rclpy.executors import SingleThreadedExecutor

from cdm_ros.bag.writer import BagWriter
from cdm_ros.nodes.common import BaseNode, StartupError, input_batch_param, qos, run_node
from cdm_ros.nodes.params import Param, check_unique
from cdm_ros.runtime import topics as T

NODE_NAME = T.RECORDER_NODE
DRAIN_QUIET_S = 0.3
DRAIN_MAX_S = 10.0


def _msg_class(msgtype: str):
    """The rclpy message class of "pkg/msg/Type"."""
    import importlib

    pkg, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


PARAMS = check_unique((
    input_batch_param(0.02),
    Param("bag", "", "rosbag2 folder to create (required; must not exist).",
          default_note="required: give it per run, -p bag:=DIR"),
    Param("topics", tuple(t.name for t in T.ALL_TOPICS), "Topics to record (of the "
          "pipeline's: cdm_ros.runtime.topics)."),
    Param("storage", "mcap", "Storage plugin of the bag.", choices=("mcap", "sqlite3")),
    Param("published_counts_dir", "", "Folder of the nodes' count files (*.json), stored "
          "in the bag's metadata for `cdm score` ('' = none)."),
))
"""The recorder's parameters (plus `common.COMMON`)."""


class RecorderNode(BaseNode):
    publishes_diagnostics = False  # it records /diagnostics; its counts go to the bag
    PARAMS = PARAMS

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        bag, names = self.param("bag"), self.param("topics")
        storage = self.param("storage")
        self.counts_dir = self.param("published_counts_dir")
        if not bag:
            raise StartupError("parameter 'bag' (output folder) is required")
        unknown = [n for n in names if n not in T.TOPICS_BY_NAME]
        if unknown:
            raise StartupError(f"unknown topics {unknown}; known: {sorted(T.TOPICS_BY_NAME)}")
        topics = [T.TOPICS_BY_NAME[n] for n in names]
        try:
            self.bag = BagWriter(bag, topics, storage)
        except (FileExistsError, ValueError) as err:
            raise StartupError(str(err)) from err
        self.callbacks = 0
        for topic in topics:
            self.subscribe(_msg_class(topic.msgtype), topic, self._writer(topic.name),
                           qos(T.RECORDER_DEPTH, self.input_reliability), raw=True)
        self.get_logger().info(f"recording {len(topics)} topics into {bag}")

    def _writer(self, topic: str):
        clock = self.get_clock()

        def write(data: bytes) -> None:
            self.bag.write(topic, clock.now().nanoseconds, data)
            self.callbacks += 1

        return write

    def spin(self, executor: SingleThreadedExecutor, stop: threading.Event) -> None:
        super().spin(executor, stop)
        # Drain what DDS already delivered (and acknowledged) before closing.
        deadline = time.monotonic() + DRAIN_MAX_S
        quiet_since, seen = time.monotonic(), self.callbacks
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
            if self.callbacks != seen:
                quiet_since, seen = time.monotonic(), self.callbacks
            elif time.monotonic() - quiet_since > DRAIN_QUIET_S:
                break

    def _published_counts(self) -> dict:
        out = {}
        if self.counts_dir and Path(self.counts_dir).is_dir():
            for path in sorted(Path(self.counts_dir).glob("*.json")):
                try:
                    data = json.loads(path.read_text())
                except (OSError, json.JSONDecodeError) as err:
                    self.get_logger().warning(f"{path}: unreadable count file ({err})")
                    continue
                if data.get("node") and data.get("node") != NODE_NAME:
                    out[data["node"]] = data
        return out

    def diagnostic_values(self):
        return 0, "recording", {f"recorded{k}": v for k, v in sorted(self.bag.counts.items())}

    def finish(self) -> None:
        published = self._published_counts() if self.counts_dir else None
        self.bag.close(published)
        self.get_logger().info(
            f"bag closed: {sum(self.bag.counts.values())} messages "
            f"({', '.join(f'{k} {v}' for k, v in sorted(self.bag.counts.items()))})")
        super().finish()


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(RecorderNode, NODE_NAME, args))


if __name__ == "__main__":
    main()
