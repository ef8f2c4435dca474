"""A run: the schema's actors on workers, fed by a source and drained by a sink.

`Run` is the Python API that `zendyn run` is a thin layer over::

    with Run(schema, RunOptions(workers=3, batch=16)) as run:
        for tick, tau in run.stream(trajectory):   # Q_D per tick, in tick order
            ...
        summary = run.summary()

It starts the local workers (processes, Zenoh peers on loopback), serves the run's
description and constants (queryables, so late workers still get them), places the
actors on the live workers, streams the trajectory in batches with at most `window`
batches in flight, and collects Q_D from the workers' coalesced messages to the sink.

Sources (`RunOptions.sources`): with `link` (the default) the driver sends each worker that
reads sources one message per batch holding all it reads (only to the lane computing the
batch), and publishes the public keys q, dq, ddq and fext when something subscribes to
them; with `keys`, for outside clients that publish the inputs (`serve`), workers read the
public keys themselves.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import queue
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from zendyn.schema import MalformedPayloadError, NodeId, RunError, Schema

from .acl import identity_config
from .control import Ready, Rejections, Stats, checked_control, decode_control
from .credentials import RunCredentials, announce
from .description import describe, extension_modules
from .hosting import SINK, SOURCE, SOURCE_KINDS, SOURCES, link_nodes, pack_sources
from .keys import RunKeys
from .model import Profile, choose, load_profile
from .placement import Placement, place
from .processes import end_process
from .recovery import Chaos, Recovery, ticks_spans
from .state import Channel, Duplicate, Release, Wiring, WorkerState
from .trajectory import Trajectory
from .transport import (
    concrete_listen,
    config_value,
    describe_transport,
    is_loopback,
    loopback_endpoint,
    open_session,
    zenoh_config,
)
from .waiting import Waiting
from .wire import decode, encode

__all__ = ["Run", "RunOptions"]

log = logging.getLogger("zendyn.run")
BLOCK = zenoh.CongestionControl.BLOCK


def new_run_id() -> str:
    return f"r{os.getpid()}x{os.urandom(3).hex()}"


@dataclass
class RunOptions:
    """How a run is set up. `expect_workers` defaults to the local worker count (>= 1)."""

    workers: int = 3
    batch: int = 1
    window: int = 8
    placement: str = "balanced"
    sources: str = "link"  # one of SOURCES: the driver's links to workers, or the public keys
    run_id: str | None = None
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config: Path | None = None
    worker_config: Path | None = None  # local workers' Zenoh config (default: `config`)
    cfg: tuple[str, ...] = ()
    mode: str | None = None
    expect_workers: int | None = None
    startup_timeout: float = 60.0
    stall_timeout: float = 60.0
    expire_after: float = 10.0  # a batch not completed this long after it was sent is re-driven
    rejoin_timeout: float = 10.0  # how long a run with no live worker waits for one
    chaos: int = 0  # faults to inject: SIGKILL of a random local worker, then a replacement
    chaos_seed: int = 0
    record_events: bool = False
    telemetry: bool = True  # workers publish spans on @telemetry (the dashboard's data)
    worker_log: Path | None = None  # where local workers' stderr goes (default: inherited)
    insecure: bool = False  # a local run without per-run credentials: any local process joins
    profile: Path | None = None  # the model's calibration, for placement "auto"


@dataclass
class _Lane:
    """A lane's ends at the driver (the whole placement without lanes): the links that feed
    its workers their sources (`link` sources), and the sink of its results."""

    wiring: Wiring
    columns: dict[Channel, np.ndarray]  # channel -> QD columns (0-based joints) in its layout
    state: WorkerState
    placement: Placement  # the one it was built for: results are checked against it
    feeds: list[tuple[zenoh.Publisher, list[NodeId]]]  # per fed worker: its link, its sources
    pending: dict[int, np.ndarray] = field(default_factory=dict)


class Run:
    """One run of a schema on workers (see the module docstring)."""

    def __init__(self, schema: Schema, options: RunOptions | None = None) -> None:
        self.schema = schema
        self.options = options or RunOptions()
        if self.options.batch < 1 or self.options.window < 1:
            got = f"{self.options.batch} and {self.options.window}"
            msg = f"--batch and --window must be at least 1, got {got}"
            raise RunError(msg)
        if self.options.sources not in SOURCES:
            msg = f"sources must be one of {', '.join(SOURCES)}, got {self.options.sources!r}"
            raise RunError(msg)
        self.id = self.options.run_id or new_run_id()
        self.keys = RunKeys(self.id)
        self.inbox: queue.SimpleQueue[tuple[Any, ...]] = queue.SimpleQueue()
        self.live: dict[str, float] = {}
        self.hosts: dict[str, str] = {}  # worker -> the host it announced
        self.ready: dict[str, Ready] = {}
        self.rejections = Rejections(log, f"run {self.id}")  # malformed control messages
        self.local: dict[str, subprocess.Popen[bytes]] = {}  # local worker id -> process
        self.placement: Placement | None = None
        self.lanes: list[_Lane] = []  # of the current placement, in its order
        self.sinks: dict[str, _Lane] = {}  # placed worker -> its lane
        self._sink_tag = b""  # the placement version that results must carry
        self.sources: dict[str, zenoh.Publisher] = {}  # source kind -> its public key
        self._observed: set[str] = set()  # source kinds something subscribes to
        self._feed_pubs: dict[str, zenoh.Publisher] = {}  # worker -> its sources' link
        self._sent_to: dict[int, list[int]] = {}  # first tick -> the lanes it went to (link)
        self.session: zenoh.Session | None = None
        self._declared: list[Any] = []
        self.malformed = 0
        self.duplicates = 0
        self.messages = 0
        self.publish_times: dict[int, tuple[float, int]] = {}  # first -> (time, count)
        self.latencies: list[tuple[int, int, float]] = []  # (first tick, count, seconds)
        self.results: list[tuple[int, np.ndarray]] = []  # (first tick, (count, n)) in order
        self.worker_stats: list[dict[str, Any]] = []
        self.stream_seconds = 0.0
        self.ticks_sent = 0
        self.serving = False
        self.served = 0  # batches completed for outside clients while serving
        self.stale = 0  # results of an older placement, dropped
        self.ticks_replayed = 0
        self.redriven = 0  # batches driven again because they did not complete in time
        self.recoveries: list[Recovery] = []
        self._streaming = False
        self._lost: list[tuple[str, float]] = []  # placed workers lost: (id, detected at)
        self._joined: list[tuple[str, float]] = []
        self._faults: dict[str, float] = {}  # worker -> when chaos killed it
        self._seen: dict[str, float] = {}  # worker -> its last telemetry (driver's clock)
        self._mending: list[Recovery] = []  # recoveries waiting for their first delivery
        self._sent_at: dict[int, float] = {}  # first tick -> last (re)publish
        self.started_at = 0.0  # when streaming began (driver's clock)
        self.deliveries: list[tuple[float, int]] = []  # (time, ticks) per delivered batch
        self.credentials: RunCredentials | None = None  # a local run's (see `credentials`)
        self._announced: Path | None = None  # an --insecure local run's PID file
        self.profile: Profile | None = None  # the model's calibration (placement "auto")
        self.chosen: dict[str, Any] | None = None  # what "auto" chose, on which prediction

    # --- set-up -------------------------------------------------------------------------
    def __enter__(self) -> Run:
        try:
            self.start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> None:
        """Open the session, serve the run, start and place the workers."""
        opt = self.options
        conf = zenoh_config(opt.config, opt.mode, opt.connect, opt.listen, opt.cfg)
        self.client = config_value(conf, "mode") == "client"
        connect = config_value(conf, "connect/endpoints") or []
        self.endpoint = connect[0] if self.client else concrete_listen(conf)[0]
        self.transport = describe_transport(conf)
        self.credentials = self._credentials(conf)
        self.session = open_session(conf)
        s, put = self.session, self.inbox.put
        info = describe(
            self.schema, run=self.id, batch=opt.batch, window=opt.window,
            expire_after_s=opt.expire_after / 2, record_events=opt.record_events,
            telemetry=opt.telemetry, host=socket.gethostname(), sources=opt.sources,
        )  # fmt: skip
        description = json.dumps(info)
        self._declared += [
            s.liveliness().declare_token(self.keys.driver),
            s.declare_queryable(self.keys.clock, lambda q: q.reply(q.key_expr, repr(time.time()))),
            s.declare_queryable(self.keys.description, lambda q: self._reply(q, description)),
            s.declare_queryable(self.keys.placement, self._reply_placement),
            s.liveliness().declare_subscriber(
                self.keys.host(), lambda smp: put(("host", smp)), history=True
            ),
            s.liveliness().declare_subscriber(
                self.keys.worker(), lambda smp: put(("live", smp, time.time())), history=True
            ),
            s.declare_subscriber(
                self.keys.telemetry("*", "counters"),
                lambda smp: put(("seen", self.keys.parse(str(smp.key_expr)).worker, time.time())),
            ),
            s.declare_subscriber(self.keys.ready(), lambda smp: put(("ready", smp))),
            s.declare_subscriber(self.keys.link("*", SINK), self._on_sink),
        ]
        self._serve_constants()
        self._spawn(opt.workers)
        expect = opt.expect_workers if opt.expect_workers is not None else max(1, opt.workers)
        self._wait(
            lambda: len(self.live) >= expect and self.hosts.keys() >= self.live.keys(),
            f"{expect} workers to announce themselves",
            seen=lambda: f"{len(self.live)} announced {sorted(self.live)}",
            hint=(
                f"check that each worker runs `zendyn worker --run {self.id}` and connects to"
                f" {self.endpoint} (or the same router), and that no firewall is in between"
            ),
        )
        for kind in SOURCE_KINDS:
            pub = s.declare_publisher(self.keys.node(NodeId(kind)), congestion_control=BLOCK)
            listener = pub.declare_matching_listener(self._observer(kind))
            self.sources[kind] = pub
            self._declared.append(listener)
        self._place(sorted(self.live), version=1)

    def _in_flight(self) -> list[int]:
        """Per lane, the batches in flight that it was last sent (link sources)."""
        counts = [0] * len(self.lanes)
        for lanes in self._sent_to.values():
            counts[lanes[-1]] += 1
        return counts

    def _lanes_of(self, first: int) -> list[int]:
        """The lanes that may send the result of batch `first`: those it went to, or with
        keys sources, the one `Placement.lane_for` names (outside clients feed every lane)."""
        if self.options.sources == "link":
            return self._sent_to.get(first, [])
        assert self.placement is not None
        return [self.placement.lane_for(first // self.options.batch)]

    def _observer(self, kind: str) -> Callable[[zenoh.MatchingStatus], None]:
        """Track whether something subscribes to source `kind`'s public key."""

        def on_status(status: zenoh.MatchingStatus) -> None:
            (self._observed.add if status.matching else self._observed.discard)(kind)

        return on_status

    def _on_sink(self, sample: zenoh.Sample) -> None:
        tag = sample.attachment
        version = tag.to_bytes() if tag is not None else b""
        self.inbox.put(
            ("sink", str(sample.key_expr), sample.payload.to_bytes(), time.time(), version)
        )

    def _reply(self, query: zenoh.Query, text: str) -> None:
        query.reply(query.key_expr, text)

    def _reply_placement(self, query: zenoh.Query) -> None:
        if self.placement is not None:
            query.reply(self.keys.placement, self.placement.to_json())

    def _serve_constants(self) -> None:
        """Queryables on the constants' own keys (H/k, FG/k, base), evaluated once."""
        assert self.session is not None
        from zendyn.schema import Plan

        plan = Plan(self.schema, [n.id for n in self.schema.nodes if n.kind.constant])
        values = plan.constants()
        replies = {}
        for node in self.schema.nodes:
            if node.kind.constant:
                value = values[node.kind.name][plan.slots[node.id], ..., 0]
                replies[self.keys.node(node.id)] = encode(self.id, 0, value[None])
        for kind in sorted({n.kind.name for n in self.schema.nodes if n.kind.constant}):
            expr = self.keys.nodes(kind, indexed=kind != "base")
            self._declared.append(
                self.session.declare_queryable(
                    expr, self._constants_handler(self.keys, kind, replies)
                )
            )

    @staticmethod
    def _constants_handler(
        keys: RunKeys, kind: str, replies: dict[str, bytes]
    ) -> Callable[[zenoh.Query], None]:
        """A queryable callback answering with the constants of `kind` the query selects."""

        def reply(query: zenoh.Query) -> None:
            asked = zenoh.KeyExpr(str(query.key_expr))
            for key, payload in replies.items():
                if keys.parse(key).kind == kind and asked.intersects(zenoh.KeyExpr(key)):
                    query.reply(key, payload)

        return reply

    def _credentials(self, conf: zenoh.Config) -> RunCredentials | None:
        """A local run's own user and password, written for its processes (see
        `credentials`): a run that only listens on loopback, with no Zenoh config of its own
        and connecting to nothing. Others keep their config's (a router's access control)."""
        opt = self.options
        listen = config_value(conf, "listen/endpoints") or []
        own = opt.config is None and opt.worker_config is None  # no credentials of its own
        local = all(map(is_loopback, listen)) and not opt.connect and own
        if self.client or not local:
            return None
        if opt.insecure:
            log.warning("run %s: --insecure: any local process may join the run", self.id)
            self._announced = announce(self.id)  # its processes need not wait for credentials
            return None
        credentials = RunCredentials.generate(self.id)
        credentials.write(listen)
        conf.insert_json5("transport/auth/usrpwd", json.dumps(credentials.usrpwd()))
        return credentials

    def _spawn(self, count: int) -> None:
        """Start `count` local workers connected to this run's endpoint: its listening
        endpoint, or for a client of a router, that router (then they are its clients too)."""
        stderr = None if self.options.worker_log is None else open(self.options.worker_log, "ab")  # noqa: SIM115
        for _ in range(count):
            wid = f"w{len(self.local)}"
            cmd = [
                sys.executable, "-m", "zendyn.actors.cli", "worker", "--run", self.id,
                "--id", wid, "--connect", self.endpoint,
            ]  # fmt: skip
            cmd += [] if self.client else ["--listen", loopback_endpoint()]
            cmd += [a for m in extension_modules(self.schema) for a in ("--allow-extension", m)]
            config = self.options.worker_config or self.options.config
            if config is not None:  # `{worker}` in its path: each worker's own identity
                cmd += ["--config", identity_config(str(config), wid)]
            self.local[wid] = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stderr=stderr)

    def _pump(self, timeout: float) -> bool:
        """Handle one message if one arrives within `timeout`; True if one did."""
        try:
            item = self.inbox.get(timeout=timeout)
        except queue.Empty:
            return False
        what = item[0]
        if what == "live":
            worker = self.keys.parse(str(item[1].key_expr)).worker
            placed = self.placement is not None and worker in self.placement.workers
            if item[1].kind == zenoh.SampleKind.PUT:
                self.live[worker] = item[2]
                if self._streaming and not placed:
                    self._joined.append((worker, item[2]))
            else:
                self.live.pop(worker, None)
                if self._streaming and placed:
                    self._lost.append((worker, item[2]))
        elif what == "seen":
            self._seen[item[1]] = item[2]
        elif what == "host":
            token = self.keys.parse(str(item[1].key_expr))
            host, worker = token.host, token.worker
            if item[1].kind == zenoh.SampleKind.PUT:
                self.hosts[worker] = host
            else:
                self.hosts.pop(worker, None)
        elif what == "ready":
            key = str(item[1].key_expr)
            try:
                ready = decode_control(Ready, item[1].payload.to_bytes())
                self.ready[self.keys.parse(key).worker] = ready
            except MalformedPayloadError as exc:
                self.rejections.count("ready", key, exc)
        elif what == "sink":
            self._on_result(item[1], item[2], item[3], item[4])
        return True

    def _wait(
        self,
        done: Callable[[], bool],
        what: str,
        abort: Callable[[], bool] = lambda: False,
        seen: Callable[[], str] = lambda: "",
        hint: str = "",
    ) -> bool:
        """Pump until `done()` (True) or `abort()` (False); a timeout, or before streaming a
        local worker that exits, is an error. With a `hint`, say every few seconds what is
        `seen` so far (and say it again on timing out)."""
        deadline = time.monotonic() + self.options.startup_timeout
        waiting = Waiting(log, f"run {self.id}", what, self.transport, hint) if hint else None
        while not done():
            if abort():
                return False
            for p in self.local.values() if not self._streaming else ():
                if p.poll() is not None:
                    code = p.returncode
                    msg = f"local worker (pid {p.pid}) exited (code {code}) waiting for {what}"
                    raise RunError(msg)
            if time.monotonic() > deadline:
                limit = self.options.startup_timeout
                msg = (
                    f"timed out after {limit:.0f} s waiting for {what} (live: {sorted(self.live)})"
                )
                if waiting is not None:
                    msg = f"run {self.id}: timed out after {limit:.0f} s {waiting.line(seen())}"
                raise RunError(msg)
            if waiting is not None:
                waiting.poll(seen)
            self._pump(0.05)
        return True

    def _place(self, workers: list[str], version: int) -> bool:
        """Publish a placement over `workers` and wait until each took it; False if one of
        them was lost meanwhile (then the caller places again)."""
        assert self.session is not None
        hosts = {w: self.hosts[w] for w in workers}
        policy = self.options.placement
        if policy == "auto":  # the model's choice over the live workers (zendyn.actors.model)
            if self.profile is None:
                self.profile = load_profile(self.options.profile, say=log.warning)
            opt = self.options
            on = {**hosts, "driver": socket.gethostname()}
            policy, predicted = choose(
                self.schema, workers, opt.batch, opt.window, self.profile, on
            )
            self.chosen = {"policy": policy, "prediction": predicted.to_json()}
        self.placement = place(self.schema, workers, policy, version, hosts)
        self.session.put(self.keys.placement, self.placement.to_json(), congestion_control=BLOCK)
        placed = [w for w in self.placement.workers]

        def all_ready() -> bool:
            return all(w in self.ready and self.ready[w].version == version for w in placed)

        def lost() -> bool:
            return any(w not in self.live for w in placed)

        if not self._wait(all_ready, f"workers {placed} to take placement {version}", lost):
            return False
        self.sinks, self.lanes = {}, []
        self._sent_to = {}  # lanes of the old placement; batches in flight go out again
        placement = self.placement
        for lane in placement.lanes or (placement,):
            columns = {}
            for w in lane.workers:
                ids = link_nodes(self.schema, lane, w).get(SINK, [])
                if ids:
                    columns[Channel(w)] = np.array([i.index[0] - 1 for i in ids])
            wiring = Wiring(tuple(sorted(columns, key=str)), (), {})
            state = WorkerState(wiring, expire_after=1e9)
            end = _Lane(wiring, columns, state, placement, self._feeds(lane))
            self.lanes.append(end)
            self.sinks |= dict.fromkeys(lane.workers, end)
        for w in self._feed_pubs.keys() - self.sinks.keys():  # links to workers now unplaced
            with contextlib.suppress(zenoh.ZError):
                self._feed_pubs.pop(w).undeclare()
        self._sink_tag = str(version).encode()
        return True

    def _feeds(self, lane: Placement) -> list[tuple[zenoh.Publisher, list[NodeId]]]:
        """With `link` sources: each worker of `lane` that reads sources, with its link (one
        publisher per worker, kept across placements) and the sources it reads."""
        assert self.session is not None
        if self.options.sources != "link":
            return []
        reads = link_nodes(self.schema, lane, SOURCE)
        for w in reads.keys() - self._feed_pubs.keys():
            key = self.keys.link(SOURCE, w)
            self._feed_pubs[w] = self.session.declare_publisher(key, congestion_control=BLOCK)
        return [(self._feed_pubs[w], ids) for w, ids in reads.items()]

    # --- streaming ----------------------------------------------------------------------
    def _on_result(self, key: str, payload: bytes, now: float, version: bytes) -> None:
        worker = self.keys.parse(key).worker
        channel = Channel(worker)
        if self.sinks and version != self._sink_tag:
            if version.isdigit() and int(version) < int(self._sink_tag):
                self.stale += 1  # a result of an older placement: its batch is driven again
            else:  # no placement tag, or one this run never published
                self.malformed += 1
                self.rejections.warn("result", key, "no placement tag of this run")
            return
        sink = self.sinks.get(worker)
        if sink is None or channel not in sink.columns:
            self.malformed += 1
            self.rejections.warn("result", key, f"{worker} hosts no sink of this run")
            return
        try:
            frame = decode(payload, self.id, (len(sink.columns[channel]),))
            # a late second result of a delivered batch (with lanes, a batch driven again
            # may have gone to another lane, whose sink released it)
            if any(frame.first in lane.state.released for lane in self.lanes):
                self.duplicates += 1
                return
            sent = self.publish_times.get(frame.first)
            if not self.serving and (sent is None or sent[1] != frame.count):
                msg = f"ticks {frame.first}+{frame.count} were not published by this run"
                raise MalformedPayloadError(msg)
            if sink.placement.lane(worker)[0] not in self._lanes_of(frame.first):
                msg = f"ticks {frame.first}+{frame.count} belong to another lane than {worker}'s"
                raise MalformedPayloadError(msg)
        except MalformedPayloadError as exc:
            self.malformed += 1
            self.rejections.warn("payload", key, exc)
            return
        todo = sink.state.arrived(frame.first, channel, now)
        if todo and isinstance(todo[0], Duplicate):
            self.duplicates += 1
            return
        if self.serving:  # inputs come from an outside client: count, keep nothing
            self.served += any(isinstance(t, Release) for t in todo)
            return
        tau = sink.pending.setdefault(frame.first, np.zeros((frame.count, self.schema.n)))
        tau[:, sink.columns[channel]] = frame.values
        if any(isinstance(t, Release) for t in todo):
            self.latencies.append(
                (frame.first, frame.count, now - self.publish_times.pop(frame.first)[0])
            )
            self._sent_at.pop(frame.first, None)
            self._sent_to.pop(frame.first, None)
            self._done[frame.first] = sink.pending.pop(frame.first)

    def _publish(self, trajectory: Trajectory, first: int, again: bool = False) -> int:
        """Publish the batch at `first` (`again`: once more, after a fault); its tick count.
        A batch's latency counts from its first publication."""
        q, dq, ddq, fext = trajectory.slice(first, first + self.options.batch)
        now = time.time()
        values = dict(zip(SOURCE_KINDS, (q, dq, ddq, fext), strict=True))
        if self.options.sources == "link" and self.placement is not None:
            lane = min(range(len(self.lanes)), key=self._in_flight().__getitem__)
            self._sent_to.setdefault(first, []).append(lane)
            for pub, ids in self.lanes[lane].feeds:
                data = pack_sources(values, ids)
                pub.put(encode(self.id, first, data), attachment=self._sink_tag)
                self.messages += 1
        for kind, pub in self.sources.items():
            if self.options.sources == "keys" or kind in self._observed:
                pub.put(encode(self.id, first, values[kind]))
                self.messages += 1
        self._sent_at[first] = now
        if again:
            self.ticks_replayed += len(q)
        else:
            self.publish_times[first] = (now, len(q))
            self.ticks_sent += len(q)
        return len(q)

    def stream(
        self, trajectory: Trajectory, progress: Callable[[int, int], None] | None = None
    ) -> Iterator[tuple[int, np.ndarray]]:
        """Drive the trajectory through the run; yield (first tick, Q_D (count, n)) in order."""
        if trajectory.n != self.schema.n:
            msg = f"trajectory has {trajectory.n} joints, the robot {self.schema.n}"
            raise RunError(msg)
        if self.ticks_sent:  # ticks are the run's ids: a second trajectory would reuse them
            msg = f"run {self.id} has streamed a trajectory already; start another Run"
            raise RunError(msg)
        self._done: dict[int, np.ndarray] = {}
        batch, window = self.options.batch, self.options.window
        starts = range(0, trajectory.ticks, batch)
        sent, deliver = 0, 0
        chaos = Chaos(self.options.chaos, len(starts), self.options.chaos_seed)
        last_progress = time.monotonic()
        t0 = time.perf_counter()
        self._streaming = True
        self.started_at = self.started_at or time.time()
        try:
            while deliver < len(starts):
                while sent < len(starts) and sent - deliver < window:
                    self._publish(trajectory, starts[sent])
                    sent += 1
                if self._pump(0.5):
                    last_progress = time.monotonic()
                inflight = [s for s in starts[deliver:sent] if s not in self._done]
                if self._lost or self._joined:
                    self._recover(trajectory, inflight)
                    last_progress = time.monotonic()
                while deliver < len(starts) and starts[deliver] in self._done:
                    tau = self._done.pop(starts[deliver])
                    self.results.append((starts[deliver], tau))
                    self.deliveries.append((time.time(), len(tau)))
                    self._mended()
                    yield starts[deliver], tau
                    deliver += 1
                    if progress is not None:
                        progress(
                            min(starts[deliver - 1] + batch, trajectory.ticks), trajectory.ticks
                        )
                    if chaos.due(deliver):
                        self._kill_a_local_worker(chaos)
                self._redrive(trajectory, [s for s in starts[deliver:sent] if s not in self._done])
                self._check_stall(last_progress, starts, deliver, sent, trajectory.ticks)
        finally:
            self._streaming = False
        self.stream_seconds += time.perf_counter() - t0

    def _recover(self, trajectory: Trajectory, inflight: list[int]) -> None:
        """Place again over the live workers after a loss or a join, then drive again the
        batches in flight (see zendyn.actors.recovery)."""
        assert self.placement is not None
        events = [self._lost_event(w, at) for w, at in self._lost]
        events += [Recovery(w, "joined", at, None) for w, at in self._joined]
        self._lost, self._joined = [], []
        old = self.placement
        deadline = time.monotonic() + self.options.rejoin_timeout
        while True:
            # a worker's host token may arrive just after its worker token
            self._wait(lambda: self.hosts.keys() >= self.live.keys(), "the hosts of live workers")
            live = sorted(self.live)
            if live and self._place(live, self.placement.version + 1):
                break
            if not live and time.monotonic() > deadline:
                lost = ", ".join(e.worker for e in events if e.event == "lost")
                why = f"no worker left (lost: {lost}) for {self.options.rejoin_timeout:.0f} s"
                spans = ticks_spans(inflight, self.options.batch, trajectory.ticks)
                msg = f"run {self.id}: {why}; ticks not completed: {spans}"
                raise RunError(msg)
            self._pump(0.1)
            events += [self._lost_event(w, at) for w, at in self._lost if w in old.workers]
            self._lost = []
        moved = sum(
            len(set(self.placement.hosted(w)) - set(old.hosted(w))) for w in self.placement.workers
        )
        replayed = sum(self._publish(trajectory, first, again=True) for first in inflight
                       if first not in self._done)  # fmt: skip
        for e in events:
            e.actors_moved, e.ticks_replayed = moved, replayed
            log.warning(
                "run %s: worker %s %s; placement %d moved %d actors, replayed %d ticks",
                self.id, e.worker, e.event, self.placement.version, moved, replayed,
            )  # fmt: skip
        self.recoveries += events
        self._mending += events

    def _lost_event(self, worker: str, detected_at: float) -> Recovery:
        """A lost worker's recovery; its fault time: the chaos kill, else its last telemetry."""
        return Recovery(
            worker, "lost", detected_at, self._faults.get(worker, self._seen.get(worker))
        )

    def _mended(self) -> None:
        """A batch was delivered: recoveries waiting for one are complete."""
        now = time.time()
        for e in self._mending:
            e.recovered_at = now
        self._mending = []

    def _redrive(self, trajectory: Trajectory, inflight: list[int]) -> None:
        """Drive again the batches that did not complete within `expire_after` (lost on a
        cut link, say); workers expire their half-filled state for them meanwhile."""
        now = time.time()
        for first in inflight:
            if now - self._sent_at.get(first, now) > self.options.expire_after:
                log.warning("run %s: batch %d not completed in %.0f s; driving it again",
                            self.id, first, self.options.expire_after)  # fmt: skip
                self.redriven += 1
                self._publish(trajectory, first, again=True)

    def _kill_a_local_worker(self, chaos: Chaos) -> None:
        """Chaos: SIGKILL a live local worker (drawn from the seeded schedule's generator)
        and start a replacement."""
        alive = sorted(w for w, p in self.local.items() if p.poll() is None)
        if not alive:
            return
        victim = chaos.rng.choice(alive)
        self._faults[victim] = time.time()
        self.local[victim].kill()
        log.warning("run %s: chaos killed worker %s (pid %d)", self.id, victim,
                    self.local[victim].pid)  # fmt: skip
        self._spawn(1)

    def serve(self, until: Callable[[], bool]) -> int:
        """Keep the run up for clients that publish its inputs themselves (any Zenoh
        client, see docs/runtime.md) until `until()`; returns the batches they completed.
        The run must read its sources from their keys (`RunOptions(sources="keys")`)."""
        if self.options.sources != "keys":
            msg = f"run {self.id}: serving outside clients needs sources='keys', not 'link'"
            raise RunError(msg)
        self.serving = True
        while not until():
            self._pump(0.2)
            lost = [p.pid for p in self.local.values() if p.poll() is not None]
            if lost:
                msg = f"run {self.id}: worker process(es) {lost} exited while serving"
                raise RunError(msg)
        return self.served

    def _check_stall(self, last: float, starts: range, deliver: int, sent: int, ticks: int) -> None:
        if time.monotonic() - last > self.options.stall_timeout:
            missing = [s for s in starts[deliver:sent] if s not in self._done]
            spans = ticks_spans(missing, self.options.batch, ticks)
            why = f"no progress for {self.options.stall_timeout:.0f} s"
            msg = f"run {self.id}: {why}; ticks not completed: {spans}"
            raise RunError(msg)

    # --- stop and report ----------------------------------------------------------------
    def collect_stats(self) -> list[dict[str, Any]]:
        """Every worker's counters and timings (a query on @stats/*)."""
        assert self.session is not None
        stats = []
        for reply in self.session.get(self.keys.stats(), timeout=10.0):
            if reply.ok is not None:
                try:
                    stats.append(checked_control(Stats, reply.ok.payload.to_bytes()))
                except MalformedPayloadError as exc:
                    self.rejections.count("stats", str(reply.ok.key_expr), exc)
        self.worker_stats = sorted(stats, key=lambda s: s["id"])
        return self.worker_stats

    def stop(self) -> None:
        """Tell the workers to leave, wait for local ones (then end them by PID), close.

        The session stays open until the workers' tokens go (5 s at most): closed at once,
        it could lose the stop message, and remote workers would wait out their grace."""
        if self.session is None:
            self._forget_credentials()
            return
        with contextlib.suppress(zenoh.ZError):
            self.session.put(self.keys.stop, self.id.encode(), congestion_control=BLOCK)
        deadline = time.monotonic() + 5.0
        while self.live and time.monotonic() < deadline:
            self._pump(0.05)
        deadline = time.monotonic() + 10.0
        for p in self.local.values():
            end_process(p, max(0.1, deadline - time.monotonic()), grace_s=3.0)
        for d in [*self._declared, *self.sources.values(), *self._feed_pubs.values()]:
            with contextlib.suppress(zenoh.ZError):
                d.undeclare()
        self.session.close()
        self.session = None
        self._forget_credentials()

    def _forget_credentials(self) -> None:
        """The run is over: its credentials open nothing, and their files go."""
        if self._announced is not None:
            self._announced.unlink(missing_ok=True)
            self._announced = None
        if self.credentials is not None:
            self.credentials.remove()
            self.credentials = None
