"""Read a rosbag2 back: deserialised messages (rosbags, ROS 2 Jazzy types) and counts.

Messages come as rosbags dataclasses with the ROS field names (`msg.header.stamp.sec`,
`msg.position` as numpy arrays, ...), so `cdm_ros.runtime` readers decode them like
rclpy messages.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.rosbag2 import Reader
from ruamel.yaml import YAML

from cdm_ros.bag.writer import CUSTOM_PUBLISHED, CUSTOM_RECORDED, jazzy_typestore


@dataclass(frozen=True)
class BagMessage:
    topic: str
    timestamp_ns: int
    """Receive time (the recorder's clock)."""
    msg: Any


class BagReader:
    """Context manager over a rosbag2 folder."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.typestore = jazzy_typestore()
        self.reader = Reader(self.path)

    def __enter__(self) -> BagReader:
        self.reader.open()
        return self

    def __exit__(self, *exc) -> None:
        self.reader.close()

    @property
    def counts(self) -> dict[str, int]:
        """Messages per topic (from the bag's index)."""
        return {name: int(info.msgcount) for name, info in self.reader.topics.items()}

    @property
    def types(self) -> dict[str, str]:
        return {name: str(info.msgtype) for name, info in self.reader.topics.items()}

    def custom_data(self) -> dict[str, str]:
        """metadata.yaml's custom_data (strings)."""
        meta = YAML(typ="safe").load((self.path / "metadata.yaml").read_text())
        return dict(meta["rosbag2_bagfile_information"].get("custom_data") or {})

    def custom_json(self, key: str) -> dict | None:
        value = self.custom_data().get(key)
        return json.loads(value) if value else None

    def recorded_counts(self) -> dict | None:
        return self.custom_json(CUSTOM_RECORDED)

    def published_counts(self) -> dict | None:
        """Per node: {"node", "published": {topic: n}, ...} as the nodes wrote them."""
        return self.custom_json(CUSTOM_PUBLISHED)

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Deserialised messages in bag (receive) order."""
        wanted = set(topics) if topics is not None else None
        conns = [c for c in self.reader.connections if wanted is None or c.topic in wanted]
        for conn, timestamp, data in self.reader.messages(connections=conns):
            yield BagMessage(conn.topic, timestamp,
                             self.typestore.deserialize_cdr(data, conn.msgtype))
