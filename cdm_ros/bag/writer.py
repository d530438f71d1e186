"""Write a rosbag2 (storage mcap, bag format version 9: what Jazzy's `ros2 bag` reads).

Messages are written as they arrive from DDS: already CDR-serialised bytes (rclpy raw
subscriptions), so nothing is decoded on the recording path. Each connection carries
its message definition and RIHS01 type hash from the rosbags ROS 2 Jazzy typestore, and
the QoS the publishers of this package offer, so `ros2 bag play` republishes with it.
Bag timestamps are receive times (ns, the recorder's clock), as `ros2 bag record` does;
the measurement time is in each message's header.

`custom_data` (strings, in metadata.yaml) holds the recorder's own counts and, when
given, the nodes' published counts: `cdm score` compares them (no message lost).
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterable
from pathlib import Path

from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from cdm_ros.runtime.topics import Topic

BAG_VERSION = 9
STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
INFINITE = QosTime(9223372036, 854775807)
"""rmw's "infinite" duration as rosbag2 (Jazzy) writes it in metadata.yaml."""
CUSTOM_RECORDED = "cdm_ros.recorded_counts"
CUSTOM_PUBLISHED = "cdm_ros.published_counts"


def publisher_qos(topic: Topic) -> Qos:
    """The QoS the pipeline's publishers offer on `topic` (cdm_ros.nodes.common.qos)."""
    return Qos(QosHistory.KEEP_LAST, topic.depth, QosReliability.RELIABLE,
               QosDurability.VOLATILE, INFINITE, INFINITE, QosLiveliness.AUTOMATIC,
               INFINITE, False)


def jazzy_typestore():
    return get_typestore(Stores.ROS2_JAZZY)


class BagWriter:
    """A rosbag2 being written: one connection per topic, counts per topic."""

    def __init__(self, path: str | Path, topics: Iterable[Topic], storage: str = "mcap"
                 ) -> None:
        if storage not in STORAGES:
            raise ValueError(f"storage must be one of {sorted(STORAGES)}, got {storage!r}")
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"{self.path} exists; rosbag2 needs a new folder")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        typestore = jazzy_typestore()
        self.writer = Writer(self.path, version=BAG_VERSION, storage_plugin=STORAGES[storage])
        self.writer.open()
        self.connections = {
            t.name: self.writer.add_connection(t.name, t.msgtype, typestore=typestore,
                                               offered_qos_profiles=[publisher_qos(t)])
            for t in topics}
        self.counts: Counter = Counter({name: 0 for name in self.connections})
        self.closed = False

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """One serialised (CDR) message of `topic`, received at timestamp_ns."""
        self.writer.write(self.connections[topic], int(timestamp_ns), data)
        self.counts[topic] += 1

    def set_custom(self, key: str, value: dict | str) -> None:
        self.writer.set_custom_data(key, value if isinstance(value, str)
                                    else json.dumps(value, sort_keys=True))

    def close(self, published: dict | None = None) -> None:
        """Store the counts in custom_data and write metadata.yaml."""
        if self.closed:
            return
        self.set_custom(CUSTOM_RECORDED, dict(self.counts))
        if published is not None:
            self.set_custom(CUSTOM_PUBLISHED, published)
        self.writer.close()
        self.closed = True
