"""`sensor_msgs/msg/JointState` in CDR, many messages at a time (numpy, no per-message code).

A bag's joint states nearly always share one layout: the same frame id, joint names and
array lengths, only the stamp and the numbers changing. Such messages are rows of one byte
array: the stamps and arrays are read and written as strided views of it. The layout is
ROS 2's CDR (little endian, XCDR1: a 4-byte encapsulation header, each field aligned to its
size from the end of that header). A message of another layout is left to rosbags, which
is also this module's oracle in the tests.
"""

from __future__ import annotations

import functools
import struct
from dataclasses import dataclass

import numpy as np

__all__ = ["Layout", "decode", "encode"]

CDR_LE = b"\x00\x01\x00\x00"  # encapsulation: CDR, little endian


def _align(at: int, size: int) -> int:
    return at + (-at % size)


@dataclass(frozen=True)
class Layout:
    """Where a JointState's fields lie in its CDR bytes (offsets from the message's start)."""

    frame_id: bytes
    names: tuple[bytes, ...]
    counts: tuple[int, int, int]  # position, velocity, effort
    arrays: tuple[int, int, int]  # the offset of each array's first float64
    length: int
    template: bytes  # the message with zero stamp and values

    @classmethod
    def of(cls, frame_id: bytes, names: tuple[bytes, ...], counts: tuple[int, int, int]) -> Layout:
        body = bytearray(8)  # stamp: sec (int32), nanosec (uint32)

        def string(text: bytes) -> None:
            body.extend(bytes(_align(len(body), 4) - len(body)))
            body.extend(struct.pack("<I", len(text) + 1) + text + b"\x00")

        string(frame_id)
        body.extend(bytes(_align(len(body), 4) - len(body)) + struct.pack("<I", len(names)))
        for name in names:
            string(name)
        arrays = []
        for count in counts:
            body.extend(bytes(_align(len(body), 4) - len(body)) + struct.pack("<I", count))
            if count:
                body.extend(bytes(_align(len(body), 8) - len(body)))
            arrays.append(4 + len(body))
            body.extend(bytes(8 * count))
        template = CDR_LE + bytes(body)
        return cls(frame_id, names, counts, (arrays[0], arrays[1], arrays[2]), len(template),
                   template)  # fmt: skip

    @classmethod
    def read(cls, raw: bytes) -> Layout | None:
        """The layout of one message's bytes (None if it is not little-endian CDR or not a
        JointState's shape)."""
        if raw[:4] != CDR_LE:
            return None
        try:
            at = 12  # after the header and the stamp

            def string() -> bytes:
                nonlocal at
                at = _align(at - 4, 4) + 4
                (size,) = struct.unpack_from("<I", raw, at)
                text = raw[at + 4 : at + 3 + size]
                at += 4 + size
                return bytes(text)

            frame_id = string()
            at = _align(at - 4, 4) + 4
            (count,) = struct.unpack_from("<I", raw, at)
            at += 4
            names = tuple(string() for _ in range(count))
            counts = []
            for _ in range(3):
                at = _align(at - 4, 4) + 4
                (size,) = struct.unpack_from("<I", raw, at)
                at += 4
                if size:
                    at = _align(at - 4, 8) + 4 + 8 * size
                counts.append(size)
        except struct.error:
            return None
        layout = cls.of(frame_id, names, (counts[0], counts[1], counts[2]))
        return layout if layout.length == len(raw) else None

    @functools.cached_property
    def shared(self) -> np.ndarray:
        """A mask of the bytes every message of this layout shares (all but stamps, values)."""
        mask = np.ones(self.length, dtype=bool)
        mask[4:12] = False
        for at, count in zip(self.arrays, self.counts, strict=True):
            mask[at : at + 8 * count] = False
        return mask

    @functools.cached_property
    def spans(self) -> tuple[tuple[int, int], ...]:
        """The byte ranges [start, stop) of `shared`."""
        edges = np.flatnonzero(np.diff(np.concatenate([[0], self.shared.astype(np.int8), [0]])))
        return tuple(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))

    def fits(self, raw: bytes) -> bool:
        """Whether one message has this layout (a live topic's next one usually has)."""
        template = self.template
        return len(raw) == self.length and all(raw[a:b] == template[a:b] for a, b in self.spans)

    def one(self, raw: bytes) -> tuple[int, np.ndarray, np.ndarray]:
        """(stamp in ns, position, velocity) of one message that `fits`."""
        sec, nanosec = struct.unpack_from("<iI", raw, 4)
        position, velocity = (
            np.frombuffer(raw, "<f8", self.counts[f], self.arrays[f]) for f in (0, 1)
        )
        return sec * 1_000_000_000 + nanosec, position, velocity

    def message(self, stamp: int, arrays: tuple[np.ndarray, ...]) -> bytes:
        """One message of this layout: `encode` for a single stamp (ns), without numpy's
        per-call cost of a batch (a live topic answers one message at a time)."""
        out = bytearray(self.template)
        struct.pack_into("<iI", out, 4, stamp // 1_000_000_000, stamp % 1_000_000_000)
        for at, count, values in zip(self.arrays, self.counts, arrays, strict=True):
            out[at : at + 8 * count] = np.ascontiguousarray(values, dtype="<f8").tobytes()
        return bytes(out)

    def values(self, rows: np.ndarray, field: int) -> np.ndarray:
        """(m, count) float64: array `field` (0 position, 1 velocity, 2 effort) of rows."""
        at, count = self.arrays[field], self.counts[field]
        return np.ascontiguousarray(rows[:, at : at + 8 * count]).view("<f8")


def decode(raws: list[bytes] | np.ndarray) -> tuple[Layout, np.ndarray, np.ndarray] | None:
    """(layout, stamps in ns (m,), the messages as rows (m, length) of bytes) when every
    message has the first one's layout; None otherwise (then decode them one by one).
    `raws`: each message's bytes, or messages of one size as rows already."""
    layout = Layout.read(bytes(raws[0])) if len(raws) else None
    if layout is None:
        return None
    if isinstance(raws, np.ndarray):
        if raws.shape[1] != layout.length:
            return None
        rows = raws
    elif any(len(raw) != layout.length for raw in raws):
        return None
    else:
        rows = np.frombuffer(b"".join(raws), dtype=np.uint8).reshape(len(raws), layout.length)
    shared = layout.shared
    if not (rows[:, shared] == np.frombuffer(layout.template, dtype=np.uint8)[shared]).all():
        return None
    sec = np.ascontiguousarray(rows[:, 4:8]).view("<i4")[:, 0].astype(np.int64)
    nanosec = np.ascontiguousarray(rows[:, 8:12]).view("<u4")[:, 0].astype(np.int64)
    return layout, sec * 1_000_000_000 + nanosec, rows


def encode(layout: Layout, stamps: np.ndarray, arrays: tuple[np.ndarray, ...]) -> np.ndarray:
    """The messages of `layout` with these stamps (ns) and arrays (position, velocity,
    effort, each (m, its count)), as rows (m, length) of bytes."""
    m = len(stamps)
    rows = np.tile(np.frombuffer(layout.template, dtype=np.uint8), (m, 1))
    rows[:, 4:8] = (stamps // 1_000_000_000).astype("<i4").view(np.uint8).reshape(m, 4)
    rows[:, 8:12] = (stamps % 1_000_000_000).astype("<u4").view(np.uint8).reshape(m, 4)
    for at, count, values in zip(layout.arrays, layout.counts, arrays, strict=True):
        if count:
            data = np.ascontiguousarray(values, dtype="<f8").view(np.uint8).reshape(m, 8 * count)
            rows[:, at : at + 8 * count] = data
    return rows
