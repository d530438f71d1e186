"""Read an MCAP file from its start, as far as it goes: a recorder killed mid-write.

An indexed reader (rosbags') starts at the footer and the summary, which a recorder
writes last: a file cut short has neither, and it refuses the whole file. The records
themselves are self-delimiting (opcode u8, length u64, content; MCAP specification), so
this reader walks them from the magic onwards: Schema, Channel and Message records at
the top level or inside Chunk records (uncompressed, zstd or lz4), until the data end,
or until a record is cut off. Of a cut-off chunk it keeps, when the chunk is not
compressed, every record that lies whole in what was written (rosbags' writer and
rosbag2's default mcap preset write uncompressed chunks); a compressed one is lost.
Messages come in file order, each chunk's sorted by log time as an indexed reader
yields them.

Only what `cdm_ros.bag.reader` needs: channels (topic, message type), message counts,
and the messages' raw (CDR) data.
"""

from __future__ import annotations

import struct
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

MAGIC = b"\x89MCAP0\r\n"
OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_DATA_END = (
    0x02, 0x03, 0x04, 0x05, 0x06, 0x0F)
RECORD_HEAD = struct.Struct("<BQ")
MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
CHUNK_HEAD = struct.Struct("<QQQI")  # start time, end time, uncompressed size, crc


class McapStreamError(ValueError):
    """Not an MCAP file (bad magic): nothing can be read from it."""


@dataclass(frozen=True)
class StreamChannel:
    id: int
    topic: str
    msgtype: str
    """The schema's name, e.g. "sensor_msgs/msg/JointState" ("" without a schema)."""


@dataclass
class StreamScan:
    """What one pass over the file found."""

    channels: dict[int, StreamChannel] = field(default_factory=dict)
    counts: Counter = field(default_factory=Counter)
    """Messages per channel id."""
    complete: bool = False
    """The data section ended properly (a data-end or footer record was reached)."""
    stopped_at: int = 0
    """File offset where reading stopped (the first byte not read as a whole record)."""

    @property
    def messages(self) -> int:
        return sum(self.counts.values())


def _string(buf: memoryview, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    end = pos + 4 + n
    if end > len(buf):
        raise struct.error("string past the record")
    return bytes(buf[pos + 4:end]).decode(), end


def _records_in(buf: memoryview) -> Iterator[tuple[int, memoryview]]:
    """(opcode, content) of each whole record of a buffer (a chunk's records); stops at
    a cut-off one."""
    pos = 0
    while pos + RECORD_HEAD.size <= len(buf):
        op, length = RECORD_HEAD.unpack_from(buf, pos)
        start = pos + RECORD_HEAD.size
        if start + length > len(buf):
            return
        yield op, buf[start:start + length]
        pos = start + length


class McapStream:
    """One MCAP file, read from the start (see the module docstring)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def _open(self) -> BinaryIO:
        f = self.path.open("rb")
        if f.read(len(MAGIC)) != MAGIC:
            f.close()
            raise McapStreamError(f"{self.path}: not an MCAP file (bad magic)")
        return f

    def scan(self) -> StreamScan:
        """Channels and message counts of everything readable."""
        scan = StreamScan()
        for _ in self._walk(scan, wanted=None):
            pass
        return scan

    def messages(self, channel_ids: set[int] | None = None
                 ) -> Iterator[tuple[StreamChannel, int, bytes]]:
        """(channel, log time ns, CDR data) of every readable message (of `channel_ids`)."""
        yield from self._walk(StreamScan(), channel_ids)

    # -- the walk
    def _walk(self, scan: StreamScan, wanted: set[int] | None
              ) -> Iterator[tuple[StreamChannel, int, bytes]]:
        schemas: dict[int, str] = {}
        size = self.path.stat().st_size
        with self._open() as f:
            while True:
                offset = f.tell()
                scan.stopped_at = offset
                head = f.read(RECORD_HEAD.size)
                if len(head) < RECORD_HEAD.size:
                    return  # cut off (or the file simply ends without its footer)
                op, length = RECORD_HEAD.unpack(head)
                # never more than the file holds (a cut-off length field can be garbage)
                content = f.read(min(length, size - f.tell()))
                whole = len(content) == length
                if op in (OP_DATA_END, OP_FOOTER) and whole:
                    scan.complete, scan.stopped_at = True, f.tell()
                    return
                if op == OP_CHUNK:
                    yield from self._chunk(memoryview(content), whole, schemas, scan, wanted)
                elif whole:
                    yield from self._record(op, memoryview(content), schemas, scan, wanted)
                if not whole:
                    return
                scan.stopped_at = f.tell()

    def _record(self, op: int, rec: memoryview, schemas: dict[int, str], scan: StreamScan,
                wanted: set[int] | None) -> Iterator[tuple[StreamChannel, int, bytes]]:
        try:
            if op == OP_SCHEMA:
                (sid,) = struct.unpack_from("<H", rec, 0)
                schemas[sid] = _string(rec, 2)[0]
            elif op == OP_CHANNEL:
                cid, sid = struct.unpack_from("<HH", rec, 0)
                topic, _ = _string(rec, 4)
                scan.channels[cid] = StreamChannel(cid, topic, schemas.get(sid, ""))
            elif op == OP_MESSAGE:
                cid, _, log_time, _ = MESSAGE_HEAD.unpack_from(rec, 0)
                channel = scan.channels.get(cid)
                if channel is not None:
                    scan.counts[cid] += 1
                    if wanted is None or cid in wanted:
                        yield channel, log_time, bytes(rec[MESSAGE_HEAD.size:])
        except (struct.error, UnicodeDecodeError):
            return  # a malformed record: skipped, like any the reader does not use

    def _chunk(self, rec: memoryview, whole: bool, schemas: dict[int, str],
               scan: StreamScan, wanted: set[int] | None
               ) -> Iterator[tuple[StreamChannel, int, bytes]]:
        records = _chunk_records(rec, whole)
        if records is None:
            return
        messages = []
        for op, inner in _records_in(records):
            messages.extend(self._record(op, inner, schemas, scan, wanted))
        # sorted by log time within the chunk, as an indexed reader yields them
        yield from sorted(messages, key=lambda m: m[1])


def _chunk_records(rec: memoryview, whole: bool) -> memoryview | None:
    """The records of a chunk (decompressed); of a cut-off one, what was written when it
    is not compressed; None when nothing of it can be read."""
    from rosbags.rosbag2.storage_mcap import DECOMPRESSORS  # '', lz4, zstd (rosbags' deps)

    try:
        _, _, size, _ = CHUNK_HEAD.unpack_from(rec, 0)
        compression, pos = _string(rec, CHUNK_HEAD.size)
        (stored,) = struct.unpack_from("<Q", rec, pos)
    except (struct.error, UnicodeDecodeError):
        return None
    data = rec[pos + 8:pos + 8 + stored]
    if compression == "":
        return data  # whole, or as far as it was written
    if not whole or compression not in DECOMPRESSORS:
        return None
    try:
        return memoryview(DECOMPRESSORS[compression](bytes(data), size))
    except Exception:  # a corrupt compressed chunk: nothing of it is trustworthy
        return None
