"""A worker: one process that hosts actors of a run and fires them on Zenoh messages.

It announces itself with a liveliness token, fetches the run's description and the
constants it needs (queries, so it may start late), then turns what arrives into events for
its `WorkerCore` (zendyn.actors.core.worker_core), which decides, and carries out the
instructions that come back: kernels (`Batches`), coalesced link messages (over the `Bus`),
a node's own key whenever something subscribes to it. A data frame is handled where it
arrives, in its subscriber's callback thread (a hop to another thread cost as much CPU as
the rest of the frame's handling); control messages are queued for the main thread, which
also keeps the time. One lock makes the two take turns.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import queue
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

import msgspec
import numpy as np
import zenoh
from zendyn.schema import NodeId

from ..core.batches import Batches
from ..core.control import Ready, Rejections
from ..core.events import (
    Adopt,
    DriverSeen,
    FrameIn,
    Leave,
    PlacementIn,
    Rejected,
    StopIn,
    Store,
    Timer,
    WorkerEvent,
    WorkerInstruction,
)
from ..core.hosting import Hosting
from ..core.placement import Placement
from ..core.state import Advance, Channel, Dest, Expire
from ..core.worker_core import WorkerCore
from ..data.bus import Link, Message, ZenohBus
from ..data.keys import RunKeys, checked_worker_id, default_host, key_chunk
from ..data.wire import encode
from .fetch import fetch_constants, fetch_description, measure_clock
from .worker_telemetry import FLUSH_EVERY_S, WorkerTelemetry, layout

__all__ = ["Worker"]

log = logging.getLogger("zendyn.worker")
TIMER_EVERY_S = 0.05  # how often the main thread hands the core the time (grace, expiry)
BLOCK = zenoh.CongestionControl.BLOCK


class Worker:
    """The actors of one worker process for one run. `serve()` runs until the run stops."""

    def __init__(
        self, session: zenoh.Session, run: str, worker_id: str | None = None,
        record_events: bool = False, expire_after: float = 30.0, startup_timeout: float = 60.0,
        host: str | None = None, driver_grace: float = 10.0, transport: str = "",
        allow_extensions: tuple[str, ...] = (),
    ) -> None:  # fmt: skip
        self.session, self.bus = session, ZenohBus(session)
        self.transport = transport  # how the session is connected, for the waiting line
        self.allow_extensions = allow_extensions  # modules beyond zendyn's a run may name
        self.keys = RunKeys(run)
        self.id = checked_worker_id(worker_id)
        self.host = key_chunk(host) if host else default_host()
        self.record_events, self.expire_after = record_events, expire_after
        self.startup_timeout = startup_timeout
        self.driver_grace = driver_grace  # seconds the driver may be gone (a router restart)
        self.inbox: queue.SimpleQueue[WorkerEvent | tuple[str, Any]] = queue.SimpleQueue()
        self.measured = WorkerTelemetry()
        self.rejections = Rejections(log, f"worker {self.id}")  # malformed messages
        self.stopping = threading.Event()
        self.core: WorkerCore | None = None
        self.batches: Batches | None = None
        self._tag = b"0"  # the placement version, attached to every link message
        self._phases: list[str] = []  # per group of the placement, its busy_s key
        self._constants: dict[NodeId, np.ndarray] = {}  # fetched once per run
        self.observed: set[NodeId] = set()
        self.telemetry = True
        self.clock_offset = 0.0  # seconds to add to local times to get the driver's clock
        self._declared: list[Any] = []
        self._data: list[Any] = []  # declarations of the current placement
        self._io: tuple[Any, ...] = ()  # what they were declared for (`_take`)
        self.links: dict[Dest, Link] = {}
        self._watched: dict[int, list[NodeId]] = {}  # group -> its observed nodes
        self._kernels = threading.Thread()  # loads the compiled kernels (`start`)
        self._turn = threading.Lock()  # held by whichever thread works on the core now
        self._retired: list[Any] = []  # declarations replaced, undeclared outside the lock
        self._flushed = self._timed = 0.0  # when the telemetry went out, the core was timed

    # --- set-up -------------------------------------------------------------------------
    def start(self) -> None:
        """Announce (host first, so a driver that sees the worker knows its host), fetch the
        run, and listen for placements and the stop signal. The compiled kernels load from
        numba's cache meanwhile, in a thread (a placement is taken up once they are)."""
        from zendyn.schema.compute.kernels import compile_kernels

        self._kernels = threading.Thread(target=compile_kernels, daemon=True)
        self._kernels.start()
        tokens = self.session.liveliness()
        self._declared.append(tokens.declare_token(self.keys.host(self.host, self.id)))
        self._declared.append(tokens.declare_token(self.keys.worker(self.id)))
        schema, info = fetch_description(
            self.session, self.keys, f"worker {self.id}", self.startup_timeout, self.transport,
            self.allow_extensions, self.rejections, self.stopping.is_set,
        )  # fmt: skip
        self.schema = schema
        self.core = WorkerCore(
            schema, self.id, self.keys.run, str(info.get("sources", "link")),
            int(info.get("batch", 1)), int(info.get("window", 8)),
            float(info.get("expire_after_s", self.expire_after)), self.driver_grace,
        )  # fmt: skip
        self.record_events = self.record_events or bool(info.get("record_events", False))
        self.telemetry = bool(info.get("telemetry", True))
        if info.get("host", socket.gethostname()) != socket.gethostname():
            # on the driver's own host the clocks are one: measuring would only add noise
            best = measure_clock(self.session, self.keys)
            if best is not None:
                self.clock_offset = best[1]
                log.info("worker %s: clock offset %.3f ms (rtt %.3f ms)", self.id,
                         1e3 * best[1], 1e3 * best[0])  # fmt: skip
        put = self.inbox.put
        self._declared += [
            self.session.declare_subscriber(
                self.keys.placement, lambda s: put(PlacementIn(s.payload.to_bytes()))
            ),
            self.session.declare_subscriber(
                self.keys.stop, lambda s: put(StopIn(s.payload.to_bytes()))
            ),
            self.session.liveliness().declare_subscriber(
                self.keys.driver,
                lambda s: put(DriverSeen(s.kind == zenoh.SampleKind.PUT, time.time())),
                history=True,
            ),
            self.session.declare_queryable(self.keys.stats(self.id), lambda q: put(("stats", q))),
        ]
        for reply in self.session.get(self.keys.placement, timeout=5.0):
            if reply.ok is not None:
                put(PlacementIn(reply.ok.payload.to_bytes()))

    def _take(self, placement: Placement) -> None:
        """Build the actors this worker hosts under `placement`. Their I/O is declared anew
        only if it changed: a placement that moves nothing (the sessions' router failed
        over) keeps every subscriber and publisher and is taken in a few milliseconds."""
        assert self.core is not None
        self._flush()  # the old placement's batches, while its telemetry key is declared
        if self.batches is not None:  # buffers laid out for the old placement
            self.measured.kernel_cpu_s += self.batches.kernel_cpu
            self.batches.close()
        hosting = self.core.took(placement)
        constants = fetch_constants(
            self.session, self.keys, self.core.schema, self._constants, hosting.constants
        )
        self.batches = Batches(hosting, constants, self.core.window, time.time)
        self._tag = placement.tag
        self._phases = [f"fire:{g.kind.name}" for g in hosting.plan.groups]
        hosted = placement.hosted(self.id)
        io = (hosting.wiring.channels, tuple(hosting.outputs), hosted)
        if io != self._io:
            self._declare(placement, hosting)
            self._io = io
        self._observed(self.observed)
        self._layout = layout(self.id, placement.version, hosting, self.batches.groups)
        self.session.put(self.keys.telemetry(self.id, "layout"), self._layout)
        self._kernels.join()  # ready means ready to compute: the first batch waits for nothing
        ready = Ready(placement.version, os.getpid(), len(hosted))
        self.session.put(
            self.keys.ready(self.id), msgspec.json.encode(ready), congestion_control=BLOCK
        )
        log.info(
            "worker %s hosts %d actors (placement %d)", self.id, ready.actors, placement.version
        )

    def _declare(self, placement: Placement, hosting: Hosting) -> None:
        """Subscribers of the hosting's channels, publishers of its links and of its nodes'
        public keys (each watching whether anything reads it), its telemetry keys. The old
        ones are retired: undeclared once the lock is free (a callback waiting for the lock
        must not be waited for while it is held)."""
        self._retired += self._data
        self._data = []
        self.observed = set()
        for channel in hosting.wiring.channels:
            key = self.keys.channel(channel, self.id)
            self._data.append(self.bus.subscribe(key, self._frame_callback(channel)))
        self.links = {
            dst: self.bus.publisher(self.keys.link(self.id, dst)) for dst in hosting.outputs
        }
        self._data += list(self.links.values())
        self.node_pubs = {}
        put = self.inbox.put
        for node_id in placement.hosted(self.id):
            pub = self.session.declare_publisher(self.keys.node(node_id), congestion_control=BLOCK)
            watch = (lambda i: lambda status: put(("observe", (i, status.matching))))(node_id)
            # in Zenoh's thread: one Python thread per listener would be hundreds per worker
            listener = pub.declare_matching_listener(zenoh.handlers.Callback(watch, indirect=False))
            self.node_pubs[node_id] = pub
            self._data += [listener, pub]
        layout_key = self.keys.telemetry(self.id, "layout")
        self._data.append(self.session.declare_queryable(layout_key, lambda q: put(("layout", q))))
        self.measured.publisher = self.session.declare_publisher(self.keys.telemetry(self.id))
        self._data.append(self.measured.publisher)

    def _observed(self, observed: set[NodeId]) -> None:
        """The hosted nodes something subscribes to: kept by the batches, published per group."""
        assert self.batches is not None
        self.observed = observed
        self.batches.kept = frozenset(observed)
        self._watched = {
            g: [i for i in info.ids if i in observed]
            for g, info in enumerate(self.batches.groups)
            if observed.intersection(info.ids)
        }

    def _frame_callback(self, channel: Channel) -> Callable[[Message], None]:
        """Where a frame arrives (Zenoh's thread): the core's admission judges it, and the
        event it makes is queued with the placement it arrived under (a malformed frame is
        only noted: a flood of them waits in no queue). The admission is the current
        placement's, read per frame: a placement that moves nothing keeps the subscriber."""
        assert self.core is not None and self.core.admission is not None
        core, put = self.core, self.inbox.put

        def on_message(message: Message) -> None:
            admission = core.admission
            assert admission is not None
            judged = admission.judge(channel, message.payload, message.tag, time.time())
            if isinstance(judged, tuple):
                with self._turn:
                    if not self.stopping.is_set():
                        self._execute(core.handle(judged[0]), judged)
                        self._keep_time(judged[0].now)
            elif judged is not None:
                put(judged)

        return on_message

    # --- the loop -----------------------------------------------------------------------
    def serve(self) -> None:
        """Process control messages and keep the time (frames are handled as they arrive)
        until the run's stop signal, or its driver gone for good."""
        assert self.core is not None
        while not self.stopping.is_set():
            try:
                item = self.inbox.get(timeout=TIMER_EVERY_S)
            except queue.Empty:
                item = None
            with self._turn:
                if item is not None:
                    self._handle(item)
                self._keep_time(time.time())
            self._undeclare_retired()
        with self._turn:
            self._flush()

    def _keep_time(self, now: float) -> None:
        """What is due by `now`: the telemetry's flush, the core's timers (grace, expiry).
        Asked after every frame too: a stream that keeps the lock busy delays neither."""
        assert self.core is not None
        if now - self._flushed > FLUSH_EVERY_S:
            self._flushed = now
            self._flush()
        if now - self._timed > TIMER_EVERY_S:
            self._timed = now
            self._execute(self.core.handle(Timer(now)), None)

    def _undeclare_retired(self) -> None:
        while self._retired:
            with contextlib.suppress(zenoh.ZError):
                self._retired.pop().undeclare()

    def _handle(self, item: WorkerEvent | tuple[str, Any]) -> None:
        assert self.core is not None
        if not isinstance(item, tuple):
            self._execute(self.core.handle(item), None)
            return
        what, data = item
        if what == "observe":
            self._observed(self.observed | {data[0]} if data[1] else self.observed - {data[0]})
        elif what == "layout":
            data.reply(self.keys.telemetry(self.id, "layout"), self._layout)
            data.drop()
        elif what == "stats":
            data.reply(self.keys.stats(self.id), json.dumps(self.stats()))
            data.drop()

    def _execute(
        self, todo: list[WorkerInstruction], frame: tuple[FrameIn, np.ndarray] | None
    ) -> None:
        """Carry out the core's instructions; `frame`: the arrival they answer, if any (its
        values go into the batch before anything fires)."""
        for ins in todo:
            if isinstance(ins, Advance):
                self._advance(ins)
            elif isinstance(ins, Store):
                assert self.batches is not None and frame is not None
                t0, e = time.perf_counter(), frame[0]
                self.batches.arrive(e.first, e.count, e.channel, frame[1], e.now)
                self.measured.spent("receive", t0)
                if self.record_events:
                    self.measured.events.append([e.first, "arrive", str(e.channel), e.now])
            elif isinstance(ins, Expire):
                log.warning("worker %s: batch %d expired, missing %s", self.id, ins.batch,
                            [str(c) for c in ins.missing])  # fmt: skip
                assert self.batches is not None
                self.batches.drop(ins.batch)
            elif isinstance(ins, Adopt):
                self._take(ins.placement)
            elif isinstance(ins, Rejected):
                self.rejections.record(ins.what, ins.key, ins.error, ins.control)
            elif isinstance(ins, Leave):
                if ins.reason != "the run stopped":
                    log.warning("worker %s: %s; leaving", self.id, ins.reason)
                self.stopping.set()

    def _advance(self, ins: Advance) -> None:
        """Fire what an arrival made ready, send the links it completed, release the batch
        if it is done."""
        batches = self.batches
        assert batches is not None
        first = ins.batch
        if ins.fires:
            batches.fire(first, ins.fires)
            self.measured.fired += len(ins.fires)
            if self._watched:
                self._publish_watched(first, ins.fires)
        for dst in ins.sends:
            self._send(first, dst)
        if ins.release:
            batches.release(first)

    def _publish_watched(self, first: int, groups: tuple[int, ...]) -> None:
        """The values of the observed nodes among `groups` on their own keys."""
        assert self.batches is not None
        for g in groups:
            for node_id in self._watched.get(g, ()):
                value = self.batches.node_value(first, node_id)
                self.node_pubs[node_id].put(encode(self.keys.run, first, value))
                self.measured.published += 1

    def _send(self, first: int, dst: Dest) -> None:
        assert self.batches is not None
        t0 = time.perf_counter()
        payload = encode(self.keys.run, first, self.batches.link(first, dst), ticks_last=True)
        t1 = time.perf_counter()
        now = self.batches.sent(first, dst)  # the moment the data is handed to Zenoh
        if self.record_events:
            self.measured.events.append([first, "send", str(dst), now])
        self.links[dst].put(payload, self._tag)
        measured = self.measured
        measured.add("pack", t1 - t0)
        measured.spent("put", t1)
        measured.sent += 1

    def _flush(self) -> None:
        """The times of the batches released since the last flush as spans and level
        windows (zendyn.actors.core.timing), and the counters, out on the telemetry keys."""
        if self.core is None or self.batches is None:
            return
        taken = self.batches.timings.take(self.clock_offset)
        self.measured.taken(taken, self._phases, self.record_events)
        self.measured.flush(self.session, self.keys, self.id, self.core.counts, self.telemetry)

    def stats(self) -> dict[str, Any]:
        """This worker's counters and timings (the answer on @stats/<worker>)."""
        assert self.core is not None
        self._flush()  # the batches released since the last flush count too
        b = self.batches
        return self.measured.stats(
            self.id, self.host, self.core, self.rejections, self.clock_offset,
            None if b is None or not self.record_events else b.groups,
            0.0 if b is None else b.kernel_cpu,
        )  # fmt: skip

    def close(self) -> None:
        self._undeclare_retired()
        for d in self._data + self._declared:
            with contextlib.suppress(zenoh.ZError):
                d.undeclare()
