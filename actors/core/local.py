"""The whole runtime in one process, over the in-memory bus, deterministically: the driver's
and the workers' cores, their kernels, and a seeded schedule of deliveries and faults.

`LocalRun` is the runtime without processes or a network: the same cores as `Run` and
`Worker` (zendyn.actors.core.driver_core, zendyn.actors.core.worker_core), the same kernels, keys,
wire format and placements, with frames on a `MemoryBus` and control messages (tokens,
placements, ready messages) handed over directly. A seeded generator picks which pending
delivery happens next (so frames arrive in any order), on a virtual clock; `Faults` adds a
lost worker, a hung one (its token goes when its lease runs out; it may resume later and
send frames of its old placement), a worker joining, and late, repeated or dropped frames.
With `live`, the trajectory's ticks come a few at a time, as a live source's do, and go
out gathered (DriverCore's `gather`).
Every core's instructions are logged, so a test checks recovery and exactly-once delivery
exactly, and the same seed gives the same run.
"""

from __future__ import annotations

import dataclasses
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, cast

import msgspec
import numpy as np
from zendyn.schema import NodeId, RunError, Schema, constant_values

from ..data.bus import MemoryBus, Message
from ..data.keys import RunKeys
from ..data.trajectory import Cursor, Trajectory
from ..data.wire import encode
from .batches import Batches
from .control import Ready
from .driver_core import DriverCore
from .events import (
    Adopt,
    Announce,
    Arrived,
    Deliver,
    DriverEvent,
    DriverInstruction,
    Fail,
    FrameIn,
    HostToken,
    Leave,
    Placed,
    PlacementIn,
    Publish,
    PublishPlacement,
    ReadyIn,
    ResultIn,
    Store,
    Timer,
    WorkerEvent,
    WorkerInstruction,
    WorkerToken,
)
from .hosting import SINK, SOURCE, SOURCE_KINDS, SourceLinks
from .placement import Placement, place, tag_of
from .state import Advance, Channel, Dest, Expire
from .worker_core import WorkerCore

__all__ = ["Faults", "LocalRun"]

STEP_S = 1e-4  # virtual seconds per delivery
IDLE_S = 0.25  # virtual seconds that pass when nothing is pending
TIMER_S = 0.05  # virtual seconds between the workers' timers (as a busy Zenoh worker's)


@dataclass
class Faults:
    """Faults injected into a local run, by delivery count (`at`) and probabilities.

    `lose`: worker -> the delivery after which it is gone (its token with it); `hang`:
    worker -> (the delivery after which it stops handling anything, virtual seconds until
    it resumes; None: never); `join`: worker id -> the delivery after which it joins;
    `late`, `repeat`, `drop`: the chance that a frame is held back for `late_s`, delivered
    twice, or lost; `unheard`: worker -> {placement version: how many of its publications
    the worker misses} (its session was reconnecting, or came back deaf), `unready`: worker
    -> {version: how many of its ready messages the driver misses}."""

    lose: dict[str, int] = field(default_factory=dict)
    hang: dict[str, tuple[int, float | None]] = field(default_factory=dict)
    join: dict[str, int] = field(default_factory=dict)
    late: float = 0.0
    late_s: float = 0.05
    repeat: float = 0.0
    drop: float = 0.0
    unheard: dict[str, dict[int, int]] = field(default_factory=dict)
    unready: dict[str, dict[int, int]] = field(default_factory=dict)


@dataclass
class _Worker:
    """A worker in memory: its core, its batches, its subscriptions on the bus."""

    core: WorkerCore
    batches: Batches | None = None
    subscriptions: list[Any] = field(default_factory=list)
    hung_since: float = 0.0
    hung_until: float | None = None  # it handles nothing until then (inf: hung for good)
    held: list[WorkerEvent | tuple[FrameIn, np.ndarray]] = field(default_factory=list)


class LocalRun:
    """A run of `schema` over `workers` in one process (see the module docstring)."""

    def __init__(
        self, schema: Schema, workers: int = 3, policy: str = "balanced", batch: int = 1,
        window: int = 8, seed: int = 0, faults: Faults | None = None, sources: str = "link",
        expire_after: float = 1.0, lease_s: float = 0.5, stall_timeout: float = 60.0,
        rejoin_timeout: float = 10.0, max_steps: int = 2_000_000, live: bool = False,
    ) -> None:  # fmt: skip
        self.schema, self.batch, self.window, self.sources = schema, batch, window, sources
        self.live = live
        self._arrived = 0  # a live trajectory's ticks come so far
        self.rng = random.Random(seed)
        self.faults = faults or Faults()
        self.keys = RunKeys("local")
        self.bus = MemoryBus()
        self.now = 0.0
        self.lease_s, self.max_steps, self.expire_after = lease_s, max_steps, expire_after
        self.constants = constant_values(schema)
        self.policy = policy
        self.driver = DriverCore(
            schema, self.keys.run, self._place, batch, window, sources, expire_after,
            stall_timeout, rejoin_timeout, gather=live,
        )  # fmt: skip
        self.workers: dict[str, _Worker] = {}
        self.gone: set[str] = set()
        self.control: list[tuple[str, DriverEvent | WorkerEvent]] = []  # (to, event)
        self.log: list[tuple[str, str]] = []  # (who, instruction) in the order they came
        self.delivered: list[tuple[int, np.ndarray]] = []
        self.deliveries = 0
        self._trajectory: SourceLinks | None = None
        self._feeds: dict[str, Any] = {}
        self._later: list[tuple[float, Any]] = []  # frames held back: (due, delivery)
        for i in range(workers):
            self._join(f"w{i}")
        self.bus.subscribe(self.keys.link("*", SINK), self._on_sink)

    def _place(self, workers: list[str], version: int, hosts: dict[str, str]) -> Placement:
        return place(self.schema, workers, self.policy, version, hosts)

    # --- membership -----------------------------------------------------------------------
    def _join(self, wid: str) -> None:
        core = WorkerCore(
            self.schema, wid, self.keys.run, self.sources, self.batch, self.window,
            self.expire_after / 2, gather=self.live,
        )  # fmt: skip
        self.workers[wid] = _Worker(core)
        self.control += [("driver", HostToken(wid, "local", True, self.now)),
                         ("driver", WorkerToken(wid, True, self.now))]  # fmt: skip
        if self.driver.published is not None:  # it asks for the current one, as over Zenoh
            self.control.append((wid, PlacementIn(self.driver.published.to_json().encode())))

    def _lose(self, wid: str) -> None:
        """The worker is gone (a killed process): its subscriptions and token go."""
        w = self.workers.pop(wid)
        for sub in w.subscriptions:
            sub.undeclare()
        self.gone.add(wid)
        self.control.append(("driver", WorkerToken(wid, False, self.now)))

    # --- the driver's shell ---------------------------------------------------------------
    def _driver(self, todo: list[DriverInstruction]) -> None:
        for ins in todo:
            self.log.append(("driver", _name(ins)))
            if isinstance(ins, Publish):
                self._publish(ins)
            elif isinstance(ins, Deliver):
                self.delivered.append((ins.first, ins.tau))
            elif isinstance(ins, PublishPlacement):
                payload, version = ins.placement.to_json().encode(), ins.placement.version
                for w in sorted(self.workers):
                    if not _missed(self.faults.unheard, w, version):
                        self.control.append((w, PlacementIn(payload)))
            elif isinstance(ins, Placed):
                self._feeds = {w: self.bus.publisher(self.keys.link(SOURCE, w))
                               for lane in self.driver.lanes for w, _ in lane.feeds}  # fmt: skip
            elif isinstance(ins, Fail):
                raise RunError(ins.message)

    def _publish(self, ins: Publish) -> None:
        assert self._trajectory is not None and self.driver.placement is not None
        if ins.lane is not None:
            feeds = self.driver.lanes[ins.lane].feeds
            for w, payload in self._trajectory.frames(ins.first, ins.count, feeds):
                self._feeds[w].put(payload, self.driver.placement.tag)
        if self.sources == "keys":
            values = self._trajectory.values(ins.first, ins.count)
            for kind in SOURCE_KINDS:
                self.bus.put(
                    self.keys.node(NodeId(kind)), encode(self.keys.run, ins.first, values[kind])
                )

    def _on_sink(self, message: Message) -> None:
        worker = self.keys.parse(message.key).worker
        event = ResultIn(worker, message.key, message.payload, message.tag, self.now)
        self._driver(self.driver.handle(event))

    # --- a worker's shell -----------------------------------------------------------------
    def _worker(self, wid: str, event: WorkerEvent | tuple[FrameIn, np.ndarray]) -> None:
        w = self.workers.get(wid)
        if w is None:
            return
        if w.hung_until is not None and self.now < w.hung_until:
            w.held.append(event)
            return
        frame = event if isinstance(event, tuple) else None
        todo = w.core.handle(event[0] if isinstance(event, tuple) else event)
        self.log += [(wid, _name(ins)) for ins in todo]
        for ins in todo:
            self._carry_out(wid, w, ins, frame)

    def _carry_out(
        self, wid: str, w: _Worker, ins: WorkerInstruction,
        frame: tuple[FrameIn, np.ndarray] | None,
    ) -> None:  # fmt: skip
        b = w.batches
        if isinstance(ins, Store):
            assert b is not None and frame is not None
            b.arrive(ins.batch, frame[0].count, ins.channel, frame[1], frame[0].now)
        elif isinstance(ins, Advance):
            assert b is not None and w.core.hosting is not None
            if ins.fires:
                b.fire(ins.batch, ins.fires)
            for dst in ins.sends:
                payload = encode(self.keys.run, ins.batch, b.link(ins.batch, dst), ticks_last=True)
                b.sent(ins.batch, dst)
                self.bus.put(self.keys.link(wid, dst), payload, tag_of(w.core.hosting.version))
            if ins.release:
                b.release(ins.batch)
        elif isinstance(ins, Expire):
            assert b is not None
            b.drop(ins.batch)
        elif isinstance(ins, Adopt):
            self._take(wid, w, ins.placement)
        elif isinstance(ins, Announce):
            self._ready(wid, ins.placement)
        elif isinstance(ins, Leave):
            self._lose(wid)

    def _take(self, wid: str, w: _Worker, placement: Placement) -> None:
        for sub in w.subscriptions:
            sub.undeclare()
        hosting = w.core.took(placement)
        if w.batches is not None:
            w.batches.close()
        given = {i: self.constants[i] for i in hosting.constants}
        w.batches = Batches(hosting, given, self.window, lambda: self.now)
        w.subscriptions = [
            self.bus.subscribe(self.keys.channel(c, wid), self._frames(wid, w, c))
            for c in hosting.wiring.channels
        ]
        self._ready(wid, placement)

    def _ready(self, wid: str, placement: Placement) -> None:
        """Worker `wid` tells the driver it took `placement` (unless the driver misses it)."""
        if _missed(self.faults.unready, wid, placement.version):
            return
        ready = msgspec.json.encode(Ready(placement.version, 0, len(placement.hosted(wid))))
        self.control.append(("driver", ReadyIn(wid, self.keys.ready(wid), ready, self.now)))

    def _frames(self, wid: str, w: _Worker, channel: Channel) -> Callable[[Message], None]:
        """Where a frame arrives: the core's admission judges it (as over Zenoh)."""
        admission = w.core.admission
        assert admission is not None

        def on_message(message: Message) -> None:
            judged = admission.judge(channel, message.payload, message.tag, self.now)
            if judged is not None:
                self._worker(wid, judged)

        return on_message

    # --- the schedule ---------------------------------------------------------------------
    def stream(self, trajectory: Trajectory) -> list[tuple[int, np.ndarray]]:
        """Place, then stream `trajectory`; (first tick, Q_D) per batch, in tick order."""
        self._trajectory = SourceLinks(self.keys.run, Cursor(trajectory))
        self._settle(lambda: self.driver.enough(len(self.workers)))
        self._driver(self.driver.place())
        self._settle(lambda: self.driver.placed)
        self.driver.begin(trajectory.ticks, self.now, self.live)
        self._settle(lambda: self.driver.complete, streaming=True)
        return self.delivered

    def _arrive(self, ticks: int) -> None:
        """A live trajectory: now and then (seeded) one to three more of its ticks come."""
        if self._arrived < ticks and self.rng.random() < 0.3:
            self._arrived = min(ticks, self._arrived + self.rng.randint(1, 3))
            self._driver(self.driver.handle(Arrived(self._arrived, self.now)))

    def _settle(self, done: Callable[[], bool], streaming: bool = False) -> None:
        """Deliver, in the seeded order, until `done()`; time passes with each delivery and
        more when nothing is pending; the workers' timers run every TIMER_S of it."""
        last_timers = self.now
        for _ in range(self.max_steps):
            if done():
                return
            if streaming:
                if self.live:
                    self._arrive(self.driver.ticks)
                self._driver(self.driver.handle(Timer(self.now)))
            if not self._deliver_one():
                self.now += IDLE_S
                self._release_late(everything=not self.control and not self.bus.pending)
            if self.now - last_timers >= TIMER_S:
                last_timers = self.now
                self._timers()
        msg = f"local run not done after {self.max_steps} deliveries"
        raise RunError(msg)

    def _timers(self) -> None:
        """Time passed: workers' timers, hung workers' leases and resumptions."""
        for wid, w in list(self.workers.items()):
            if w.hung_until is not None:
                if self.now - w.hung_since > self.lease_s and wid not in self.gone:
                    self.gone.add(wid)  # its lease ran out: the driver sees it lost
                    self.control.append(("driver", WorkerToken(wid, False, self.now)))
                if self.now >= w.hung_until:  # it resumes: what it was sent, then it rejoins
                    w.hung_until, held, w.held = None, w.held, []
                    for event in held:
                        self._worker(wid, event)
                    if wid in self.gone:
                        self.gone.discard(wid)
                        self.control += [("driver", HostToken(wid, "local", True, self.now)),
                                         ("driver", WorkerToken(wid, True, self.now))]  # fmt: skip
                continue
            self._worker(wid, Timer(self.now))

    def _deliver_one(self) -> bool:
        """One delivery (a control message or a frame), chosen by the seeded generator."""
        pending = len(self.control) + len(self.bus.pending)
        if not pending:
            return False
        self.now += STEP_S
        at = self.rng.randrange(pending)
        if at < len(self.control):
            to, event = self.control.pop(0)  # control messages keep their order
            if to == "driver":  # the driver's are driver events, the workers' worker events
                self._driver(self.driver.handle(cast(DriverEvent, event)))
            else:
                self._worker(to, cast(WorkerEvent, event))
        else:
            self._frame(at - len(self.control))
        self.deliveries += 1
        self._inject()
        return True

    def _frame(self, at: int) -> None:
        f, r = self.faults, self.rng.random()
        if r < f.drop:
            self.bus.pending.pop(at)
        elif r < f.drop + f.repeat:
            self.bus.pending.append(self.bus.pending[at])
            self.bus.deliver(at)
        elif r < f.drop + f.repeat + f.late:
            self._later.append((self.now + f.late_s, self.bus.pending.pop(at)))
        else:
            self.bus.deliver(at)
        self._release_late()

    def _release_late(self, everything: bool = False) -> None:
        """Frames held back whose time has come (`everything`: all, nothing else pends)
        go back among the pending deliveries."""
        due = [d for d in self._later if everything or d[0] <= self.now]
        self._later = [d for d in self._later if d not in due]
        self.bus.pending += [delivery for _, delivery in due]

    def _inject(self) -> None:
        n, f = self.deliveries, self.faults
        for wid in [w for w, at in f.lose.items() if at == n and w in self.workers]:
            self._lose(wid)
        for wid, (at, resume) in f.hang.items():
            if at == n and wid in self.workers:
                w = self.workers[wid]
                w.hung_since = self.now
                w.hung_until = float("inf") if resume is None else self.now + resume
        for wid in [w for w, at in f.join.items() if at == n]:
            self._join(wid)


def _missed(faults: dict[str, dict[int, int]], worker: str, version: int) -> bool:
    """Whether `worker`'s message of placement `version` is missed (one fewer to miss)."""
    left = faults.get(worker, {}).get(version, 0)
    if left:
        faults[worker][version] = left - 1
    return left > 0


def _name(ins: DriverInstruction | WorkerInstruction) -> str:
    """An instruction as the log keeps it: its type and its plain fields (no arrays; a
    placement by its version; an advance's groups and links)."""
    plain = [
        f"v{v.version}" if isinstance(v, Placement) else str(v)
        for v in (getattr(ins, f.name) for f in dataclasses.fields(ins))
        if (isinstance(v, int | str | Channel | Placement) and not isinstance(v, bool))
        or (isinstance(v, tuple) and v and all(isinstance(x, int | Dest) for x in v))
    ]
    return f"{type(ins).__name__}({', '.join(plain)})"
