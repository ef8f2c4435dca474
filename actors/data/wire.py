"""The wire format of every data message: a small versioned header, then float64 values.

    offset  size  field
    0       4     magic b"ZDYN"
    4       1     format version (1)
    5       1     dtype code (1 = little-endian float64)
    6       1     ndim: number of dimensions of one tick's value (0 for a scalar)
    7       1     flags: bit 0 set = ticks-last layout (used on internal @link keys only)
    8       2     length r of the run id in bytes, unsigned little-endian
    10      8     first tick, unsigned little-endian
    18      4     tick count, unsigned little-endian (>= 1)
    22      4*nd  shape of one tick's value, unsigned little-endian each
    ...     r     run id, UTF-8
    ...     8*n   values, little-endian float64, C order, shape (tick count, *shape), or
                  (*shape, tick count) with the ticks-last flag

A message covers the ticks [first, first + count). Node keys (inputs, results, any node a
client subscribes to) always use the ticks-first layout; the ticks-last layout saves two
transposes per message between workers, whose values are stored ticks-last. Decoding
validates every field and the payload length, and rejects non-finite values: a malformed
payload raises `MalformedPayloadError`, which receivers count and log, and which never
reaches a kernel.
"""

from __future__ import annotations

import functools
import math
import struct
from dataclasses import dataclass

import numpy as np
from zendyn.schema import MalformedPayloadError

__all__ = [
    "FORMAT_VERSION", "MAGIC", "Frame", "all_finite", "check_batch", "decode", "decode_as",
    "encode",
]  # fmt: skip

MAGIC = b"ZDYN"
FORMAT_VERSION = 1
_FLOAT64 = 1
_HEAD = struct.Struct("<4sBBBBHQI")
_FIRST_COUNT = struct.Struct("<QI")  # at offset 10 of the header
TICKS_LAST = 1


# slotted, not frozen: made per batch (see zendyn.actors.core.events)
@dataclass(slots=True)
class Frame:
    """Values of one key for ticks [first, first + count): `values` is (count, *shape)
    (a view of the payload: for a ticks-last message, a transposed one)."""

    run: str
    first: int
    values: np.ndarray

    @property
    def count(self) -> int:
        return int(self.values.shape[0])


@functools.cache
def _dims(ndim: int) -> struct.Struct:
    return struct.Struct(f"<{ndim}I")


def encode(run: str, first: int, values: np.ndarray, ticks_last: bool = False) -> bytes:
    """The message for `values` of ticks starting at `first`: (count, *shape), or
    (*shape, count) with `ticks_last`."""
    values = np.ascontiguousarray(values, dtype="<f8")
    count, shape = (
        (values.shape[-1], values.shape[:-1]) if ticks_last else (len(values), values.shape[1:])
    )
    head, tail = _fixed(run, shape, TICKS_LAST if ticks_last else 0)
    return b"".join((head, _FIRST_COUNT.pack(first, count), tail, values.data))


@functools.lru_cache(maxsize=256)
def _fixed(run: str, shape: tuple[int, ...], flags: int) -> tuple[bytes, bytes]:
    """The header's bytes before the first tick and after the count, for `run`, `shape`
    and `flags` (the same frame after frame)."""
    rid = run.encode()
    head = _HEAD.pack(MAGIC, FORMAT_VERSION, _FLOAT64, len(shape), flags, len(rid), 0, 1)
    return head[: _HEAD.size - _FIRST_COUNT.size], _dims(len(shape)).pack(*shape) + rid


@functools.lru_cache(maxsize=256)
def _expected(run: str, shape: tuple[int, ...]) -> tuple[bytes, bytes, bytes, int]:
    """The parts of a valid header of `run` and `shape` that do not change from frame to
    frame (all but the flags, first tick and count), and the values' size per tick."""
    rid, ndim = run.encode(), len(shape)
    head = _HEAD.pack(MAGIC, FORMAT_VERSION, _FLOAT64, ndim, 0, len(rid), 0, 1)
    return head[:7], head[8:10], _dims(ndim).pack(*shape) + rid, 8 * math.prod(shape)


def all_finite(flat: np.ndarray) -> bool:
    """No NaN or inf in `flat` (a sum is finite unless one is, or it overflowed)."""
    total = sum(flat.tolist()) if flat.size <= 64 else np.add.reduce(flat)  # small: no ufunc
    return math.isfinite(total) or bool(np.isfinite(flat).all())


def _values(body: memoryview, dims: tuple[int, ...], count: int, flags: int) -> np.ndarray:
    flat = np.frombuffer(body, dtype="<f8")
    if flags & TICKS_LAST:  # stored (*dims, count): the ticks' axis moved first, a view
        values = flat.reshape(*dims, count).transpose(len(dims), *range(len(dims)))
    else:
        values = flat.reshape(count, *dims)
    if not all_finite(flat):
        msg = "non-finite value (NaN or inf) in payload"
        raise MalformedPayloadError(msg)
    return values


def decode(payload: bytes, run: str | None = None, shape: tuple[int, ...] | None = None) -> Frame:
    """Parse and validate a message; `run` and `shape`, when given, must match."""
    if run is not None and shape is not None:
        frame = decode_as(payload, run, tuple(shape))
        if frame is not None:
            return frame
    return _decode(payload, run, shape)


def decode_as(payload: bytes, run: str, shape: tuple[int, ...]) -> Frame | None:
    """The data path: a message of `run` and `shape` checked in a few compares, or None if
    its header is not one (`decode` then says what is wrong). Non-finite values raise."""
    fixed, rlen, tail, per_tick = _expected(run, shape)
    at = _HEAD.size + len(tail)
    if payload[:7] == fixed and payload[8:10] == rlen and payload[_HEAD.size : at] == tail:
        flags, (first, count) = payload[7], _FIRST_COUNT.unpack_from(payload, 10)
        if flags <= TICKS_LAST and count >= 1 and len(payload) == at + per_tick * count:
            return Frame(run, first, _values(memoryview(payload)[at:], shape, count, flags))
    return None


def _decode(payload: bytes, run: str | None, shape: tuple[int, ...] | None) -> Frame:
    """`decode` field by field, saying what is wrong with a malformed payload."""
    if len(payload) < _HEAD.size:
        msg = f"payload of {len(payload)} bytes is shorter than the {_HEAD.size}-byte header"
        raise MalformedPayloadError(msg)
    magic, version, dtype, ndim, flags, rlen, first, count = _HEAD.unpack_from(payload)
    if magic != MAGIC:
        msg = f"bad magic {magic!r}, expected {MAGIC!r}"
        raise MalformedPayloadError(msg)
    if version != FORMAT_VERSION or dtype != _FLOAT64:
        msg = f"unsupported format version {version} / dtype {dtype}"
        raise MalformedPayloadError(msg)
    at = _HEAD.size + 4 * ndim
    if count < 1 or len(payload) < at + rlen:
        msg = f"bad tick count {count} or truncated header"
        raise MalformedPayloadError(msg)
    dims = _dims(ndim).unpack_from(payload, _HEAD.size)
    body = memoryview(payload)[at:]  # a view: the values are not copied
    if run is None or body[:rlen] != run.encode():
        try:
            rid = bytes(body[:rlen]).decode()
        except UnicodeDecodeError:
            msg = "run id is not UTF-8"
            raise MalformedPayloadError(msg) from None
        if run is not None:
            msg = f"message of run {rid!r} on a key of run {run!r}"
            raise MalformedPayloadError(msg)
        run = rid
    if shape is not None and dims != tuple(shape):
        msg = f"value shape {dims}, expected {tuple(shape)}"
        raise MalformedPayloadError(msg)
    expected = 8 * count * math.prod(dims)
    if len(body) - rlen != expected:
        msg = f"{len(body) - rlen} bytes of values, expected {expected} for {count} ticks of {dims}"
        raise MalformedPayloadError(msg)
    return Frame(run, int(first), _values(body[rlen:], dims, count, flags))


def check_batch(frame: Frame, batch: int, aligned: bool = True) -> Frame:
    """`frame`, if its ticks are one batch of a run's grid (at most `batch` ticks, its first
    a multiple of `batch` where `aligned`: a live source's gathered batches start anywhere);
    a MalformedPayloadError if not."""
    if frame.count > batch or (aligned and frame.first % batch):
        msg = f"ticks {frame.first}+{frame.count} are off the run's grid of {batch}"
        raise MalformedPayloadError(msg)
    return frame
