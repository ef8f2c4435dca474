"""A worker's decisions, apart from its transport: typed events in, typed instructions out
(zendyn.actors.core.events).

The shell (`Worker` in zendyn.actors.shells.worker over Zenoh, zendyn.actors.core.local in
memory) turns what arrives into events and carries out what comes back; this core holds
every choice in between, with no I/O and no clock of its own (times come with the events):

- which placement to take (a newer one than the current, checked against the schema);
- which frames to admit (`Admission`, asked where a frame arrives: another placement's
  frames are stale, a source frame of another lane's batch is not this worker's), and which
  of the admitted ones are malformed (a batch's tick count changed, more batches open than
  the window allows) or duplicates;
- when a batch's groups fire, its links go out, it is released or expires (`WorkerState`);
- when to leave: the run's stop (its own run id only), or its driver gone past the grace.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
from zendyn.schema import MalformedPayloadError, NodeId, Schema

from ..data.keys import RunKeys
from ..data.wire import check_batch, decode, decode_as
from .events import (
    Adopt,
    Announce,
    DriverSeen,
    FrameIn,
    Leave,
    MalformedIn,
    PlacementIn,
    Rejected,
    StaleIn,
    StopIn,
    Store,
    WorkerEvent,
    WorkerInstruction,
)  # fmt: skip
from .hosting import SOURCE, Hosting, host, without_loads
from .placement import Placement, tag_of
from .state import Channel, Duplicate, Expire, WorkerState

__all__ = ["Admission", "Counts", "WorkerCore"]

EXPIRY_EVERY_S = 0.5  # how often the open batches are checked for expiry


@dataclass(frozen=True)
class Admission:
    """What the place a frame arrives at decides before queueing it (thread-safe: frozen,
    made per placement): a frame tagged with another placement than `tag` is stale, not
    decoded (laid out for that placement, it would not fit this one's); one that does not
    decode to its channel's shape, or falls off the run's grid, is malformed; with lanes,
    a source frame of a batch another lane computes is not this worker's. The driver's
    source link may leave the loads off (`short`: its shape then)."""

    run: str
    version: int
    lane: int
    lane_for: Callable[[int], int]
    batch: int
    on_grid: bool  # the driver makes the batches: a frame must be one batch of its grid
    gather: bool  # a live source's: the grid's batches start at any tick (DriverCore)
    shapes: Mapping[Channel, tuple[int, ...]]  # what each channel's frame holds per tick
    short: Mapping[Channel, tuple[int, ...]] = field(default_factory=dict)  # without loads

    @functools.cached_property
    def tag(self) -> bytes:  # asked per frame
        return tag_of(self.version)

    def stale(self, tag: bytes | None) -> bool:
        return tag is not None and tag != self.tag

    def wanted(self, channel: Channel, first: int) -> bool:
        return not channel.key or self.lane_for(first // self.batch) == self.lane

    def judge(
        self, channel: Channel, payload: bytes, tag: bytes | None, now: float
    ) -> StaleIn | MalformedIn | tuple[FrameIn, np.ndarray] | None:
        """A frame on `channel`: the event it makes (an admitted frame with its values, to
        queue as they are), or None for another lane's source frame."""
        if self.stale(tag):
            return StaleIn()
        try:
            short, shape = self.short.get(channel), self.shapes[channel]
            # a source link leaves the loads off unless they are nonzero: tried first
            frame = (None if short is None else decode_as(payload, self.run, short)) or (
                decode_as(payload, self.run, shape)
            )
            if frame is None:  # not one of the shapes: the full decoding says what is wrong
                frame = decode(payload, self.run, shape if short is None else None)
            if short is not None and frame.values.shape[1:] not in (shape, short):
                msg = f"value shape {frame.values.shape[1:]}, expected {shape}"
                raise MalformedPayloadError(f"{msg} or {short} (without the loads)")
            if self.on_grid:
                check_batch(frame, self.batch, aligned=not self.gather)
        except MalformedPayloadError as exc:  # its traceback would keep the payload alive
            return MalformedIn(channel, exc.with_traceback(None))
        if not self.wanted(channel, frame.first):
            return None
        return FrameIn(channel, frame.first, frame.count, now, self.version), frame.values


@dataclass
class Counts:
    """The frames the core judged, by verdict (a worker's stats report them)."""

    frames: int = 0
    malformed: int = 0
    duplicates: int = 0
    expired: int = 0
    stale: int = 0


@dataclass
class WorkerCore:
    """The decisions of worker `worker` of a run of `schema` (see the module docstring)."""

    schema: Schema
    worker: str
    run: str
    sources: str = "link"
    batch: int = 1
    window: int = 8
    expire_after: float = 30.0
    driver_grace: float = 10.0
    gather: bool = False  # the driver gathers a live source's ticks (`Admission.gather`)
    hosting: Hosting | None = None
    state: WorkerState | None = None
    admission: Admission | None = None
    counts: Counts = field(default_factory=Counts)
    open: dict[int, int] = field(default_factory=dict)  # open batch -> its tick count
    _driver_lost: float | None = None
    _last_expiry: float | None = None
    _lane: tuple[int, tuple[str, ...]] = (0, ())  # the lane the hosting was built for
    _assign: Mapping[NodeId, str] = field(default_factory=dict)  # and its assignment

    @property
    def open_limit(self) -> int:
        """Batches kept open at most: the window several times over (for batches driven
        again, and ones waiting to expire); a flood of ticks opens no more."""
        return 4 * self.window + 8

    def took(self, placement: Placement) -> Hosting:
        """The shell built `placement`'s actors: its hosting, a fresh state, an admission.
        A placement that gives this worker the same lane as the one it hosts (a recovery
        that moved nothing) keeps the hosting, renumbered: its plan is the costly part."""
        at, lane_placement = placement.lane(self.worker)
        same = (at, lane_placement.workers) == self._lane and lane_placement.assign == self._assign
        if self.hosting is not None and same:
            self.hosting = dataclasses.replace(self.hosting, version=placement.version)
        else:
            self.hosting = host(self.schema, lane_placement, self.worker, self.sources)
        self._lane, self._assign = (at, lane_placement.workers), lane_placement.assign
        self.state = WorkerState(self.hosting.wiring, self.expire_after)
        lane, inputs = at, self.hosting.inputs
        shapes = {
            c: fields[0].shape if c.key else (sum(f.width for f in fields),)
            for c, fields in inputs.items()
        }
        short = {
            c: (sum(s.width for s in without_loads(segs)),)
            for c, segs in inputs.items()
            if c.sender == SOURCE and len(without_loads(segs)) < len(segs)
        }
        self.admission = Admission(
            self.run, placement.version, lane, placement.lane_for, self.batch,
            self.sources == "link", self.gather, shapes, short,
        )  # fmt: skip
        self.open.clear()
        return self.hosting

    def handle(self, event: WorkerEvent) -> list[WorkerInstruction]:
        """The instructions `event` calls for, in order."""
        if isinstance(event, FrameIn):
            return self._frame(event)
        if isinstance(event, StaleIn):
            self.counts.stale += 1
            return []
        if isinstance(event, MalformedIn):
            return self._malformed(str(event.channel), event.error)
        if isinstance(event, PlacementIn):
            return self._placement(event.payload)
        if isinstance(event, StopIn):
            if event.payload == self.run.encode():
                return [Leave("the run stopped")]
            wrong = ValueError(f"{event.payload[:40]!r}")
            return [Rejected("stop", RunKeys(self.run).stop, wrong, control=True)]
        if isinstance(event, DriverSeen):
            self._driver_lost = None if event.alive else event.now
            return []
        return self._timer(event.now)

    def _placement(self, payload: bytes) -> list[WorkerInstruction]:
        try:
            placement = Placement.from_json(payload)
            placement.check(self.schema)
        except MalformedPayloadError as exc:
            return [Rejected("placement", RunKeys(self.run).placement, exc, control=True)]
        if self.hosting is None or placement.version > self.hosting.version:
            return [Adopt(placement)]
        if placement.version == self.hosting.version:
            return [Announce(placement)]
        return []

    def _malformed(self, where: str, error: Exception) -> list[WorkerInstruction]:
        self.counts.frames += 1
        self.counts.malformed += 1
        return [Rejected("payload", where, error)]

    def _frame(self, e: FrameIn) -> list[WorkerInstruction]:
        if self.hosting is None or self.state is None or e.version != self.hosting.version:
            self.counts.stale += 1  # queued under an older placement
            return []
        known = self.open.get(e.first)
        if known is not None and known != e.count:
            msg = f"{e.count} ticks for batch {e.first}, which has {known}"
            return self._malformed(str(e.channel), MalformedPayloadError(msg))
        if known is None and len(self.open) >= self.open_limit:
            msg = f"batch {e.first} beyond the {self.open_limit} this worker keeps open"
            return self._malformed(str(e.channel), MalformedPayloadError(msg))
        self.counts.frames += 1
        step = self.state.arrived(e.first, e.channel, e.now)
        if isinstance(step, Duplicate):
            self.counts.duplicates += 1
            return []
        if step.release:
            self.open.pop(e.first, None)
        else:
            self.open[e.first] = e.count
        return [Store(e.first, e.channel), step]

    def _timer(self, now: float) -> list[WorkerInstruction]:
        lost = self._driver_lost
        if lost is not None and now - lost > self.driver_grace:
            return [Leave("the run's driver is gone")]
        if self._last_expiry is None:
            self._last_expiry = now
        if self.state is None or now - self._last_expiry <= EXPIRY_EVERY_S:
            return []
        self._last_expiry = now
        expired: list[WorkerInstruction] = []
        for ins in self.state.expire(now):
            assert isinstance(ins, Expire)
            self.counts.expired += 1
            self.open.pop(ins.batch, None)
            expired.append(ins)
        return expired
