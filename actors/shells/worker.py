"""A worker: one process that hosts actors of a run and fires them on Zenoh messages.

It announces itself with a liveliness token, fetches the run's description and the
constants it needs (queries, so it may start late), then turns what arrives into events for
its `WorkerCore` (zendyn.actors.core.worker_core), which decides, and carries out the
instructions that come back on its `DataPlane` (zendyn.actors.shells.data_plane): kernels,
coalesced link messages, a node's own key whenever something subscribes to it. A data
frame is handled where it arrives, in its subscriber's callback thread (a hop to another
thread cost as much CPU as the rest of the frame's handling); control messages are queued
for the main thread, which also keeps the time. One lock makes the two take turns. The
telemetry is swapped out under it and turned into spans outside it, on the main thread:
done in a frame's turn, its millisecond held up the frames behind it.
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
from collections import deque
from collections.abc import Callable
from typing import Any

import msgspec
import numpy as np
import zenoh
from zendyn.schema import NodeId
from zendyn.schema.compute.allocator import Frozen

from ..core.control import Ready, Rejections
from ..core.events import (
    Adopt,
    Announce,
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
from ..core.placement import Placement
from ..core.state import Advance, Channel, Expire
from ..core.timing import Released, Timings
from ..core.worker_core import WorkerCore
from ..data.bus import Message, ZenohBus
from ..data.keys import RunKeys, checked_worker_id, default_host, key_chunk
from .data_plane import DataPlane
from .fetch import clock_offset, fetch_constants, fetch_description
from .worker_telemetry import FLUSH_EVERY_S, WorkerTelemetry

__all__ = ["Worker"]

log = logging.getLogger("zendyn.worker")
TIMER_EVERY_S = 0.05  # how often the main thread hands the core the time (grace, expiry)
BLOCK = zenoh.CongestionControl.BLOCK
FLUSH = ("flush", None)  # an inbox item: telemetry swapped out, for the main thread to send
Swapped = tuple[Timings, list[Released], list[str]]  # the batches' timings, and the phases


class Worker:
    """The actors of one worker process for one run. `serve()` runs until the run stops."""

    def __init__(
        self, session: zenoh.Session, run: str, worker_id: str | None = None,
        record_events: bool = False, expire_after: float = 30.0, startup_timeout: float = 60.0,
        host: str | None = None, driver_grace: float = 10.0, transport: str = "",
        allow_extensions: tuple[str, ...] = (), bus: ZenohBus | None = None,
    ) -> None:  # fmt: skip
        self.session = session
        self.transport = transport  # how the session is connected, for the waiting line
        self.allow_extensions = allow_extensions  # modules beyond zendyn's a run may name
        self.keys = RunKeys(run)
        self.id = checked_worker_id(worker_id)
        self.host = key_chunk(host) if host else default_host()
        self.expire_after = expire_after
        self.startup_timeout = startup_timeout
        self.driver_grace = driver_grace  # seconds the driver may be gone (a router restart)
        self.inbox: queue.SimpleQueue[WorkerEvent | tuple[str, Any]] = queue.SimpleQueue()
        self.measured = WorkerTelemetry()
        self.rejections = Rejections(log, f"worker {self.id}")  # malformed messages
        self.stopping = threading.Event()
        self.core: WorkerCore | None = None
        self.plane = DataPlane(
            session, self.keys, self.id, self.measured, record_events, self.inbox.put,
            bus or ZenohBus(session),
        )  # fmt: skip
        self._constants: dict[NodeId, np.ndarray] = {}  # fetched once per run
        self.telemetry = True
        self.clock_offset = 0.0  # seconds to add to local times to get the driver's clock
        self._declared: list[Any] = []
        self._kernels = threading.Thread()  # loads the compiled kernels (`start`)
        self._turn = threading.Lock()  # held by whichever thread works on the core now
        self._flushed = self._timed = 0.0  # when the telemetry went out, the core was timed
        self._swapped: deque[Swapped] = deque()  # telemetry swapped out, not yet sent
        self._frozen = Frozen()  # the set-up out of the collector's full passes (`allocator`)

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
            gather=bool(info.get("gather", False)),
        )  # fmt: skip
        self.plane.record_events |= bool(info.get("record_events", False))
        self.telemetry = bool(info.get("telemetry", True))
        driver_host = str(info.get("host", socket.gethostname()))
        self.clock_offset = clock_offset(self.session, self.keys, driver_host, f"worker {self.id}")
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
        """Take up `placement`: its constants, the data plane laid out for it, then ready."""
        assert self.core is not None
        self._flush()  # the old placement's batches, while its telemetry key is declared
        hosting = self.core.took(placement)
        constants = fetch_constants(
            self.session, self.keys, self.core.schema, self._constants, hosting.constants
        )
        self.plane.take(
            placement, hosting, constants, self.core.window, self.core.batch, self._frame_callback
        )
        self._kernels.join()  # ready means ready to compute: the first batch waits for nothing
        self._frozen.freeze()  # the first placement's: a later one's may be garbage soon
        actors = self._ready(placement)
        log.info("worker %s hosts %d actors (placement %d)", self.id, actors, placement.version)

    def _ready(self, placement: Placement) -> int:
        """Tell the driver that `placement` is taken; the actors hosted."""
        ready = Ready(placement.version, os.getpid(), len(placement.hosted(self.id)))
        self.session.put(
            self.keys.ready(self.id), msgspec.json.encode(ready), congestion_control=BLOCK
        )
        return ready.actors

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
                with self.plane.bus.held(self._turn):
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
            if item is FLUSH:  # outside the lock: frames go on meanwhile
                self._send_swapped()
                item = None
            with self.plane.bus.held(self._turn):
                if item is not None:
                    self._handle(item)
                self._keep_time(time.time())
            self.plane.undeclare_retired()
        with self._turn:
            self._flush()

    def _keep_time(self, now: float) -> None:
        """What is due by `now`: the telemetry's flush, the node keys' readers, the core's
        timers (grace, expiry).
        Asked after every frame too: a stream that keeps the lock busy delays neither."""
        assert self.core is not None
        if now - self._flushed > FLUSH_EVERY_S:
            self._flushed = now
            swapped = self._swap()
            if swapped is not None:
                self._swapped.append(swapped)
                self.inbox.put(FLUSH)
        if now - self._timed > TIMER_EVERY_S:
            self._timed = now
            self.plane.watch_readers()
            self._execute(self.core.handle(Timer(now)), None)

    def _handle(self, item: WorkerEvent | tuple[str, Any]) -> None:
        assert self.core is not None
        if not isinstance(item, tuple):
            self._execute(self.core.handle(item), None)
            return
        what, data = item
        if what == "layout":
            data.reply(self.keys.telemetry(self.id, "layout"), self.plane.layout)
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
                self.plane.advance(ins)
            elif isinstance(ins, Store):
                assert frame is not None
                self.plane.store(*frame)
            elif isinstance(ins, Expire):
                log.warning("worker %s: batch %d expired, missing %s", self.id, ins.batch,
                            [str(c) for c in ins.missing])  # fmt: skip
                assert self.plane.batches is not None
                self.plane.batches.drop(ins.batch)
            elif isinstance(ins, Adopt):
                self._take(ins.placement)
            elif isinstance(ins, Announce):
                self._ready(ins.placement)
            elif isinstance(ins, Rejected):
                self.rejections.record(ins.what, ins.key, ins.error, ins.control)
            elif isinstance(ins, Leave):
                if ins.reason != "the run stopped":
                    log.warning("worker %s: %s; leaving", self.id, ins.reason)
                self.stopping.set()

    def _flush(self) -> None:
        """The times of the batches released since the last flush as spans and level
        windows (zendyn.actors.core.timing), and the counters, out on the telemetry keys
        now (the main thread, under the lock: what was swapped out before goes first)."""
        self._send_swapped()
        swapped = self._swap()
        if swapped is not None:
            self._send(swapped)

    def _swap(self) -> Swapped | None:
        """The batches released since the last swap, with their phases (under the lock)."""
        batches = self.plane.batches
        if self.core is None or batches is None:
            return None
        return batches.timings, batches.timings.swap(), self.plane.phases

    def _send_swapped(self) -> None:
        """Send what was swapped out, in order (the main thread only)."""
        while self._swapped:
            self._send(self._swapped.popleft())

    def _send(self, swapped: Swapped) -> None:
        """Swapped-out batches accounted for and their spans and counters out (no core
        state is changed: the lock need not be held)."""
        assert self.core is not None
        timings, released, phases = swapped
        m, events = self.measured, self.plane.record_events
        m.take(timings, released, phases, self.clock_offset, self.telemetry, events)
        m.flush(self.session, self.keys, self.id, self.core.counts, self.telemetry)

    def stats(self) -> dict[str, Any]:
        """This worker's counters and timings (the answer on @stats/<worker>)."""
        assert self.core is not None
        self._flush()  # the batches released since the last flush count too
        b = self.plane.batches
        return self.measured.stats(
            self.id, self.host, self.core, self.rejections, self.clock_offset,
            None if b is None or not self.plane.record_events else b.groups,
            0.0 if b is None else b.kernel_cpu,
        )  # fmt: skip

    def close(self) -> None:
        self._frozen.thaw()
        self.plane.close()
        for d in self._declared:
            with contextlib.suppress(zenoh.ZError):
                d.undeclare()
