"""Messages of one size into a rosbags MCAP bag as rows of bytes, a chunk at a time.

rosbags' MCAP writer builds each message record in Python, about 5 µs a message. Messages
of one layout (`jointstate_cdr.encode`'s rows) have records of one size, so a chunk's
records are one numpy array: the same bytes, chunk boundaries and indexes as rosbags'
`write` one by one gives (the tests compare them byte for byte). The bag's metadata and
summary stay rosbags' own. It relies on rosbags' MCAP writer's pending chunk, which the
version range in pyproject.toml keeps and the tests check.
"""

from __future__ import annotations

import struct
from collections import defaultdict
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.interfaces import Connection
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import McapWriter, PendingChunk

from .mcap_scan import CHUNK, HEAD, MESSAGE, MESSAGE_INDEX

__all__ = ["CHUNK_BYTES", "RowsMcapWriter", "rows_writer", "write_rows"]

CHUNK_BYTES = 2**20  # rosbags closes a chunk once its records pass this many bytes


class RowsMcapWriter(McapWriter):
    """rosbags' MCAP storage with `write_rows`: many messages of one size at once."""

    def __init__(self, *args: Any) -> None:
        super().__init__(*args)
        self._index: dict[int, list[np.ndarray]] = defaultdict(list)  # channel -> (k, 2)

    def write_rows(self, channel: int, stamps: np.ndarray, rows: np.ndarray) -> None:
        """Messages `rows` ((m, L) bytes) on channel `channel`, log and publish time
        `stamps` (ns), in order, as rosbags' `write` would put them one by one."""
        size = HEAD + rows.shape[1]
        record = np.dtype([("op", "u1"), ("length", "<u8"), ("channel", "<u2"),
                           ("sequence", "<u4"), ("log", "<u8"), ("publish", "<u8"),
                           ("data", "u1", (rows.shape[1],))])  # fmt: skip
        at = 0
        while at < len(rows):
            pending: Any = self.chunk
            assert not pending.msgs, "rows and rosbags' own write do not mix in one chunk"
            start = pending.bio.tell()
            count = min(len(rows) - at, (CHUNK_BYTES - start) // size + 1)  # one past the limit
            ts = stamps[at : at + count]
            block = np.zeros(count, dtype=record)
            block["op"], block["length"], block["channel"] = MESSAGE, size - 9, channel
            block["log"] = block["publish"] = ts
            block["data"] = rows[at : at + count]
            pending.bio.write(block.tobytes())
            first, last = int(ts.min()), int(ts.max())
            pending.message_start_time = min(pending.message_start_time, first)
            pending.message_end_time = max(pending.message_end_time, last)
            offsets = start + size * np.arange(count, dtype=np.int64)
            self._index[channel].append(np.stack([ts, offsets], axis=1).astype("<u8"))
            self.message_start_time = min(self.message_start_time, first)
            self.message_end_time = max(self.message_end_time, last)
            self.channel_stats[channel] += count
            if pending.bio.tell() > CHUNK_BYTES:
                self.close_chunk()
            at += count

    def close_chunk(self) -> None:
        """The pending chunk's record, its message indexes (from the rows' arrays), and its
        entry of the summary's chunk index, as rosbags' own `close_chunk` writes them."""
        pending: Any = self.chunk
        if pending.msgs:  # messages of rosbags' own write
            super().close_chunk()
            return
        records = pending.bio.getvalue()
        compressed = self.compressor(records)
        name = self.compression.encode()
        times = struct.pack("<QQ", pending.message_start_time, pending.message_end_time)
        body = b"".join([times, struct.pack("<QI", len(records), 0),
                         struct.pack("<I", len(name)), name,
                         struct.pack("<Q", len(compressed)), compressed])  # fmt: skip
        chunk_start = self.bio.tell()
        self.bio.write(struct.pack("<BQ", CHUNK, len(body)) + body)
        chunk_end = self.bio.tell()
        indexes = []
        for channel, parts in self._index.items():
            entries = np.concatenate(parts).tobytes()
            indexes.append(struct.pack("<HQ", channel, self.bio.tell()))
            head = struct.pack("<HI", channel, len(entries))
            self.bio.write(
                struct.pack("<BQ", MESSAGE_INDEX, len(head) + len(entries)) + head + entries
            )
        entry = BytesIO()
        entry.write(times + struct.pack("<QQ", chunk_start, chunk_end - chunk_start))
        entry.write(struct.pack("<I", 10 * len(indexes)) + b"".join(indexes))
        entry.write(struct.pack("<Q", self.bio.tell() - chunk_end))
        entry.write(struct.pack("<I", len(name)) + name)
        entry.write(struct.pack("<QQ", len(compressed), len(records)))
        self.chunks.append(entry)
        self._index = defaultdict(list)
        self.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))


def rows_writer(path: Path) -> Writer:
    """A rosbags Writer of an MCAP bag at `path` (a folder) whose storage takes rows."""
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: RowsMcapWriter}
    return writer


def write_rows(
    writer: Writer, connection: Connection, stamps: np.ndarray, rows: np.ndarray
) -> None:
    """What `writer.write` of each row in turn would do: the records, and the counts and
    times the bag's metadata is made of."""
    storage = writer.storage
    assert isinstance(storage, RowsMcapWriter), "a writer from rows_writer, opened"
    storage.write_rows(connection.id, stamps, rows)
    writer.counts[connection.id] += len(rows)
    writer.min_timestamp = min(writer.min_timestamp, int(stamps.min()))
    writer.max_timestamp = max(writer.max_timestamp, int(stamps.max()))
