"""The driver's decisions, apart from its transport: typed events in, typed instructions out
(zendyn.actors.core.events).

The shell (`Run` in zendyn.actors.shells.run over Zenoh, zendyn.actors.core.local in
memory) turns what arrives into events and carries out what comes back; this core holds
every choice of the driver, with no I/O and no clock of its own (times come with the events):

- membership: which workers are live, on which hosts, which took which placement;
- placement: when to place (at the start, after a worker was lost or joined, again if a
  placed worker is lost while placing), over which workers (the shell's `place` policy);
- streaming: at most `window` batches in flight, each sent to the least busy lane (link
  sources); a trajectory's batches are its ticks `batch` at a time, a live source's
  (`gather`) the ticks that have come when the window has room, `batch` at most: one tick
  at a time while the run keeps up, a backlog caught up in a few batches rather than one
  per tick; results accepted once, in tick order, from the lane and placement that own
  them (stale, malformed and duplicate ones counted and dropped); batches not completed
  within `expire_after` driven again; after a re-placement, every batch in flight driven
  again; no progress for `stall_timeout`, or no worker for `rejoin_timeout`: a failure;
  stopped by the user, no new batch, and the run ends once those in flight are delivered;
- reconnection: a client's liveliness token goes with its router and comes back through
  another (Zenoh gives a client one router at a time) or through the same one restarted.
  With several routers (`redundant`), or when every placed worker went at once (the
  router the driver shares with them went), a recovery that could place waits up to
  `reconnect_grace` more for the other lost workers; one back by then keeps its actors
  and counts as `reconnected`, not `lost`.
"""

from __future__ import annotations

import functools
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from zendyn.schema import MalformedPayloadError, NodeId, Schema

from ..data.wire import decode
from .control import Ready, decode_control
from .events import (
    Arrived,
    Deliver,
    DriverEvent,
    DriverInstruction,
    Fail,
    FaultInjected,
    HostToken,
    Placed,
    Publish,
    PublishPlacement,
    ReadyIn,
    Recovered,
    Redriven,
    Rejected,
    ResultIn,
    SeenIn,
    StopSending,
    Timer,
    WorkerToken,
)  # fmt: skip
from .hosting import SINK, SOURCE, link_nodes
from .placement import Placement
from .recovery import Recovery, ticks_spans
from .state import Channel, Duplicate, Wiring, WorkerState

__all__ = ["RECONNECT_GRACE", "DriverCore", "Lane", "Placer"]


Placer = Callable[[list[str], int, dict[str, str]], Placement]  # workers, version, hosts

# A client whose router went is back through another within about 20 ms on loopback, and
# clients of a restarted router within 100 ms of one another: 300 ms leaves room for load.
RECONNECT_GRACE = 0.3
# A placement not yet taken by every worker goes out again this often (a quarter of
# `expire_after` at most, so that it goes out again before the below): a worker whose
# session was reconnecting when it went out never got it (nor does a lost ready come again).
# One that took an earlier placement (its kernels are loaded) but not this one after
# `expire_after` is placed around, as if lost: a worker's session was seen to come back
# deaf to the driver's puts after another peer of the run was stopped for seconds.
REPUBLISH_EVERY_S = 1.0


@dataclass
class Lane:
    """A lane's ends at the driver (the whole placement without lanes): the workers that
    read sources and what each reads (`link` sources), and its sink's channels and state."""

    placement: Placement  # the one it was built for: results are checked against it
    feeds: list[tuple[str, list[NodeId]]]  # per fed worker: its sources
    columns: dict[Channel, np.ndarray]  # channel -> QD columns (0-based joints) it carries
    state: WorkerState
    pending: dict[int, np.ndarray] = field(default_factory=dict)

    @functools.cached_property
    def whole(self) -> bool:
        """One sink channel carries Q_D of every joint, in order (a batch's result is its
        frame's values)."""
        columns = list(self.columns.values())
        return len(columns) == 1 and np.array_equal(columns[0], np.arange(len(columns[0])))


@dataclass
class _Recovery:
    events: list[Recovery]
    old: Placement
    deadline: float
    settle: float | None = None  # until then, wait for the old placement's workers

    @property
    def lost(self) -> set[str]:
        return {e.worker for e in self.events if e.event == "lost"}


class DriverCore:
    """The decisions of the driver of run `run` (see the module docstring). `place` makes a
    placement over workers (sorted ids, a version, their hosts): the run's policy."""

    def __init__(
        self, schema: Schema, run: str, place: Placer,
        batch: int = 1, window: int = 8, sources: str = "link", expire_after: float = 10.0,
        stall_timeout: float = 60.0, rejoin_timeout: float = 10.0,
        reconnect_grace: float = RECONNECT_GRACE, redundant: bool = False, gather: bool = False,
    ) -> None:  # fmt: skip
        self.schema, self.run, self._make = schema, run, place
        self.batch, self.window, self.sources = batch, window, sources
        self.gather = gather  # a live source's batches: the ticks waiting (module docstring)
        self.expire_after, self.stall_timeout = expire_after, stall_timeout
        self.rejoin_timeout, self.reconnect_grace = rejoin_timeout, reconnect_grace
        self.redundant = redundant  # the driver reaches its workers through several routers
        self.live: dict[str, float] = {}
        self.hosts: dict[str, str] = {}  # worker -> the host it announced
        self.ready: dict[str, Ready] = {}
        self._placed_on: dict[str, str] = {}  # worker -> host, of the placement taken
        self.seen: dict[str, float] = {}  # worker -> its last telemetry
        self.faults: dict[str, float] = {}  # worker -> when a fault was injected
        self.placement: Placement | None = None  # the one results come under
        self.placing: Placement | None = None  # published, not yet taken by every worker
        self.lanes: list[Lane] = []
        # worker of a sink channel -> (its lane, channel, result shape, lane index)
        self._ends: dict[str, tuple[Lane, Channel, tuple[int], int]] = {}
        self.serving = False  # inputs from outside clients: results counted, not kept
        self.served = 0
        self.malformed = self.duplicates = self.stale = self.redriven = 0
        self.ticks_sent = self.ticks_replayed = self.batches_sent = 0
        # (first tick, count, seconds) per batch; none of a live source's (it may run for days)
        self.latencies: list[tuple[int, int, float]] = []
        self.recoveries: list[Recovery] = []
        self._sent_to: dict[int, list[int]] = {}  # first tick -> the lanes it went to (link)
        self._sent_at: dict[int, float] = {}  # first tick -> last (re)publish
        self._first_sent: dict[int, float] = {}  # first tick -> its first publish, until released
        self._redrive_due = 0.0  # no batch in flight is due to be driven again before this
        self._done: dict[int, np.ndarray] = {}
        self._lost: list[tuple[str, float]] = []  # placed workers lost while streaming
        self._joined: list[tuple[str, float]] = []
        self._mending: list[Recovery] = []  # recoveries waiting for their first delivery
        self._recovery: _Recovery | None = None
        self.streaming = False
        self.stopped_early = False  # the user stopped the run before its last tick was sent
        self.ticks = 0
        self.available = 0  # ticks a live source has (`begin`: all of them otherwise)
        self._live = False
        self._next = self._delivered = 0  # the first tick not sent, not delivered
        self._open: deque[int] = deque()  # the batches sent, not delivered: first ticks, in order
        self._counts: dict[int, int] = {}  # and their tick counts
        self._last_progress = 0.0
        self._version = 0  # the last placement version published
        self._republish_due: float | None = None  # when `placing` goes out again
        self._placing_since: float | None = None  # the first timer after it went out

    # --- membership and placement -------------------------------------------------------
    def enough(self, expect: int) -> bool:
        """At least `expect` workers live, each with its host known: time to place."""
        return len(self.live) >= expect and self.hosts.keys() >= self.live.keys()

    def place(self) -> list[DriverInstruction]:
        """Place over the live workers (their hosts known), as the next version (a worker
        takes only a newer version than the one it holds). A recovery that got back every
        worker of the old placement, on the same hosts, keeps its assignment: nothing to
        move, and no policy to run again (`auto` weighs candidates for ~0.3 s)."""
        workers = sorted(self.live)
        hosts = {w: self.hosts[w] for w in workers}
        self._version += 1
        self._republish_due = self._placing_since = None  # the next timer sets them
        r = self._recovery
        if r is not None and set(workers) == set(r.old.workers) and hosts == self._placed_on:
            self.placing = r.old.renumbered(self._version)
        else:
            self.placing = self._make(workers, self._version, hosts)
        return [PublishPlacement(self.placing)]

    @property
    def published(self) -> Placement | None:
        """The newest placement published (a worker that missed it asks for it)."""
        return self.placing or self.placement

    @property
    def placed(self) -> bool:
        return self.placing is None and self.placement is not None

    def taken_by(self) -> list[str]:
        """The workers of the placement being placed that said ready for it."""
        p = self.placing
        if p is None:
            return []
        return [w for w in p.workers if w in self.ready and self.ready[w].version == p.version]

    def _republish(self, now: float) -> list[DriverInstruction]:
        """The placement being placed, again as often as REPUBLISH_EVERY_S says (a
        worker that holds it says ready again); past `expire_after`, a worker that took an
        earlier one but not this is lost to the run (placed around; back with its token)."""
        p = self.placing
        if p is None:
            return []
        if self._placing_since is None:
            self._placing_since = now
        if now - self._placing_since > self.expire_after:
            deaf = [w for w in p.workers if w in self.ready and self.ready[w].version < p.version]
            for w in deaf:
                self._membership(WorkerToken(w, False, now))
            if deaf:
                self.placing = None  # the timer places again over the rest
                return []
        every = min(REPUBLISH_EVERY_S, self.expire_after / 4)
        if self._republish_due is None:
            self._republish_due = now + every
        elif now >= self._republish_due:
            self._republish_due = now + every
            return [PublishPlacement(p)]
        return []

    def _took(self, now: float) -> list[DriverInstruction]:
        """Every worker of the placement being placed took it: build its lanes' ends."""
        placement, self.placing = self.placing, None
        assert placement is not None
        self.placement, self.lanes, self._ends = placement, [], {}
        self._placed_on = {w: self.hosts.get(w, "") for w in placement.workers}
        self._sent_to = {}  # lanes of the old placement; batches in flight go out again
        for lane in placement.lanes or (placement,):
            columns = {}
            for w in lane.workers:
                ids = link_nodes(self.schema, lane, w).get(SINK, [])
                if ids:
                    columns[Channel(w)] = np.array([i.index[0] - 1 for i in ids])
            wiring = Wiring(tuple(sorted(columns, key=str)), (), {})
            feeds = list(link_nodes(self.schema, lane, SOURCE).items())
            end = Lane(placement, feeds if self.sources == "link" else [], columns,
                       WorkerState(wiring, expire_after=1e9))  # fmt: skip
            self.lanes.append(end)
            at = len(self.lanes) - 1
            self._ends |= {c.sender: (end, c, (len(cols),), at) for c, cols in columns.items()}
        took = [(w, at) for w, at in self._joined if w in placement.workers]
        self._joined = [(w, at) for w, at in self._joined if w not in placement.workers]
        out: list[DriverInstruction] = [Placed(placement)]
        if (r := self._recovery) is not None:  # one that joined while re-placing is its event
            r.events += [Recovery(w, "joined", at, None) for w, at in took if w not in r.lost]
            out += self._recovered(placement, now)
        return out

    def _membership(self, e: WorkerToken | HostToken | ReadyIn) -> list[DriverInstruction]:
        if isinstance(e, HostToken):
            if e.alive:
                self.hosts[e.worker] = e.host
            else:
                self.hosts.pop(e.worker, None)
            return []
        if isinstance(e, ReadyIn):
            try:
                ready = decode_control(Ready, e.payload)
            except MalformedPayloadError as exc:
                return [Rejected("ready", e.key, exc, control=True)]
            known = self.ready.get(e.worker)
            if known is None or ready.version >= known.version:  # a late older one: ignored
                self.ready[e.worker] = ready
            p = self.placing
            if p is not None and len(self.taken_by()) == len(p.workers):
                return self._took(e.now)
            return []
        placed = self.placement is not None and e.worker in self.placement.workers
        placing = self.placing is not None and e.worker in self.placing.workers
        if e.alive:
            self.live[e.worker] = e.now
            if self.streaming and (not placed or self._missing(e.worker)):
                self._joined.append((e.worker, e.now))
        else:
            self.live.pop(e.worker, None)
            if self.streaming and (placed or placing):
                self._lost.append((e.worker, e.now))
            elif placing:  # lost before streaming: place again over the others
                self.placing = None
        return []

    # --- results --------------------------------------------------------------------------
    def _result(self, e: ResultIn) -> list[DriverInstruction]:
        tag = e.tag or b""
        sink_tag = b"" if self.placement is None else self.placement.tag
        if self._ends and tag != sink_tag:
            if tag.isdigit() and int(tag) < int(sink_tag):
                self.stale += 1  # a result of an older placement: its batch is driven again
                return []
            self.malformed += 1  # no placement tag, or one this run never published
            return [Rejected("result", e.key, "no placement tag of this run")]
        end = self._ends.get(e.worker)
        if end is None:
            self.malformed += 1
            return [Rejected("result", e.key, f"{e.worker} hosts no sink of this run")]
        sink, channel, shape, at = end
        try:
            frame = decode(e.payload, self.run, shape)
            # a late second result of a delivered batch (with lanes, a batch driven again
            # may have gone to another lane, whose sink released it)
            if any(frame.first in lane.state.released for lane in self.lanes):
                self.duplicates += 1
                return []
            if not self.serving and self._counts.get(frame.first) != frame.count:
                msg = f"ticks {frame.first}+{frame.count} were not published by this run"
                raise MalformedPayloadError(msg)
            if at not in self._lanes_of(frame.first):
                msg = f"ticks {frame.first}+{frame.count} belong to another lane than {e.worker}'s"
                raise MalformedPayloadError(msg)
        except MalformedPayloadError as exc:
            self.malformed += 1
            return [Rejected("payload", e.key, exc)]
        step = sink.state.arrived(frame.first, channel, e.now)
        if isinstance(step, Duplicate):
            self.duplicates += 1
            return []
        if self.serving:  # inputs come from an outside client: count, keep nothing
            self.served += step.release
            return []
        if step.release and sink.whole:  # its one sink channel carries every joint in order
            tau = sink.pending[frame.first] = np.array(frame.values)
        else:
            tau = sink.pending.setdefault(frame.first, np.zeros((frame.count, self.schema.n)))
            tau[:, sink.columns[channel]] = frame.values
        if step.release:
            sent_at = self._first_sent.pop(frame.first)
            if not self._live:
                self.latencies.append((frame.first, frame.count, e.now - sent_at))
            self._sent_at.pop(frame.first, None)
            self._sent_to.pop(frame.first, None)
            self._done[frame.first] = sink.pending.pop(frame.first)
            if self.streaming:  # delivered, and the next batch out: no wait for a timer
                self._last_progress = e.now
                return self._step(e.now)
        return []

    def _lanes_of(self, first: int) -> list[int]:
        """The lanes that may send the result of batch `first`: those it went to, or with
        keys sources, the one `Placement.lane_for` names (outside clients feed every lane)."""
        if self.sources == "link":
            return self._sent_to.get(first, [])
        assert self.placement is not None
        return [self.placement.lane_for(first // self.batch)]  # keys sources: a fixed grid

    # --- streaming ------------------------------------------------------------------------
    def begin(self, ticks: int, now: float, live: bool = False) -> None:
        """Stream `ticks` ticks from now on (a run streams one trajectory: ticks are ids);
        `live`: the ticks come one by one (`Arrived`), and a batch goes out once whole (with
        `gather`, once one of its ticks has come)."""
        self.ticks, self.streaming, self._last_progress = ticks, True, now
        self.available = 0 if live else ticks
        self._live = live
        self._next = self._delivered = 0
        self._open, self._counts, self._done = deque(), {}, {}

    @property
    def complete(self) -> bool:
        return self._delivered >= self.ticks

    @property
    def in_flight(self) -> int:
        """Batches sent and not yet delivered (results that will still come)."""
        return len(self._open)

    def _publish(self, first: int, now: float, again: bool = False) -> Publish:
        count = self._counts[first]
        lane = None
        if self.sources == "link" and self.lanes:
            lane = 0
            if len(self.lanes) > 1:  # the least busy (counted over the batches in flight)
                in_flight = [0] * len(self.lanes)
                for lanes in self._sent_to.values():
                    in_flight[lanes[-1]] += 1
                lane = min(range(len(self.lanes)), key=in_flight.__getitem__)
            self._sent_to.setdefault(first, []).append(lane)
        self._sent_at[first] = now
        if again:
            self.ticks_replayed += count
        else:
            self._first_sent[first] = now
            self.ticks_sent += count
            self.batches_sent += 1
        return Publish(first, count, lane, again)

    def _next_count(self) -> int:
        """The ticks of the next batch, if it can go out now (0 if not): the window has
        room, and its ticks have arrived (all of them, or with `gather` at least one)."""
        if self._next >= self.ticks or len(self._open) >= self.window:
            return 0
        count = min(self.batch, self.ticks - self._next)
        if self.gather:
            return min(count, self.available - self._next)
        return count if self._next + count <= self.available else 0

    def _inflight(self) -> list[int]:
        return [f for f in self._open if f not in self._done]

    def _spans(self) -> str:
        return ticks_spans([(f, self._counts[f]) for f in self._inflight()])

    def _step(self, now: float) -> list[DriverInstruction]:
        """What time calls for while streaming: recovery, deliveries in tick order, new
        batches in the room they leave (at once: a slot freed waits for no other event),
        batches driven again, a stall."""
        out: list[DriverInstruction] = []
        if (self._lost or self._joined) and self._recovery is None:
            self._start_recovery(now)
        if self._recovery is not None:
            out += self._recover(now)
        while self._open and (first := self._open[0]) in self._done:
            out.append(Deliver(first, self._done.pop(first)))
            self._open.popleft()
            self._delivered += self._counts.pop(first)
            for r in self._mending:
                r.recovered_at = now
            self._mending = []
        if self.placed and self._recovery is None:
            while count := self._next_count():
                self._counts[self._next] = count
                self._open.append(self._next)
                out.append(self._publish(self._next, now))
                self._next += count
        if self.placed and self._recovery is None and now >= self._redrive_due:
            inflight = self._inflight()
            for first in inflight:
                if now - self._sent_at.get(first, now) > self.expire_after:
                    self.redriven += 1
                    out += [Redriven(first, self.expire_after), self._publish(first, now, True)]
            # the next batch due: every later (re)publish is due later still
            oldest = min((self._sent_at.get(f, now) for f in inflight), default=now)
            self._redrive_due = oldest + self.expire_after
        waiting = self._delivered >= self.available  # for a live source's next
        if not self.complete and not waiting and now - self._last_progress > self.stall_timeout:
            spans = self._spans()
            why = f"no progress for {self.stall_timeout:.0f} s"
            out.append(Fail(f"run {self.run}: {why}; ticks not completed: {spans}"))
        return out

    # --- recovery -------------------------------------------------------------------------
    def _lost_event(self, worker: str, detected_at: float) -> Recovery:
        """A lost worker's recovery; its fault time: an injected fault's, else its last
        telemetry."""
        return Recovery(worker, "lost", detected_at, self.faults.get(worker, self.seen.get(worker)))

    def _missing(self, worker: str) -> bool:
        """Whether `worker` is placed but was lost, and no placement without it is taken
        yet: back, it must be placed on again (it dropped its state)."""
        r = self._recovery
        return any(w == worker for w, _ in self._lost) or (r is not None and worker in r.lost)

    def _start_recovery(self, now: float) -> None:
        assert self.placement is not None
        events = [self._lost_event(w, at) for w, at in self._lost]
        lost = {w for w, _ in self._lost}  # a worker lost and back: a lost event, no joined
        events += [Recovery(w, "joined", at, None) for w, at in self._joined if w not in lost]
        self._lost, self._joined = [], []
        self._recovery = _Recovery(events, self.placement, now + self.rejoin_timeout)
        self.placing = None

    def _recover(self, now: float) -> list[DriverInstruction]:
        """Place again over the live workers (once their hosts are known, and the lost ones
        are back or their grace is over); again if a placed worker is lost meanwhile; fail
        if none is left for `rejoin_timeout`."""
        r = self._recovery
        assert r is not None
        if self._lost:  # more went: place anew, waiting as the losses now call for
            r.events += [self._lost_event(w, at) for w, at in self._lost if w in r.old.workers]
            self._lost = []
            self.placing, r.settle = None, None
        if self.placing is not None:
            return []
        if self.live and self.hosts.keys() >= self.live.keys():  # it could place
            if r.settle is None:
                wait = self.redundant or r.lost >= set(r.old.workers)  # a router's fault
                r.settle = now + (self.reconnect_grace if wait else 0.0)
            if self.live.keys() >= set(r.old.workers) or now >= r.settle:
                return self.place()
        if not self.live and now > r.deadline:
            lost = ", ".join(e.worker for e in r.events if e.event == "lost")
            why = f"no worker left (lost: {lost}) for {self.rejoin_timeout:.0f} s"
            spans = self._spans()
            return [Fail(f"run {self.run}: {why}; ticks not completed: {spans}")]
        return []

    def _recovered(self, placement: Placement, now: float) -> list[DriverInstruction]:
        """The re-placement is taken: drive again every batch in flight."""
        r, self._recovery = self._recovery, None
        assert r is not None
        moved = sum(len(set(placement.hosted(w)) - set(r.old.hosted(w))) for w in placement.workers)
        replays = [self._publish(first, now, True) for first in self._inflight()]
        replayed = sum(p.count for p in replays)
        for e in r.events:
            e.actors_moved, e.ticks_replayed = moved, replayed
            if e.event == "lost" and e.worker in placement.workers:
                e.event = "reconnected"  # back before its actors moved
        self.recoveries += r.events
        self._mending += r.events
        return [*replays, Recovered(tuple(r.events), placement.version)]

    # --- events ---------------------------------------------------------------------------
    def handle(self, event: DriverEvent) -> list[DriverInstruction]:
        """The instructions `event` calls for, in order."""
        if isinstance(event, Timer):
            again = self._republish(event.now)
            if self.streaming:
                return again + self._step(event.now)
            if self._version and self.placing is None and self.placement is None:
                return self.place() if self.enough(1) else []  # lost while first placing
            return again
        out: list[DriverInstruction] = []
        if isinstance(event, WorkerToken | HostToken | ReadyIn):
            out = self._membership(event)
        elif isinstance(event, SeenIn):
            self.seen[event.worker] = event.now
        elif isinstance(event, FaultInjected):
            self.faults[event.worker] = event.now
        elif isinstance(event, Arrived):  # a stall counts from here: the source was idle
            # the newest count: two threads that tell of a live source may cross
            self.available, self._last_progress = max(self.available, event.ticks), event.now
            return self._step(event.now) if self.streaming else []
        elif isinstance(event, StopSending):
            self.stopped_early = self.streaming and self._next < self.ticks
            self.ticks = min(self.ticks, self._next)
        else:
            out = self._result(event)
        if self.streaming:
            self._last_progress = event.now
        return out
