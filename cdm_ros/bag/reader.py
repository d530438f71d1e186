"""Read a rosbag2 back: deserialised messages (rosbags, ROS 2 Jazzy types) and counts.

Messages come as rosbags dataclasses with the ROS field names (`msg.header.stamp.sec`,
`msg.position` as numpy arrays, ...), so `cdm_ros.runtime` readers decode them like
rclpy messages.

Bags that were cut short are read as far as they go. When rosbags cannot open the mcap
file (a recorder killed mid-write leaves it without its summary and footer) or there is
no metadata.yaml beside a single .mcap (a recorder that never closed the bag), the
messages are read from the file's start by `mcap_stream.McapStream`, and opening warns
once (`TruncatedBagWarning`: how many messages were recovered, of how many the metadata
lists when it does). Anything that cannot be read at all (no bag here, a half-written
metadata.yaml, a file that is not MCAP) is a `BagError` whose message is one line
naming the file.
"""

from __future__ import annotations

import json
import sys
import warnings
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.rosbag2 import Reader
from rosbags.rosbag2.errors import ReaderError
from ruamel.yaml import YAML
from ruamel.yaml.error import YAMLError

from cdm_ros.bag.mcap_stream import McapStream, McapStreamError, StreamScan
from cdm_ros.bag.writer import CUSTOM_PUBLISHED, CUSTOM_RECORDED, jazzy_typestore

METADATA = "metadata.yaml"
REQUIRED_KEYS = ("version", "storage_identifier", "relative_file_paths", "duration",
                 "starting_time", "message_count", "topics_with_message_count")
"""What rosbags needs of rosbag2_bagfile_information (a half-written file lacks some)."""


class BagError(Exception):
    """The bag cannot be read: a one-line message naming the file."""


class TruncatedBagWarning(UserWarning):
    """The bag was read from a file cut short: the message says how much was recovered."""


@contextmanager
def truncation_reported(prog: str) -> Iterator[None]:
    """For the commands that read bags: each distinct TruncatedBagWarning raised inside is
    printed once, as one `PROG: warning: ...` line on stderr, when the block ends (also
    when it raises); other warnings are shown as Python would."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            yield
        finally:
            for w in caught:
                if not issubclass(w.category, TruncatedBagWarning):
                    warnings.showwarning(w.message, w.category, w.filename, w.lineno)
            lines = dict.fromkeys(str(w.message) for w in caught
                                  if issubclass(w.category, TruncatedBagWarning))
            for text in lines:
                print(f"{prog}: warning: {text}", file=sys.stderr, flush=True)


@dataclass(frozen=True)
class BagMessage:
    topic: str
    timestamp_ns: int
    """Receive time (the recorder's clock)."""
    msg: Any


@dataclass(frozen=True)
class Recovery:
    """How a cut-short bag was read."""

    file: Path
    recovered: int
    """Messages read."""
    listed: int | None
    """Messages metadata.yaml lists (None: no metadata)."""
    why: str


def _first_line(err: BaseException) -> str:
    text = " ".join(str(err).split())  # YAML errors span lines; keep one
    return text or type(err).__name__


def _yaml_problem(err: YAMLError) -> str:
    """ruamel's error in a few words: 'found unexpected end of stream at line 26'."""
    problem, mark = getattr(err, "problem", None), getattr(err, "problem_mark", None)
    if not problem:
        return _first_line(err)
    return f"{problem} at line {mark.line + 1}" if mark is not None else problem


def load_metadata(path: Path) -> dict | None:
    """metadata.yaml's rosbag2_bagfile_information (None: no metadata.yaml); BagError for
    one that cannot be used."""
    meta = path / METADATA
    if not meta.is_file():
        return None
    try:
        data = YAML(typ="safe").load(meta.read_text())
    except (OSError, UnicodeDecodeError) as err:
        raise BagError(f"{meta}: cannot be read ({_first_line(err)})") from None
    except YAMLError as err:
        raise BagError(f"{meta}: not valid YAML (half-written?): {_yaml_problem(err)}"
                       ) from None
    info = data.get("rosbag2_bagfile_information") if isinstance(data, dict) else None
    missing = (["rosbag2_bagfile_information"] if not isinstance(info, dict)
               else [k for k in REQUIRED_KEYS if info.get(k) is None])
    if not missing and not isinstance(info["relative_file_paths"], list):
        missing = ["relative_file_paths"]
    if missing:
        raise BagError(f"{meta}: incomplete rosbag2 metadata (half-written?): no "
                       f"{missing[0]}")
    return info


class BagReader:
    """Context manager over a rosbag2 folder (see the module docstring)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.typestore = jazzy_typestore()
        if not self.path.is_dir():
            raise BagError(f"{self.path}: not a rosbag2 folder (no such folder)")
        self.metadata = load_metadata(self.path)
        self.reader: Reader | None = None
        self.stream: McapStream | None = None
        self.scan: StreamScan | None = None
        self.recovery: Recovery | None = None
        if self.metadata is None:
            files = sorted(self.path.glob("*.mcap"))
            if len(files) != 1:
                raise BagError(f"{self.path / METADATA}: missing (not a rosbag2 folder)")
            self.stream = McapStream(files[0])
            self._why = f"{METADATA} is missing (the recorder did not close the bag)"

    def __enter__(self) -> BagReader:
        if self.stream is None:
            self._open_indexed()
        if self.stream is not None:
            self._open_stream()
        return self

    def _open_indexed(self) -> None:
        try:
            self.reader = Reader(self.path)
            self.reader.open()
        except ReaderError as err:
            files = [self.path / Path(f).name for f in self.metadata["relative_file_paths"]]
            missing = [f for f in files if not f.is_file()]
            if missing:
                raise BagError(f"{missing[0]}: missing") from None
            mcaps = [f for f in files if f.suffix == ".mcap"]
            if len(mcaps) != 1:  # sqlite3, split bags: no recovery here
                raise BagError(f"{files[0] if files else self.path}: {_first_line(err)}"
                               ) from None
            self.reader = None
            self.stream = McapStream(mcaps[0])
            self._why = f"{mcaps[0].name} is cut short ({_first_line(err)})"

    def _open_stream(self) -> None:
        try:
            self.scan = self.stream.scan()
        except (OSError, McapStreamError) as err:
            raise BagError(_first_line(err) if isinstance(err, McapStreamError)
                           else f"{self.stream.path}: {_first_line(err)}") from None
        listed = self.metadata.get("message_count") if self.metadata else None
        self.recovery = Recovery(self.stream.path, self.scan.messages,
                                 listed if isinstance(listed, int) else None, self._why)
        of = f" of {self.recovery.listed}" if self.recovery.listed is not None else ""
        warnings.warn(TruncatedBagWarning(
            f"{self.path}: {self._why}: recovered {self.scan.messages}{of} messages, "
            f"read from the file's start"), stacklevel=3)

    def __exit__(self, *exc) -> None:
        if self.reader is not None:
            self.reader.close()

    @property
    def counts(self) -> dict[str, int]:
        """Messages per topic (the bag's index; of a cut-short bag, those recovered, and
        0 for topics its metadata lists but nothing was recovered of)."""
        if self.scan is None:
            return {name: int(info.msgcount) for name, info in self.reader.topics.items()}
        counts = {t["topic_metadata"]["name"]: 0 for t in self._listed_topics()}
        for cid, channel in self.scan.channels.items():
            counts[channel.topic] = counts.get(channel.topic, 0) + self.scan.counts[cid]
        return counts

    @property
    def types(self) -> dict[str, str]:
        if self.scan is None:
            return {name: str(info.msgtype) for name, info in self.reader.topics.items()}
        types = {t["topic_metadata"]["name"]: t["topic_metadata"]["type"]
                 for t in self._listed_topics()}
        types.update({c.topic: c.msgtype for c in self.scan.channels.values() if c.msgtype})
        return types

    def _listed_topics(self) -> list[dict]:
        topics = (self.metadata or {}).get("topics_with_message_count") or []
        return [t for t in topics if isinstance(t, dict) and "topic_metadata" in t]

    def custom_data(self) -> dict[str, str]:
        """metadata.yaml's custom_data (strings; empty without metadata)."""
        return dict((self.metadata or {}).get("custom_data") or {})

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
        for topic, msgtype, timestamp, data in self._raw(wanted):
            try:
                msg = self.typestore.deserialize_cdr(data, msgtype)
            except Exception as err:  # a corrupt message: say which, stop
                raise BagError(f"{self.path}: a {topic} message at {timestamp} ns cannot "
                               f"be decoded ({_first_line(err)})") from None
            yield BagMessage(topic, timestamp, msg)

    def _raw(self, wanted: set[str] | None) -> Iterator[tuple[str, str, int, bytes]]:
        if self.scan is not None:
            ids = {cid for cid, c in self.scan.channels.items()
                   if wanted is None or c.topic in wanted}
            for channel, timestamp, data in self.stream.messages(ids):
                yield channel.topic, channel.msgtype, timestamp, data
            return
        conns = [c for c in self.reader.connections if wanted is None or c.topic in wanted]
        try:
            for conn, timestamp, data in self.reader.messages(connections=conns):
                yield conn.topic, conn.msgtype, timestamp, data
        except ReaderError as err:
            raise BagError(f"{self.path}: {_first_line(err)}") from None
