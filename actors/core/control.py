"""The control messages of a run, declared as msgspec schemas: ready messages, worker
counters, layouts and stats (placements: `Placement.from_json`). Each is decoded against
its schema as a whole, so a message with a missing field, a wrong type, a null or a number
out of range is rejected (a `MalformedPayloadError` naming its kind) and never half used.
`Rejections` counts them by kind and warns once per key, so a flood neither raises nor
floods the log.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Annotated, Any, TypeVar

import msgspec
from zendyn.schema import MalformedPayloadError

__all__ = [
    "Counters", "Layout", "PlacementMessage", "Ready", "Rejections", "Stats", "checked_control",
    "decode_control",
]  # fmt: skip

Count = Annotated[int, msgspec.Meta(ge=0, le=2**53)]
Index = Annotated[int, msgspec.Meta(ge=0, le=1_000_000)]
Name = Annotated[str, msgspec.Meta(max_length=256)]
Seconds = Annotated[float, msgspec.Meta(ge=0.0, le=1e12)]


class _Message(msgspec.Struct, forbid_unknown_fields=True):
    """A control message: every field declared, nothing else."""


class PlacementMessage(_Message):
    """`@placement`: who hosts which actors (see `Placement.to_json`)."""

    version: Count
    workers: list[Name]
    nodes: dict[Name, list[Name]]
    lanes: list[list[Name]] | None = None


class Ready(_Message):
    """`@ready/<worker>`: the worker hosts its actors of placement `version`."""

    version: Count
    pid: Count
    actors: Count


class Counters(_Message):
    """`@telemetry/<worker>/counters`: a worker's message counters at `time`."""

    time: Seconds
    frames: Count
    sent: Count
    published: Count
    malformed: Count
    fired: Count


class Layout(_Message):
    """`@telemetry/<worker>/layout`: the worker's groups (node ids), their kinds, emerged
    depths, the groups each reads on the same worker and the channels it receives."""

    worker: Name
    version: Count
    groups: list[list[Name]]
    kinds: list[Name]
    depths: list[list[Index]]
    deps: list[list[Index]]
    channels: list[list[Name]]

    def __post_init__(self) -> None:
        n = len(self.groups)
        if not len(self.kinds) == len(self.depths) == len(self.deps) == len(self.channels) == n:
            msg = f"{n} groups but {len(self.kinds)} kinds and {len(self.depths)} depths"
            raise ValueError(msg)
        if any(d >= n for deps in self.deps for d in deps) or any(not d for d in self.depths):
            msg = "a group reads a group that does not exist, or has no depth"
            raise ValueError(msg)


class Stats(_Message, forbid_unknown_fields=False):
    """`@stats/<worker>`: a worker's counters and timings at the end of a run (fields beyond
    these, such as recorded events, pass through)."""

    id: Name
    host: Name | None
    pid: Count
    actors: Count
    version: Count | None
    frames: Count
    malformed: Count
    duplicates: Count
    expired: Count
    fired: Count
    sent: Count
    published: Count
    stale: Count
    busy_s: dict[Name, float]
    clock_offset_s: float
    cpu_s: Seconds
    levels: list[Any]
    malformed_control: dict[Name, Count] = msgspec.field(default_factory=dict)
    cpu_threads: dict[Name, float] = msgspec.field(default_factory=dict)  # zendyn.actors.shells.cpu
    batches: Count = 0  # released
    kernel_cpu_s: Seconds = 0.0  # CPU in the kernels (their wall time is in busy_s)


M = TypeVar("M", bound=_Message)


@contextmanager
def _rejecting(kind: type[_Message]) -> Iterator[None]:
    """Turn msgspec's (and a schema's own) refusals into a MalformedPayloadError."""
    try:
        yield
    except (msgspec.DecodeError, msgspec.ValidationError, ValueError) as exc:
        msg = f"{kind.__name__.lower()} message rejected: {exc}"
        raise MalformedPayloadError(msg) from None


def decode_control(kind: type[M], payload: bytes) -> M:
    """`payload` as a `kind` message, or a MalformedPayloadError naming the kind and why."""
    with _rejecting(kind):
        return msgspec.json.decode(payload, type=kind)


def checked_control(kind: type[_Message], payload: bytes) -> dict[str, Any]:
    """`payload` parsed once as plain data and checked against `kind`, with any fields
    beyond it kept (a worker's recorded events in its stats)."""
    with _rejecting(kind):
        data = msgspec.json.decode(payload)
        msgspec.convert(data, kind)
    return dict(data)


class Rejections:
    """Malformed messages: control ones counted by kind; every kind warned of once per key
    (sender), so a flood neither raises nor floods the log (nor blocks on a full pipe)."""

    def __init__(self, log: logging.Logger, who: str) -> None:
        self.log, self.who = log, who
        self.by_kind: dict[str, int] = {}
        self._warned: set[tuple[str, str]] = set()

    def count(self, kind: str, key: str, error: Exception) -> None:
        """A malformed control message of `kind` on `key`."""
        self.record(kind, key, error, control=True)

    def record(self, what: str, key: str, error: Exception | str, control: bool) -> None:
        """A message refused (a core's `Rejected`): control ones counted by kind."""
        if control:
            self.by_kind[what] = self.by_kind.get(what, 0) + 1
        self.warn(what, key, error)

    def warn(self, what: str, key: str, error: Exception | str) -> None:
        """Say once per (what, key) that a message was refused (the caller counts it)."""
        if (what, key) not in self._warned and len(self._warned) < 1000:
            self._warned.add((what, key))
            self.log.warning(
                "%s: malformed %s on %s (further ones there are counted, not logged): %s",
                self.who, what, key, error,
            )  # fmt: skip
