"""One topic's messages out of an MCAP file, a chunk at a time (no per-message objects).

rosbags reads a bag message by message through Python generators, about 6 µs a message;
this reads the file's records directly (the MCAP specification, mcap.dev/spec): the summary
section's channels, schemas and statistics first, then each chunk decompressed and its
message records sliced out. It reads what rosbag2's presets and rosbags write: messages in
chunks, uncompressed or zstd, a summary with channels and statistics, chunks in time
order. A file that is otherwise is left to rosbags (`scan` says None), which is also its
oracle in the tests. Messages of one log time keep their order in the file (rosbags would
order them by their bytes).
"""

from __future__ import annotations

import itertools
import mmap
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "CHUNK", "HEAD", "MESSAGE", "MESSAGE_INDEX", "Messages", "Scan", "compressed_one_by_one",
    "scan",
]  # fmt: skip

MAGIC = b"\x89MCAP0\r\n"
SCHEMA, CHANNEL, MESSAGE, CHUNK, MESSAGE_INDEX = 0x03, 0x04, 0x05, 0x06, 0x07  # opcodes
STATISTICS, METADATA = 0x0B, 0x0C
_RECORD = struct.Struct("<BQ")  # opcode, length
_MESSAGE = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
HEAD = 31  # a message record before its data: opcode, length and the four fields above


def _string(buf: bytes | mmap.mmap, at: int) -> tuple[str, int]:
    (size,) = struct.unpack_from("<I", buf, at)
    return bytes(buf[at + 4 : at + 4 + size]).decode(), at + 4 + size


@dataclass(frozen=True)
class Scan:
    """What the summary says: topic and schema name per channel, messages per channel, and
    where each chunk is (its start offset, message start and end times)."""

    path: Path
    channels: dict[int, tuple[str, str]]  # id -> (topic, schema name)
    counts: dict[int, int]  # channel id -> messages
    chunks: list[tuple[int, int, int]]

    def messages(self, ids: set[int]) -> Iterator[Messages]:
        """The data of the messages on channels `ids`, one block per chunk, in time order:
        rows (m, L) of bytes where the chunk's messages are all of one size (a recording's
        usually are), else a list of their bytes."""
        with self.path.open("rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as m:
            for start, _, _ in self.chunks:
                records = _chunk_records(m, start)
                found: list[tuple[int, int, int]] = []  # (log time, data start, data end)
                at, end = 0, len(records)
                while at < end:
                    op, length = _RECORD.unpack_from(records, at)
                    if (
                        op == MESSAGE
                        and not found
                        and (rows := _table(records, at, length, ids)) is not None
                    ):
                        yield rows
                        break
                    if op == MESSAGE:
                        channel, _, log_time, _ = _MESSAGE.unpack_from(records, at + 9)
                        if channel in ids:
                            found.append((log_time, at + HEAD, at + 9 + length))
                    at += 9 + length
                else:
                    found.sort(key=lambda item: item[0])  # stable: one time keeps file order
                    yield _as_rows(records, found)


Messages = np.ndarray | list[bytes]  # a block of messages: rows of one size, or each's bytes


def _table(records: bytes, at: int, length: int, ids: set[int]) -> np.ndarray | None:
    """When the records from `at` to the chunk's end are all messages of `length` (one
    layout: a recording's usual chunk), the data of those on channels `ids` in time order,
    as rows, with no Python per message; else None."""
    size = 9 + length
    if (len(records) - at) % size:
        return None
    table = np.frombuffer(records, dtype=np.uint8, offset=at).reshape(-1, size)
    lengths = np.ascontiguousarray(table[:, 1:9]).view("<u8")[:, 0]
    if not ((table[:, 0] == MESSAGE).all() and (lengths == length).all()):
        return None
    channels = np.ascontiguousarray(table[:, 9:11]).view("<u2")[:, 0]
    times = np.ascontiguousarray(table[:, 15:23]).view("<u8")[:, 0]
    keep = np.flatnonzero(np.isin(channels, list(ids)))
    order = keep[np.argsort(times[keep], kind="stable")]  # one time keeps file order
    return table[order, HEAD:]


def _as_rows(records: bytes, found: list[tuple[int, int, int]]) -> Messages:
    """The messages `found` in `records` as rows (m, L), a view, when they are records of
    one size one after another (a chunk of one topic's messages of one layout), else a
    list of their bytes."""
    starts = np.fromiter((a for _, a, _ in found), dtype=np.int64, count=len(found))
    width = found[0][2] - found[0][1] if found else 0
    step = HEAD + width
    if len(found) < 2 or (np.diff(starts) != step).any():
        return [records[a:b] for _, a, b in found]
    first = int(starts[0]) - HEAD
    table = np.frombuffer(records, dtype=np.uint8, count=step * len(found), offset=first)
    return table.reshape(len(found), step)[:, HEAD:]


def _chunk_records(m: mmap.mmap, start: int) -> bytes:
    """A chunk record's records, decompressed."""
    at = start + 9 + 24  # past opcode, length, start and end times, uncompressed size
    at += 4  # the uncompressed CRC (a reader may skip it)
    compression, at = _string(m, at)
    (size,) = struct.unpack_from("<Q", m, at)
    data = m[at + 8 : at + 8 + size]
    if compression == "":
        return data
    if compression == "zstd":
        try:
            from compression import zstd  # type: ignore[import-not-found]  # Python 3.14
        except ImportError:
            from backports import zstd  # type: ignore[import-not-found,no-redef]
        return bytes(zstd.decompress(data))
    msg = f"chunk compression {compression!r}"
    raise ValueError(msg)


def compressed_one_by_one(metadata: str) -> bool:
    """Whether rosbag2's metadata (its YAML) says `compression_mode: message`."""
    for line in metadata.splitlines():
        key, _, value = line.strip().partition(":")
        if key == "compression_mode":
            return value.strip().strip("'\"").upper() not in ("", "NONE")
    return False


def scan(path: Path) -> Scan | None:
    """The summary of MCAP file `path`, or None where it is not as rosbag2 writes (no
    statistics or channels in its summary, a message outside chunks, chunks that overlap
    in time or compressed with lz4, messages compressed one by one); `ValueError` for a
    file that is not MCAP."""
    with path.open("rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as m:
        if m[:8] != MAGIC:
            msg = f"{path}: not an MCAP file"
            raise ValueError(msg)
        schemas: dict[int, str] = {}
        channels: dict[int, tuple[int, str]] = {}  # id -> (schema id, topic)
        counts: dict[int, int] | None = None
        chunks: list[tuple[int, int, int]] = []
        compressed = False  # rosbag2's metadata says its messages are compressed one by one
        others = False  # a chunk compressed otherwise than zstd (lz4: left to rosbags)
        at, end = 8, len(m) - 8
        while at < end:
            op, length = _RECORD.unpack_from(m, at)
            body = at + 9
            if op == CHUNK:
                first, last = struct.unpack_from("<QQ", m, body)
                chunks.append((at, first, last))
                others |= _string(m, body + 28)[0] not in ("", "zstd")
            elif op == MESSAGE:
                return None
            elif op == SCHEMA:
                (schema_id,) = struct.unpack_from("<H", m, body)
                schemas[schema_id] = _string(m, body + 2)[0]
            elif op == CHANNEL:
                channel_id, schema_id = struct.unpack_from("<HH", m, body)
                channels[channel_id] = (schema_id, _string(m, body + 4)[0])
            elif op == STATISTICS:  # 42 bytes of counts and times, then the channels'
                (size,) = struct.unpack_from("<I", m, body + 42)
                counts = dict(struct.iter_unpack("<HQ", m[body + 46 : body + 46 + size]))
            elif op == METADATA and _string(m, body)[0] == "rosbag2":
                compressed |= compressed_one_by_one(
                    m[body : body + length].decode(errors="replace")
                )
            at = body + length
        if at != end or m[end:] != MAGIC:
            msg = f"{path}: truncated MCAP file"
            raise ValueError(msg)
    ordered = all(a[2] <= b[1] for a, b in itertools.pairwise(chunks))
    if counts is None or not channels or not ordered or compressed or others:
        return None
    named = {c: (topic, schemas.get(s, "")) for c, (s, topic) in channels.items()}
    return Scan(path, named, counts, chunks)
