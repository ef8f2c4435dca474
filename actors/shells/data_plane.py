"""A worker's data plane under its current placement: the subscribers of the channels it
reads, the publishers of its links and of its hosted nodes' own keys, and the batches
(buffers and kernels) in between. The `Worker` (zendyn.actors.shells.worker) decides, in
turn with its core, what is stored, fired and sent; this carries it out on Zenoh.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import zenoh
from zendyn.schema import NodeId

from ..core.batches import Batches
from ..core.events import FrameIn
from ..core.hosting import SINK, Hosting
from ..core.placement import Placement
from ..core.state import Advance, Channel, Dest
from ..data.bus import Link, Message, ZenohBus
from ..data.keys import RunKeys
from ..data.wire import encode
from .worker_telemetry import WorkerTelemetry, layout

__all__ = ["DataPlane", "OnFrame"]

BLOCK = zenoh.CongestionControl.BLOCK
OnFrame = Callable[[Channel], Callable[[Message], None]]  # a channel's subscriber callback


class DataPlane:
    """The I/O and batches of one worker; `take` lays them out for each placement."""

    def __init__(
        self, session: zenoh.Session, keys: RunKeys, worker_id: str,
        measured: WorkerTelemetry, record_events: bool, put: Callable[[Any], None],
        bus: ZenohBus,
    ) -> None:  # fmt: skip
        self.session, self.bus, self.keys, self.id = session, bus, keys, worker_id
        self.measured, self.record_events = measured, record_events
        self._put = put  # to the worker's queue: layout queries
        self.batches: Batches | None = None
        self.tag = b"0"  # the placement version, attached to every link message
        self.phases: list[str] = []  # per group of the placement, its busy_s key
        self.layout = b""  # the placement's telemetry layout (worker_telemetry.layout)
        self.links: dict[Dest, Link] = {}
        self.node_pubs: dict[NodeId, Any] = {}
        self.observed: set[NodeId] = set()  # hosted nodes something subscribes to
        self._watched: dict[int, list[NodeId]] = {}  # group -> its observed nodes
        self._data: list[Any] = []  # declarations of the current placement
        self._readers: list[tuple[NodeId, Any]] = []  # hosted node -> its matching listener
        self._io: tuple[Any, ...] = ()  # what they were declared for
        self._retired: list[Any] = []  # declarations replaced, undeclared outside the lock

    def take(
        self, placement: Placement, hosting: Hosting, constants: dict[NodeId, np.ndarray],
        window: int, batch: int, on_frame: OnFrame,
    ) -> None:  # fmt: skip
        """Lay the batches out for `placement`, a buffer of `batch` ticks ready for the
        first (`Batches.warm`). Its I/O is declared anew only if it changed:
        a placement that moves nothing (the sessions' router failed over) keeps every
        subscriber and publisher and is taken in a few milliseconds."""
        if self.batches is not None:  # buffers laid out for the old placement
            self.measured.kernel_cpu_s += self.batches.kernel_cpu
            self.batches.close()
        self.batches = Batches(hosting, constants, window, time.time)
        self.batches.warm(batch)
        self.tag = placement.tag
        self.phases = [f"fire:{g.kind.name}" for g in hosting.plan.groups]
        io = (hosting.wiring.channels, tuple(hosting.outputs), placement.hosted(self.id))
        if io != self._io:
            self._declare(placement, hosting, on_frame)
            self._io = io
        self.observe(self.observed)
        self.layout = layout(self.id, placement.version, hosting, self.batches.groups)
        self.session.put(self.keys.telemetry(self.id, "layout"), self.layout)

    def _declare(self, placement: Placement, hosting: Hosting, on_frame: OnFrame) -> None:
        """Subscribers of the hosting's channels, publishers of its links and of its nodes'
        public keys (each watching whether anything reads it), its telemetry keys. The old
        ones are retired: undeclared once the worker's lock is free (a callback waiting for
        the lock must not be waited for while it is held)."""
        self._retired += self._data
        self._data = []
        self.observed = set()
        for channel in hosting.wiring.channels:
            key = self.keys.channel(channel, self.id)
            self._data.append(self.bus.subscribe(key, on_frame(channel)))
        self.links = {  # a driver lives long: its results are copied, never shared
            dst: self.bus.publisher(self.keys.link(self.id, dst), shared=dst.receiver != SINK)
            for dst in hosting.outputs
        }
        self._data += list(self.links.values())
        self.node_pubs, self._readers = {}, []
        for node_id in placement.hosted(self.id):
            pub = self.session.declare_publisher(self.keys.node(node_id), congestion_control=BLOCK)
            # a channel read by `watch_readers`: a callback would be a Python thread per
            # listener (hundreds a worker), or Python in Zenoh's own threads, which aborts
            # the process if it runs during finalization (docs/runtime.md)
            listener = pub.declare_matching_listener(zenoh.handlers.RingChannel(1))
            self.node_pubs[node_id] = pub
            self._readers.append((node_id, listener))
            self._data += [listener, pub]
        put = self._put
        layout_key = self.keys.telemetry(self.id, "layout")
        self._data.append(self.session.declare_queryable(layout_key, lambda q: put(("layout", q))))
        self.measured.publisher = self.session.declare_publisher(self.keys.telemetry(self.id))
        self._data.append(self.measured.publisher)

    def watch_readers(self) -> None:
        """Follow what the hosted nodes' matching listeners tell since last asked: a node
        is observed while something subscribes to its key (the newest status counts)."""
        observed = set(self.observed)
        for node_id, listener in self._readers:
            status = listener.try_recv()
            if status is not None:
                (observed.add if status.matching else observed.discard)(node_id)
        if observed != self.observed:
            self.observe(observed)

    def observe(self, observed: set[NodeId]) -> None:
        """The hosted nodes something subscribes to: kept by the batches, published per group."""
        assert self.batches is not None
        self.observed = observed
        self.batches.kept = frozenset(observed)
        self._watched = {
            g: [i for i in info.ids if i in observed]
            for g, info in enumerate(self.batches.groups)
            if observed.intersection(info.ids)
        }

    # --- a frame's way through ----------------------------------------------------------
    def store(self, e: FrameIn, values: np.ndarray) -> None:
        """An arrived frame's values into its batch (before anything fires)."""
        assert self.batches is not None
        t0 = time.perf_counter()
        self.batches.arrive(e.first, e.count, e.channel, values, e.now)
        self.measured.spent("receive", t0)
        if self.record_events:
            self.measured.events.append([e.first, "arrive", str(e.channel), e.now])

    def advance(self, ins: Advance) -> None:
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
        self.links[dst].put(payload, self.tag)
        measured = self.measured
        measured.add("pack", t1 - t0)
        measured.spent("put", t1)
        measured.sent += 1

    # --- the end ------------------------------------------------------------------------
    def undeclare_retired(self) -> None:
        while self._retired:
            with contextlib.suppress(zenoh.ZError):
                self._retired.pop().undeclare()

    def close(self) -> None:
        self.undeclare_retired()
        for d in self._data:
            with contextlib.suppress(zenoh.ZError):
                d.undeclare()
