"""A worker: one process that hosts actors of a run and fires them on Zenoh messages.

It announces itself with a liveliness token, fetches the run's description and the
constants it needs (queries, so it may start late), takes the actors the placement gives
it, then turns every message into instructions from its `WorkerState` and executes them:
kernels, coalesced link messages, and a node's own key whenever something subscribes to it.
Zenoh callbacks only enqueue; one thread does all the work, in arrival order.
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
from dataclasses import dataclass, field
from typing import Any

import msgspec
import numpy as np
import zenoh
from zendyn.schema import MalformedPayloadError, NodeId, RunError, Schema, ZendynError
from zendyn.schema.allocator import release_free_memory
from zendyn.schema.kernels import compile_kernels

from .control import Counters, Layout, Ready, Rejections
from .description import refusal, refused_extensions, schema_from_description
from .hosting import SINK, SOURCE, Hosting, host, pack, unpack
from .keys import RunKeys, key_chunk
from .levels import widen
from .placement import Placement
from .state import Channel, Dest, Duplicate, Expire, Fire, Instruction, Release, Send, WorkerState
from .waiting import Waiting
from .wire import Frame, check_batch, decode, encode

__all__ = ["Worker", "checked_worker_id", "default_host", "default_worker_id"]

CONSTANTS_PATIENCE_S = 20.0  # how long a worker asks for a run's constants (see below)
log = logging.getLogger("zendyn.worker")
BLOCK = zenoh.CongestionControl.BLOCK


def default_host() -> str:
    """This machine's host name, fit for a key expression."""
    return key_chunk(socket.gethostname())


def default_worker_id() -> str:
    """`<host>-<pid>`, with the characters a key expression cannot hold replaced."""
    return f"{default_host()}-{os.getpid()}"


def checked_worker_id(worker_id: str | None) -> str:
    """A worker's id: the given one as a key chunk, else a fresh one; the names of the
    driver's own links are refused."""
    chosen = key_chunk(worker_id) if worker_id else default_worker_id()
    if chosen in (SOURCE, SINK):
        msg = f"worker id {chosen!r} is reserved (the driver's links); choose another"
        raise RunError(msg)
    return chosen


@dataclass
class _Counters:
    frames: int = 0
    malformed: int = 0
    duplicates: int = 0
    expired: int = 0
    fired: int = 0
    sent: int = 0
    published: int = 0
    stale: int = 0  # frames of an older placement (queued before it changed, or a late peer)
    busy: dict[str, float] = field(default_factory=dict)  # seconds per phase (wall)
    # per batch and emerged depth, (avail, end): the summary's level latencies, from the
    # most recent batches only, so a long run's memory stays flat
    levels: deque[list[Any]] = field(default_factory=lambda: deque(maxlen=2048))
    events: deque[list[Any]] = field(default_factory=lambda: deque(maxlen=200_000))


@dataclass
class _Batch:
    count: int
    values: dict[str, np.ndarray]
    arrivals: dict[Channel, float] = field(default_factory=dict)
    ends: dict[int, float] = field(default_factory=dict)
    avails: dict[int, float] = field(default_factory=dict)
    starts: dict[int, float] = field(default_factory=dict)
    sends: dict[Dest, float] = field(default_factory=dict)  # link -> handed to Zenoh


class Worker:
    """The actors of one worker process for one run. `serve()` runs until the run stops."""

    def __init__(
        self,
        session: zenoh.Session,
        run: str,
        worker_id: str | None = None,
        record_events: bool = False,
        expire_after: float = 30.0,
        startup_timeout: float = 60.0,
        host: str | None = None,
        driver_grace: float = 10.0,
        transport: str = "",
        allow_extensions: tuple[str, ...] = (),
    ) -> None:
        self.session = session
        self.transport = transport  # how the session is connected, for the waiting line
        self.allow_extensions = allow_extensions  # modules beyond zendyn's a run may name
        self.keys = RunKeys(run)
        self.id = checked_worker_id(worker_id)
        self.host = key_chunk(host) if host else default_host()
        self.record_events = record_events
        self.expire_after = expire_after
        self.startup_timeout = startup_timeout
        self.driver_grace = driver_grace  # seconds the driver may be gone (a router restart)
        self._driver_lost: float | None = None
        self._tag = b"0"  # the placement version, attached to every link message
        self.inbox: queue.SimpleQueue[tuple[Any, ...]] = queue.SimpleQueue()
        self.counters = _Counters()
        self.rejections = Rejections(log, f"worker {self.id}")  # malformed control messages
        self.stopping = threading.Event()
        self.schema: Schema | None = None
        self.batch = 1
        self.window = 8
        self.sources = "link"  # how the sources come: the driver's link or their keys
        self._constants: dict[NodeId, np.ndarray] = {}  # fetched once per run (see below)
        self._lane = 0  # this worker's lane, and which lane computes a batch (see Placement)
        self._lane_for: Callable[[int], int] = lambda _batch: 0
        self.hosting: Hosting | None = None
        self.state: WorkerState | None = None
        self.batches: dict[int, _Batch] = {}
        self.pool: dict[int, list[dict[str, np.ndarray]]] = {}
        self.observed: set[NodeId] = set()
        self.telemetry = True
        self.clock_offset = 0.0  # seconds to add to local times to get the driver's clock
        self.clock_rtt = 0.0
        self.spans: list[list[float]] = []  # (first tick, ticks, group, avail, start, end)
        self._last_flush = time.monotonic()
        self._declared: list[Any] = []
        self._data: list[Any] = []  # declarations of the current placement
        self._group_info: list[tuple[list[Channel], list[int], list[NodeId]]] = []
        self._group_depths: list[tuple[int, ...]] = []  # emerged depths in each group
        self._watched: dict[int, list[NodeId]] = {}  # group -> its observed nodes

    # --- set-up -------------------------------------------------------------------------
    def start(self) -> None:
        """Announce (host first, so a driver that sees the worker knows its host), fetch the
        run, and listen for placements and the stop signal. The compiled kernels load from
        numba's cache meanwhile, in a thread (their first use waits for it)."""
        threading.Thread(target=compile_kernels, daemon=True).start()
        tokens = self.session.liveliness()
        self._declared.append(tokens.declare_token(self.keys.host(self.host, self.id)))
        self._declared.append(tokens.declare_token(self.keys.worker(self.id)))
        self.schema, info = self._fetch_description()
        self.batch = int(info.get("batch", 1))
        self.window = int(info.get("window", 8))
        self.sources = str(info.get("sources", self.sources))
        self.expire_after = float(info.get("expire_after_s", self.expire_after))
        self.record_events = self.record_events or bool(info.get("record_events", False))
        self.telemetry = bool(info.get("telemetry", True))
        if info.get("host", socket.gethostname()) != socket.gethostname():
            self._measure_clock()
        put = self.inbox.put
        self._declared += [
            self.session.declare_subscriber(
                self.keys.placement, lambda s: put(("placement", s.payload.to_bytes()))
            ),
            self.session.declare_subscriber(
                self.keys.stop, lambda s: put(("stop", s.payload.to_bytes()))
            ),
            self.session.liveliness().declare_subscriber(
                self.keys.driver, lambda s: put(("driver", s.kind)), history=True
            ),
            self.session.declare_queryable(self.keys.stats(self.id), lambda q: put(("stats", q))),
        ]
        for reply in self.session.get(self.keys.placement, timeout=5.0):
            if reply.ok is not None:
                put(("placement", reply.ok.payload.to_bytes()))

    def _fetch_description(self) -> tuple[Schema, dict[str, Any]]:
        deadline = time.monotonic() + self.startup_timeout
        waiting = Waiting(
            log, f"worker {self.id}", f"run {self.keys.run}",
            self.transport or "transport not described",
            f"check that `zendyn run --run {self.keys.run}` is up and that both connect to the"
            " same router (or this worker to the driver's endpoint)",
        )  # fmt: skip
        seen = f"no answer on {self.keys.description} yet"
        while time.monotonic() < deadline and not self.stopping.is_set():
            for reply in self.session.get(self.keys.description, timeout=2.0):
                if reply.ok is not None:
                    try:
                        info = json.loads(reply.ok.payload.to_bytes())
                        refused = refused_extensions(info, self.allow_extensions)
                        schema = None if refused else schema_from_description(info)
                    except (ZendynError, ValueError, KeyError, TypeError, AttributeError) as exc:
                        # not the run's description: a broken or forged answer; the next
                        # answer, or the next query, may be the run's
                        self.rejections.count("description", str(reply.ok.key_expr), exc)
                        continue
                    if schema is None:
                        raise RunError(refusal(self.keys.run, refused))
                    return schema, info
            waiting.poll(lambda: seen)
            time.sleep(0.2)
        limit = self.startup_timeout
        msg = (
            f"run {self.keys.run!r}: no description on {self.keys.description} within {limit:.0f} s"
        )
        if self.transport:
            msg += f" ({self.transport})"
        raise RunError(msg)

    def _measure_clock(self) -> None:
        """The driver's clock minus ours, NTP style: the reply against the midpoint of the
        fastest of five round trips. On the driver's own host the clocks are one, and the
        offset stays zero (measuring it would only add noise)."""
        best: tuple[float, float] | None = None
        for _ in range(5):
            t0 = time.time()
            for reply in self.session.get(self.keys.clock, timeout=2.0):
                if reply.ok is not None:
                    t1 = time.time()
                    offset = float(reply.ok.payload.to_bytes()) - (t0 + t1) / 2
                    if best is None or t1 - t0 < best[0]:
                        best = (t1 - t0, offset)
        if best is not None:
            self.clock_rtt, self.clock_offset = best
            log.info(
                "worker %s: clock offset %.3f ms (rtt %.3f ms)",
                self.id,
                1e3 * best[1],
                1e3 * best[0],
            )

    def _fetch_constants(
        self, ids: tuple[NodeId, ...], patience: float = CONSTANTS_PATIENCE_S
    ) -> dict[NodeId, np.ndarray]:
        """The constants `ids` from the run's queryables; a run's constants never change, so
        each is fetched once (a re-placement needs no query). Asked again, with a growing
        pause, for `patience` seconds: just after the network changed (a peer lost, a link
        healed) a query may find no route to the run's queryable and end at once with no
        reply (eclipse-zenoh/zenoh#2516); a worker that gave up then left its run for good."""
        assert self.schema is not None
        known = self._constants
        deadline, pause = time.monotonic() + patience, 0.1
        while want := [i for i in ids if i not in known]:
            self._query_constants(want)
            if all(i in known for i in want) or time.monotonic() > deadline:
                break
            time.sleep(pause)
            pause = min(2 * pause, 2.0)
        missing = [str(i) for i in ids if i not in known]
        if missing:
            msg = f"constants not served by the run: {missing}"
            raise RunError(msg)
        return {i: known[i] for i in ids}

    def _query_constants(self, want: list[NodeId]) -> None:
        """Ask the run's queryables once for the constants `want` (one query per kind)."""
        assert self.schema is not None
        known = self._constants
        for kind in sorted({i.kind for i in want}):
            indexed = any(i.index for i in want if i.kind == kind)
            for reply in self.session.get(self.keys.nodes(kind, indexed), timeout=5.0):
                if reply.ok is None:
                    continue
                node_id = self.keys.parse(str(reply.ok.key_expr)).node
                shape = self.schema.node(node_id).shape
                payload = reply.ok.payload.to_bytes()
                known[node_id] = decode(payload, self.keys.run, shape).values[0].copy()

    def _take(self, placement: Placement) -> None:
        """Build the actors this worker hosts under `placement` and declare their I/O."""
        assert self.schema is not None
        for d in self._data:
            d.undeclare()
        self._data.clear()
        self.batches.clear()
        if self.pool:  # buffers laid out for the old placement
            self.pool.clear()
            release_free_memory()
        self.pool.clear()
        self.observed.clear()
        self._lane, lane = placement.lane(self.id)  # with lanes: this worker's batches only
        self._lane_for = placement.lane_for
        hosting = host(self.schema, lane, self.id, self.sources)
        constants = self._fetch_constants(hosting.constants)
        self.constant_values = hosting.plan.constant_arrays(constants)
        self._group_info = self._groups(hosting)
        self._group_depths = [
            tuple(sorted({self.schema.node(i).depth for i in ids}))
            for _, _, ids in self._group_info
        ]
        self._watched = {}
        producer = {i: g for g, (_, _, ids) in enumerate(self._group_info) for i in ids}
        link_ids = hosting.links
        self._group_links = [
            sorted(
                (d for d, ids in link_ids.items() if any(producer[i] == g for i in ids)), key=str
            )
            for g in range(len(self._group_info))
        ]
        self.hosting, self.state = hosting, WorkerState(hosting.wiring, self.expire_after)
        self._tag = str(placement.version).encode()
        put = self.inbox.put
        for channel in hosting.wiring.channels:
            cb = self._frame_callback(channel, placement.version)
            key = self.keys.channel(channel, self.id)
            self._data.append(self.session.declare_subscriber(key, cb))
        self.links = {
            dst: self.session.declare_publisher(
                self.keys.link(self.id, dst), congestion_control=BLOCK
            )
            for dst in hosting.outputs
        }
        self._data += list(self.links.values())
        self.node_pubs = {}
        for node_id in placement.hosted(self.id):
            pub = self.session.declare_publisher(self.keys.node(node_id), congestion_control=BLOCK)
            listener = pub.declare_matching_listener(
                (lambda i: lambda status: put(("observe", i, status.matching)))(node_id)
            )
            self.node_pubs[node_id] = pub
            self._data += [listener, pub]
        self._layout = msgspec.json.encode(
            Layout(
                worker=self.id,
                version=placement.version,
                groups=[[str(i) for i in ids] for _, _, ids in self._group_info],
                kinds=[g.kind.name for g in hosting.plan.groups],
                depths=[list(d) for d in self._group_depths],
                deps=[deps for _, deps, _ in self._group_info],
                channels=[[str(c) for c in chans] for chans, _, _ in self._group_info],
            )
        )
        layout_key = self.keys.telemetry(self.id, "layout")
        self._data.append(self.session.declare_queryable(layout_key, lambda q: put(("layout", q))))
        self.session.put(layout_key, self._layout)
        self._spans_pub = self.session.declare_publisher(self.keys.telemetry(self.id))
        self._data.append(self._spans_pub)
        ready = Ready(placement.version, os.getpid(), len(placement.hosted(self.id)))
        self.session.put(
            self.keys.ready(self.id), msgspec.json.encode(ready), congestion_control=BLOCK
        )
        log.info(
            "worker %s hosts %d actors (placement %d)", self.id, ready.actors, placement.version
        )

    def _frame_callback(self, channel: Channel, version: int) -> Callable[[zenoh.Sample], None]:
        """Decode a frame where it arrives, and queue it with the placement version it was
        received under and the version tag its sender attached (links only), so frames of
        an older placement are dropped; a frame tagged with another placement is counted
        stale before any decoding (laid out for that placement, it would not fit this
        one's; a chaos soak saw one from a sender that took the next placement first);
        with lanes, source frames of other lanes' batches are dropped here. A malformed
        frame is not queued, only noted: a flood of them waits in no queue."""
        assert self.hosting is not None
        put = self.inbox.put
        lane, lane_for, batch, run = self._lane, self._lane_for, self.batch, self.keys.run
        fields = self.hosting.inputs[channel]
        expect = fields[0].shape if channel.key else (sum(f.width for f in fields),)
        on_grid = self.sources == "link"  # the driver makes the batches
        mine = str(version).encode()

        def on_sample(sample: zenoh.Sample) -> None:
            tag = None if sample.attachment is None else sample.attachment.to_bytes()
            if tag not in (None, mine):  # another placement's frame, in that one's layout
                put(("stale",))  # (a sender that took the next placement first): not decoded
                return
            try:
                frame = decode(sample.payload.to_bytes(), run, expect)
                if on_grid:
                    check_batch(frame, batch)
            except MalformedPayloadError as exc:  # its traceback would keep the payload alive
                put(("malformed", channel, exc.with_traceback(None)))
                return
            if channel.key and lane_for(frame.first // batch) != lane:
                return  # a source frame of a batch another lane computes: not even queued
            put(("frame", channel, frame, time.time(), version))

        return on_sample

    def _groups(self, hosting: Hosting) -> list[tuple[list[Channel], list[int], list[NodeId]]]:
        """Per group: the channels and earlier groups it waits for, and its node ids."""
        wiring, plan = hosting.wiring, hosting.plan
        producer = {i: g for g, group in enumerate(plan.groups) for i in group.ids}
        info = []
        for g, group in enumerate(plan.groups):
            chans = [c for at, c in enumerate(wiring.channels) if wiring.group_needs[g] >> at & 1]
            deps = sorted(
                {
                    producer[s]
                    for i in group.ids
                    for s in plan.schema.node(i).input_ids()
                    if s in producer
                }
                - {g}
            )
            info.append((chans, deps, list(group.ids)))
        return info

    # --- the loop -----------------------------------------------------------------------
    def serve(self) -> None:
        """Process messages until the run's stop signal."""
        last_expiry = time.monotonic()
        while not self.stopping.is_set():
            try:
                item = self.inbox.get(timeout=0.25)
            except queue.Empty:
                item = None
            if item is not None:
                self._handle(item)
            if self.spans and time.monotonic() - self._last_flush > 0.1:
                self._flush_spans()
            lost = self._driver_lost
            if lost is not None and time.monotonic() - lost > self.driver_grace:
                log.warning("worker %s: the run's driver is gone; leaving", self.id)
                break
            if time.monotonic() - last_expiry > 0.5 and self.state is not None:
                last_expiry = time.monotonic()
                self._execute(self.state.expire(time.time()))
        if self.spans:
            self._flush_spans()

    def _handle(self, item: tuple[Any, ...]) -> None:
        what = item[0]
        if what == "frame":
            assert self.hosting is not None
            if item[4] != self.hosting.version:  # queued under an older placement
                self.counters.stale += 1
                return
            self._on_frame(item[1], item[2], item[3])
        elif what == "stale":
            self.counters.stale += 1
        elif what == "malformed":
            self._malformed(item[1], item[2])
        elif what == "placement":
            assert self.schema is not None
            try:
                placement = Placement.from_json(item[1])
                placement.check(self.schema)
            except MalformedPayloadError as exc:
                self.rejections.count("placement", self.keys.placement, exc)
                return
            if self.hosting is None or placement.version > self.hosting.version:
                self._take(placement)
        elif what == "observe":
            (self.observed.add if item[2] else self.observed.discard)(item[1])
            self._watched = {
                g: [i for i in ids if i in self.observed]
                for g, (_, _, ids) in enumerate(self._group_info)
                if self.observed.intersection(ids)
            }
        elif what == "layout":
            item[1].reply(self.keys.telemetry(self.id, "layout"), self._layout)
            item[1].drop()
        elif what == "stats":
            item[1].reply(self.keys.stats(self.id), json.dumps(self.stats()))
            item[1].drop()
        elif what == "stop":  # the driver's says which run it stops
            if item[1] == self.keys.run.encode():
                self.stopping.set()
            else:
                self.rejections.count("stop", self.keys.stop, ValueError(f"{item[1][:40]!r}"))
        elif what == "driver":
            gone = item[1] == zenoh.SampleKind.DELETE
            self._driver_lost = time.monotonic() if gone else None

    def _malformed(self, channel: Channel, error: Exception) -> None:
        self.counters.frames += 1
        self.counters.malformed += 1
        self.rejections.warn("payload", str(channel), error)

    def _on_frame(self, channel: Channel, frame: Frame, now: float) -> None:
        """A decoded frame (see `_frame_callback`), checked against the open batches."""
        assert self.hosting is not None and self.state is not None
        t0 = time.perf_counter()
        known = self.batches.get(frame.first)
        if known is not None and known.count != frame.count:
            msg = f"{frame.count} ticks for batch {frame.first}, which has {known.count}"
            self._malformed(channel, MalformedPayloadError(msg))
            return
        if known is None and len(self.batches) >= self.open_limit:
            msg = f"batch {frame.first} beyond the {self.open_limit} this worker keeps open"
            self._malformed(channel, MalformedPayloadError(msg))
            return
        self.counters.frames += 1
        todo = self.state.arrived(frame.first, channel, now)
        if todo and isinstance(todo[0], Duplicate):
            self.counters.duplicates += 1
            return
        batch = self._batch(frame.first, frame.count)
        batch.arrivals[channel] = now
        if self.record_events:
            self.counters.events.append([frame.first, "arrive", str(channel), now])
        unpack(batch.values, self.hosting.inputs[channel], frame.values)
        self._spent("receive", t0)
        self._execute(todo)

    def _spent(self, phase: str, since: float) -> None:
        busy = self.counters.busy
        busy[phase] = busy.get(phase, 0.0) + time.perf_counter() - since

    def _batch(self, first: int, count: int) -> _Batch:
        if first not in self.batches:
            assert self.hosting is not None
            free = self.pool.get(count)
            plan = self.hosting.plan
            values = free.pop() if free else plan.fill(plan.allocate(count), self.constant_values)
            self.batches[first] = _Batch(count, values)
        return self.batches[first]

    def _execute(self, todo: list[Instruction]) -> None:
        assert self.hosting is not None
        for ins in todo:
            if isinstance(ins, Fire):
                self._fire(ins.batch, ins.group)
            elif isinstance(ins, Send):
                t0 = time.perf_counter()
                b = self.batches[ins.batch]
                data = pack(b.values, self.hosting.outputs[ins.dst], b.count)
                payload = encode(self.keys.run, ins.batch, data, ticks_last=True)
                self._spent("pack", t0)
                b.sends[ins.dst] = now = time.time()  # the moment the data is handed to Zenoh
                if self.record_events:
                    self.counters.events.append([ins.batch, "send", str(ins.dst), now])
                t0 = time.perf_counter()
                self.links[ins.dst].put(payload, attachment=self._tag)
                self._spent("put", t0)
                self.counters.sent += 1
            elif isinstance(ins, Release):
                self._release(ins.batch)
            elif isinstance(ins, Expire):
                self.counters.expired += 1
                log.warning(
                    "worker %s: batch %d expired, missing %s", self.id, ins.batch, ins.missing
                )
                self._drop(ins.batch)

    def _fire(self, first: int, g: int) -> None:
        assert self.hosting is not None
        b = self.batches[first]
        chans, deps, _ = self._group_info[g]
        avail = max([b.arrivals[c] for c in chans] + [b.ends[d] for d in deps], default=0.0)
        start, t0 = time.time(), time.perf_counter()
        group = self.hosting.plan.groups[g]
        group.run(b.values)
        end = time.time()
        self._spent(f"fire:{group.kind.name}", t0)
        b.ends[g], b.avails[g] = end, avail
        self.counters.fired += 1
        b.starts[g] = start
        if self.record_events:
            self.counters.events.append([first, "fire", g, avail, start, end])
        plan = self.hosting.plan
        for node_id in self._watched.get(g, ()):
            value = np.moveaxis(b.values[node_id.kind][plan.slots[node_id]], -1, 0)
            self.node_pubs[node_id].put(encode(self.keys.run, first, value))
            self.counters.published += 1

    def _release(self, first: int) -> None:
        assert self.hosting is not None
        b = self.batches[first]
        depths: dict[int, list[float]] = {}
        offset = self.clock_offset
        for g, group_depths in enumerate(self._group_depths):
            # published: when the last link carrying its outputs went to Zenoh (or its end)
            published = max([b.ends[g]] + [b.sends[d] for d in self._group_links[g]])
            if self.telemetry:
                times = (b.avails[g], b.starts[g], b.ends[g], published)
                self.spans.append([first, b.count, g, *(t + offset for t in times)])
            for d in group_depths:
                widen(depths, d, b.avails[g] + offset, published + offset)
        self.counters.levels.append([first, b.count, depths])
        self._drop(first)

    def _drop(self, first: int) -> None:
        b = self.batches.pop(first, None)
        if b is not None:
            for kind in self.constant_values:
                b.values.pop(kind, None)
            if sum(map(len, self.pool.values())) < self.window + 1:  # a flood grows no pool
                self.pool.setdefault(b.count, []).append(b.values)

    def _flush_spans(self) -> None:
        """Publish the spans gathered since the last flush: one message, best effort (a
        congested link drops telemetry before it slows the data)."""
        self._last_flush = time.monotonic()
        rows, self.spans = np.array(self.spans), []
        self._spans_pub.put(encode(self.keys.run, 0, rows))
        c = self.counters
        counters = Counters(time.time(), c.frames, c.sent, c.published, c.malformed, c.fired)
        self.session.put(self.keys.telemetry(self.id, "counters"), msgspec.json.encode(counters))

    @property
    def open_limit(self) -> int:
        """Batches this worker keeps open at most: the run's window several times over (for
        batches driven again, and ones waiting to expire); a flood of ticks opens no more."""
        return 4 * self.window + 8

    # --- stats --------------------------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        c = self.counters
        out: dict[str, Any] = {
            "id": self.id,
            "host": self.host,
            "pid": os.getpid(),
            "actors": 0 if self.hosting is None else len(self.hosting.plan.computed),
            "version": None if self.hosting is None else self.hosting.version,
            **{
                k: getattr(c, k)
                for k in (
                    "frames",
                    "malformed",
                    "duplicates",
                    "expired",
                    "fired",
                    "sent",
                    "published",
                    "stale",
                )
            },
            "malformed_control": dict(self.rejections.by_kind),
            "busy_s": dict(c.busy),
            "clock_offset_s": self.clock_offset,
            "cpu_s": time.process_time(),
            "levels": list(c.levels),
        }
        if self.record_events and self.hosting is not None:
            out["events"] = list(c.events)
            out["groups"] = [[str(i) for i in ids] for _, _, ids in self._group_info]
        return out

    def close(self) -> None:
        for d in self._data + self._declared:
            with contextlib.suppress(zenoh.ZError):
                d.undeclare()
