"""The driver's Zenoh shell: what arrives becomes events for its `DriverCore`, and the
core's instructions become puts (zendyn.actors.core.events). No decision is made here.

While the run streams, a result is handled where it arrives, in its subscriber's callback
thread: the batch it completes is delivered and the next one published at once (a hop to
the run's thread cost as much CPU as the rest of a batch's handling, and delayed the next
batch by as much), unless a window of deliveries waits for the run's reader (who sets the
pace). A live stream (`Run.answer_live`) has no hop to the run's thread at all: each state
is handed to the core in its source's thread, and each delivery to `answer` in the thread
of the result that made it (with the workers in this process, whose frames `LocalBus` hands
over in the publisher's thread, the source's thread computes each state while it keeps up,
and the run's thread gathers them once it falls behind: see `Streams.arrived`).
Every other message is queued (`inbox`) and `pump` hands it to the core on the run's
thread. One lock makes the two take turns; what comes back is carried out where it was
decided: batches published to their lane's workers and to the public source keys,
placements, deliveries (`delivered`, for the run to yield, or `answer`), refusals, and the
warnings of redrives and recoveries.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
import zenoh
from zendyn.schema import MalformedPayloadError, NodeId, RunError

from ..core.control import Rejections, Stats, checked_control
from ..core.driver_core import DriverCore
from ..core.events import (
    Deliver,
    DriverEvent,
    DriverInstruction,
    Fail,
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
    WorkerToken,
)  # fmt: skip
from ..core.hosting import SINK, SOURCE, SOURCE_KINDS, SourceLinks
from ..core.placement import Placement
from ..core.recovery import Recovery
from ..data.bus import Link, Message, ZenohBus
from ..data.keys import RunKeys
from ..data.wire import encode

__all__ = ["Driver"]

log = logging.getLogger("zendyn.run")
BLOCK = zenoh.CongestionControl.BLOCK


class Driver:
    """The shell of `core` for run `keys.run`; `declare(session)` subscribes on a session."""

    session: zenoh.Session

    def __init__(self, keys: RunKeys, core: DriverCore) -> None:
        self.keys, self.core, self.id = keys, core, keys.run
        self.inbox: queue.SimpleQueue[DriverEvent | None] = queue.SimpleQueue()  # None: a wake
        self.turn = threading.Lock()  # held by whichever thread works on the core now
        self._failed: RunError | None = None  # raised in a callback thread, for `pump`
        self.rejections = Rejections(log, f"run {self.id}")  # malformed messages
        self.sources: dict[str, zenoh.Publisher] = {}  # source kind -> its public key
        self._observed: set[str] = set()  # source kinds something subscribes to
        self._feed_pubs: dict[str, Link] = {}  # worker -> its sources' link
        self.messages = 0
        self.trajectory: SourceLinks | None = None  # what `Publish` sends from
        self.delivered: deque[tuple[int, np.ndarray]] = deque()  # (first tick, Q_D) to yield
        self.answer: Callable[[int, np.ndarray], None] | None = None  # else `delivered`
        self.bus: ZenohBus | None = None  # the links' (`declare`)
        # a message's worker, by its key (a parse cost a result 1.8 µs; a few keys a run)
        self._worker_at = functools.lru_cache(maxsize=256)(lambda key: keys.parse(key).worker)

    def declare(self, session: zenoh.Session, bus: ZenohBus | None = None) -> list[Any]:
        """Subscribe to the workers' tokens, ready messages, counters and results (these
        on `bus`, by default Zenoh's on `session`)."""
        self.session = s = session
        self.bus = bus = bus or ZenohBus(s)
        return [
            s.liveliness().declare_subscriber(self.keys.host(), self._on_host, history=True),
            s.liveliness().declare_subscriber(self.keys.worker(), self._on_worker, history=True),
            s.declare_subscriber(self.keys.telemetry("*", "counters"), self._on_counters),
            s.declare_subscriber(self.keys.ready(), self._on_ready),
            bus.subscribe(self.keys.link("*", SINK), self._on_sink),
        ]

    def declare_sources(self) -> list[Any]:
        """Publishers on the public source keys, each watching whether anything reads it."""
        listeners = []
        for kind in SOURCE_KINDS:
            key = self.keys.node(NodeId(kind))
            pub = self.session.declare_publisher(key, congestion_control=BLOCK)
            listeners.append(pub.declare_matching_listener(self._observer(kind)))
            self.sources[kind] = pub
        return listeners

    def _on_host(self, sample: zenoh.Sample) -> None:
        token, alive = self.keys.parse(str(sample.key_expr)), sample.kind == zenoh.SampleKind.PUT
        self.inbox.put(HostToken(token.worker, token.host, alive, time.time()))

    def _on_worker(self, sample: zenoh.Sample) -> None:
        alive = sample.kind == zenoh.SampleKind.PUT
        self.inbox.put(WorkerToken(self._worker_of(sample), alive, time.time()))

    def _on_counters(self, sample: zenoh.Sample) -> None:
        self.inbox.put(SeenIn(self._worker_of(sample), time.time()))

    def _on_ready(self, sample: zenoh.Sample) -> None:
        worker, key, payload = self._worker_of(sample), str(sample.key_expr), sample.payload
        self.inbox.put(ReadyIn(worker, key, payload.to_bytes(), time.time()))

    def _worker_of(self, sample: zenoh.Sample) -> str:
        return self._worker_at(str(sample.key_expr))

    def _on_sink(self, message: Message) -> None:
        worker = self._worker_at(message.key)
        event = ResultIn(worker, message.key, message.payload, message.tag, time.time())
        if not self.core.streaming or len(self.delivered) >= self.core.window:
            self.inbox.put(event)  # the run's thread: it yields what it delivers first
            return
        before = len(self.delivered)
        self.handle_here(event)
        # the run's thread is woken once half a window waits, or when nothing more will
        # come: a wake per delivery at batch 1 cost it more than yielding the delivery
        after, half = len(self.delivered), max(1, self.core.window // 2)
        if after and (before < half <= after or not self.core.in_flight):
            self.inbox.put(None)

    @property
    def observed(self) -> frozenset[str]:
        """The source kinds something outside subscribes to now (their keys are published)."""
        return frozenset(self._observed)

    def _observer(self, kind: str) -> Callable[[zenoh.MatchingStatus], None]:
        """Track whether something subscribes to source `kind`'s public key."""

        def on_status(status: zenoh.MatchingStatus) -> None:
            (self._observed.add if status.matching else self._observed.discard)(kind)

        return on_status

    # --- events in, instructions out ----------------------------------------------------------
    def pump(self, timeout: float) -> bool:
        """Hand one event to the core if one arrives within `timeout` (or wake for a
        delivery made in a callback thread); True if one did. A failure in a callback
        thread (`handle_here`) is raised here, once."""
        try:
            event = self.inbox.get(timeout=timeout)
        except queue.Empty:
            return False
        if self._failed is not None:
            failed, self._failed = self._failed, None
            raise failed
        if event is not None:
            self.handle(event)
        return True

    def handle_here(self, event: DriverEvent) -> None:
        """`handle` in a callback thread: a run's failure there goes to the run's thread,
        which `pump` raises it in (a callback's exception would only be logged by Zenoh)."""
        try:
            self.handle(event)
        except RunError as exc:
            self._failed = exc
            self.inbox.put(None)

    def handle(self, event: DriverEvent) -> None:
        """Hand `event` to the core and carry out what it calls for, in turn with the
        callback threads."""
        with self.turn if self.bus is None else self.bus.held(self.turn):
            self.execute(self.core.handle(event))

    def execute(self, todo: list[DriverInstruction]) -> None:
        """Carry out the core's instructions (the caller holds `turn`, or streams nothing)."""
        for ins in todo:
            if isinstance(ins, Publish):
                self._publish(ins)
            elif isinstance(ins, Deliver):
                if self.answer is not None:
                    self.answer(ins.first, ins.tau)
                else:
                    self.delivered.append((ins.first, ins.tau))
            elif isinstance(ins, PublishPlacement):
                payload = ins.placement.to_json()
                self.session.put(self.keys.placement, payload, congestion_control=BLOCK)
            elif isinstance(ins, Placed):
                self._feed(ins.placement)
            elif isinstance(ins, Rejected):
                self.rejections.record(ins.what, ins.key, ins.error, ins.control)
            elif isinstance(ins, Redriven):
                log.warning("run %s: batch %d not completed in %.0f s; driving it again",
                            self.id, ins.first, ins.after)  # fmt: skip
            elif isinstance(ins, Recovered):
                self._log_recovery(ins.events, ins.version)
            elif isinstance(ins, Fail):
                raise RunError(ins.message)

    def _log_recovery(self, events: tuple[Recovery, ...], version: int) -> None:
        for e in events:
            log.warning(
                "run %s: worker %s %s; placement %d moved %d actors, replayed %d ticks",
                self.id, e.worker, e.event, version, e.actors_moved, e.ticks_replayed,
            )  # fmt: skip

    def _feed(self, placement: Placement) -> None:
        """The links to the workers that read sources (one publisher per worker, kept
        across placements; those to workers now unplaced go)."""
        assert self.bus is not None
        bus = self.bus
        for lane in self.core.lanes:
            for w, _ in lane.feeds:
                if w not in self._feed_pubs:
                    self._feed_pubs[w] = bus.publisher(self.keys.link(SOURCE, w), shared=True)
        for w in self._feed_pubs.keys() - set(placement.workers):
            with contextlib.suppress(zenoh.ZError):
                self._feed_pubs.pop(w).undeclare()

    def _publish(self, ins: Publish) -> None:
        """Send a batch to its lane's workers (link sources), and to the public source keys
        when something subscribes to them (or the workers read them: keys sources)."""
        assert self.trajectory is not None and self.core.placement is not None
        tag = self.core.placement.tag
        if ins.lane is not None:
            feeds = self.core.lanes[ins.lane].feeds
            for w, payload in self.trajectory.frames(ins.first, ins.count, feeds):
                self._feed_pubs[w].put(payload, tag)
                self.messages += 1
        read = [k for k in self.sources if self.core.sources == "keys" or k in self._observed]
        if read:
            values = self.trajectory.values(ins.first, ins.count)
            for kind in read:
                self.sources[kind].put(encode(self.id, ins.first, values[kind]))
                self.messages += 1

    def query_stats(self) -> list[dict[str, Any]]:
        """Every worker's counters and timings (a query on @stats/*), sorted by worker id; a
        malformed answer is counted, as any malformed message."""
        stats = []
        for reply in self.session.get(self.keys.stats(), timeout=10.0):
            if reply.ok is not None:
                try:
                    stats.append(checked_control(Stats, reply.ok.payload.to_bytes()))
                except MalformedPayloadError as exc:
                    self.rejections.count("stats", str(reply.ok.key_expr), exc)
        return sorted(stats, key=lambda s: s["id"])

    def close(self) -> None:
        """Undeclare the source keys and the links to workers."""
        declared: list[Any] = [*self.sources.values(), *self._feed_pubs.values()]
        for d in declared:
            with contextlib.suppress(zenoh.ZError):
                d.undeclare()
