"""A run: the schema's actors on workers, fed by a source and drained by a sink.

`Run` is the Python API that `zendyn run` is a thin layer over::

    with Run(schema, RunOptions(workers=3, batch=16)) as run:
        for first, tau in run.stream(trajectory):   # Q_D of ticks first.., in tick order
            ...
        run.collect_stats()
    summary = summarize(run, trajectory, accuracy(run, trajectory))  # measure.report

It starts the local workers (processes, Zenoh peers on loopback; with `in_process`,
threads of this process on its session), serves the run's description and constants
(queryables, so late workers still get them), and turns what arrives over Zenoh into
events for its `DriverCore` (zendyn.actors.core.driver_core), which decides where to place
the actors, which batches to send to which lane (at most `window` in flight), which
results to accept and when to recover; the shell carries that out. The run's thread,
while it streams, is `Streams`' (zendyn.actors.shells.streaming).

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
import socket
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import zenoh
from zendyn.schema import RunError, Schema
from zendyn.schema.compute.allocator import Frozen

from ..core.driver_core import DriverCore
from ..core.events import FaultInjected, Timer
from ..core.model import RunPolicy
from ..core.options import RunOptions, new_run_id
from ..core.recovery import Chaos
from ..data.bus import LocalBus, ZenohBus
from ..data.description import describe, extension_modules
from ..data.keys import RunKeys
from ..data.trajectory import Source
from ..data.transport import (
    concrete_listen,
    config_value,
    describe_transport,
    frames_shared,
    linked,
    open_session,
    zenoh_config,
)
from ..data.waiting import Waiting
from .credentials import LocalAccess, RunCredentials, local_credentials
from .driver import Driver
from .processes import Forked, Hosted, LocalWorkers, warm_up
from .serving import serve_run
from .streaming import Streams

__all__ = ["Run", "RunOptions"]

log = logging.getLogger("zendyn.run")
BLOCK = zenoh.CongestionControl.BLOCK


class Run:
    """One run of a schema on workers (see the module docstring)."""

    def __init__(self, schema: Schema, options: RunOptions | None = None) -> None:
        self.schema = schema
        self.options = opt = options or RunOptions()
        opt.check()
        self.id = opt.run_id or new_run_id()
        self.keys = RunKeys(self.id)
        self.policy = RunPolicy(schema, opt.placement, opt.batch, opt.window,
                                socket.gethostname(), opt.profile, say=log.warning)  # fmt: skip
        self.core = DriverCore(
            schema, self.id, self.policy, opt.batch, opt.window, opt.sources, opt.expire_after,
            opt.stall_timeout, opt.rejoin_timeout, opt.reconnect_grace, gather=opt.live,
        )  # fmt: skip
        self.driver = Driver(self.keys, self.core)
        self.workers: LocalWorkers | None = None  # the run's own worker processes
        self.session: zenoh.Session | None = None  # public: tools add to the run (the lab)
        self._declared: list[Any] = []
        self.streams = Streams(self.driver, opt, schema.n, self._kill_a_local_worker)
        self.worker_stats: list[dict[str, Any]] = []
        self.access = LocalAccess()  # a local run's credentials or PID file (`credentials`)
        self._frozen = Frozen()  # its set-up out of the collector's full passes (`allocator`)

    # what the core decided, as the summary (zendyn.actors.measure.report) reads it
    placement = property(lambda self: self.core.placement)
    messages = property(lambda self: self.driver.messages)
    rejections = property(lambda self: self.driver.rejections)
    live = property(lambda self: self.core.live)
    latencies = property(lambda self: self.core.latencies)
    recoveries = property(lambda self: self.core.recoveries)
    malformed = property(lambda self: self.core.malformed)
    duplicates = property(lambda self: self.core.duplicates)
    stale = property(lambda self: self.core.stale)
    redriven = property(lambda self: self.core.redriven)
    ticks_sent = property(lambda self: self.core.ticks_sent)
    ticks_replayed = property(lambda self: self.core.ticks_replayed)
    stopped_early = property(lambda self: self.core.stopped_early)
    chosen = property(lambda self: self.policy.chosen)  # what "auto" chose, on which prediction
    # whether large frames to workers go in shared memory (zendyn.actors.data.shared_memory)
    shares = property(lambda self: self.driver.bus is not None and self.driver.bus.shares)
    # what was streamed (`Streams`)
    results = property(lambda self: self.streams.results)
    completed = property(lambda self: sum(len(tau) for _, tau in self.results))  # ticks delivered
    deliveries = property(lambda self: self.streams.deliveries)
    stream_seconds = property(lambda self: self.streams.seconds)
    started_at = property(lambda self: self.streams.started_at)

    @property
    def credentials(self) -> RunCredentials | None:
        """A local run's own credentials (their client config lets a tool join it)."""
        return self.access.credentials

    def local_workers(self) -> dict[str, int]:
        """The run's own local worker processes: id -> PID (the lab's faults end them);
        none with `in_process` (their PID is this process's)."""
        return {w: p.pid for w, p in self.local.items() if isinstance(p, Forked)}

    @property
    def local(self) -> dict[str, Forked | Hosted]:
        """The run's own workers by id."""
        return {} if self.workers is None else self.workers.processes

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
        if opt.workers and not opt.in_process:
            warm_up()  # the workers' fork server imports while this session opens
        conf = zenoh_config(opt.config, opt.mode, opt.connect, opt.listen, opt.cfg)
        self.client = config_value(conf, "mode") == "client"
        connect = config_value(conf, "connect/endpoints") or []
        self.core.redundant = len(connect) > 1
        # where the run's own processes connect: its routers, or the run itself
        self.endpoints = tuple(connect) if self.client else (concrete_listen(conf)[0],)
        self.endpoint = self.endpoints[0]
        self.transport = describe_transport(conf)
        self.access = local_credentials(self.id, conf, opt, self.client)
        self.session = s = open_session(conf)
        info = describe(
            self.schema, run=self.id, batch=opt.batch, window=opt.window,
            expire_after_s=opt.expire_after / 2, record_events=opt.record_events,
            telemetry=opt.telemetry, host=socket.gethostname(), sources=opt.sources,
            gather=opt.live,
        )  # fmt: skip
        description = json.dumps(info)
        shares = frames_shared(conf)  # large frames to workers in shared memory
        local = LocalBus(s, shares) if opt.in_process else None  # its workers' links too
        bus = local or ZenohBus(s, shares)  # the driver's links
        self._declared += [
            s.liveliness().declare_token(self.keys.driver),
            *serve_run(s, self.keys, self.schema, description, lambda: self.core.published),
            *self.driver.declare(s, bus),
        ]
        self.workers = LocalWorkers(
            self.id, self.endpoints, self.client, extension_modules(self.schema),
            opt.worker_config or opt.config, opt.worker_log, local,
        )  # fmt: skip
        self.workers.spawn(opt.workers)
        expect = opt.expect_workers if opt.expect_workers is not None else max(1, opt.workers)
        self._wait(
            lambda: self.core.enough(expect),
            f"{expect} workers to announce themselves",
            seen=lambda: f"{len(self.core.live)} announced {sorted(self.core.live)}",
            hint=(
                f"check that each worker runs `zendyn worker --run {self.id}` and connects to"
                f" {self.endpoint} (or the same router), and that no firewall is in between"
            ),
        )
        self._declared += self.driver.declare_sources()
        with self.driver.turn:
            self.driver.execute(self.core.place())
        self._wait(lambda: self.core.placed, "the workers to take the first placement",
                   seen=self._placing)  # fmt: skip
        self._frozen.freeze()

    def _placing(self) -> str:
        """Who has taken the placement being placed, and who not (a timeout says so)."""
        p = self.core.placing
        if p is None:
            return f"live: {sorted(self.core.live)}"
        took = self.core.taken_by()
        rest = sorted(set(p.workers) - set(took))
        said = f"placement {p.version} taken by {took}, not by {rest}"
        return said if self.session is None else f"{said}; {linked(self.session)}"

    def _wait(
        self, done: Callable[[], bool], what: str, seen: Callable[[], str] | None = None,
        hint: str = "",
    ) -> None:  # fmt: skip
        """Pump until `done()`; a timeout, or a local worker that exits, is an error. With a
        `hint`, say every few seconds what is `seen` so far (and again on timing out)."""
        limit = self.options.startup_timeout
        deadline = time.monotonic() + limit
        waiting = Waiting(log, f"run {self.id}", what, self.transport, hint) if hint else None
        seen = seen or (lambda: f"live: {sorted(self.core.live)}")
        while not done():
            for p in self.workers.exited() if self.workers else ():
                msg = f"local worker ({p.what}) exited (code {p.returncode}) waiting for {what}"
                raise RunError(msg)
            if time.monotonic() > deadline:
                said = waiting.line(seen()) if waiting else f"waiting for {what} ({seen()})"
                msg = f"run {self.id}: timed out after {limit:.0f} s {said}"
                raise RunError(msg)
            if waiting is not None:
                waiting.poll(seen)
            if not self.driver.pump(0.05):  # time passed: the core may place again
                self.driver.handle(Timer(time.time()))

    # --- streaming (zendyn.actors.shells.streaming) -------------------------------------
    def stream(
        self, trajectory: Source, progress: Callable[[int, int], None] | None = None,
        stop: Callable[[], bool] = lambda: False,
    ) -> Iterator[tuple[int, np.ndarray]]:  # fmt: skip
        """Drive the trajectory through the run; yield (first tick, Q_D (count, n)) in order
        (`Streams.stream`: `progress`, `stop`)."""
        return self.streams.stream(trajectory, progress, stop)

    def answer_live(
        self, source: Source, answer: Callable[[int, np.ndarray], None],
        stop: Callable[[], bool] = lambda: False,
    ) -> None:  # fmt: skip
        """Serve a live `source`, each delivery to `answer` at once (`Streams.answer_live`)."""
        self.streams.answer_live(source, answer, stop)

    def arrived(self, ticks: int, since: float | None = None) -> None:
        """A live stream's source has its first `ticks` states (any thread may say so;
        `since`: when its thread began to take the newest, `Streams.arrived`)."""
        self.streams.arrived(ticks, since)

    def _kill_a_local_worker(self, chaos: Chaos) -> None:
        """Chaos: SIGKILL a live local worker (drawn from the seeded schedule's generator);
        a replacement starts, as a supervisor would start one."""
        killed = None if self.workers is None else self.workers.kill_one(chaos.rng)
        if killed is not None:
            victim, pid, at = killed
            self.driver.inbox.put(FaultInjected(victim, at))
            log.warning("run %s: chaos killed worker %s (pid %d)", self.id, victim, pid)

    def serve(self, until: Callable[[], bool]) -> int:
        """Keep the run up for clients that publish its inputs themselves (any Zenoh
        client, see docs/runtime.md) until `until()`; returns the batches they completed.
        The run must read its sources from their keys (`RunOptions(sources="keys")`)."""
        if self.options.sources != "keys":
            msg = f"run {self.id}: serving outside clients needs sources='keys', not 'link'"
            raise RunError(msg)
        self.core.serving = True
        while not until():
            self.driver.pump(0.2)
            lost = [p.what for p in self.workers.exited()] if self.workers else []
            if lost:
                msg = f"run {self.id}: local worker(s) ({'; '.join(lost)}) exited while serving"
                raise RunError(msg)
        return self.core.served

    # --- stop and report ----------------------------------------------------------------
    def collect_stats(self) -> list[dict[str, Any]]:
        """Every worker's counters and timings (a query on @stats/*), by worker id."""
        assert self.session is not None
        self.worker_stats = self.driver.query_stats()
        return self.worker_stats

    def stop(self) -> None:
        """Tell the workers to leave, wait for local ones (then end them by PID), close.

        The session stays open until the workers' tokens go (5 s at most): closed at once,
        it could lose the stop message, and remote workers would wait out their grace."""
        self._frozen.thaw()
        if self.session is None:
            self.access.remove()
            return
        with contextlib.suppress(zenoh.ZError):
            self.session.put(self.keys.stop, self.id.encode(), congestion_control=BLOCK)
        deadline = time.monotonic() + 5.0
        while self.core.live and time.monotonic() < deadline:
            self.driver.pump(0.05)
        if self.workers is not None:
            self.workers.end(within_s=10.0)
        self.driver.close()
        for d in self._declared:
            with contextlib.suppress(zenoh.ZError):
                d.undeclare()
        self.session.close()
        self.session = None
        self.access.remove()
