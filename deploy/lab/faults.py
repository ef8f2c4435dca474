"""The faults of a scenario, injected into a running `Run` when their tick or time comes.

Workers are processes known by id (local ones the run started, or a lab's, by PID);
`target` is a worker id, a host name (every worker on it) or `random` (one live worker,
drawn from the scenario's seeded generator). Network faults act on a namespace lab;
router faults on the scenario's routers, by name (`random`: the first, which every
client dials first).
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import signal
import subprocess
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from zendyn.actors.data.transport import zenoh_config
from zendyn.actors.data.wire import MalformedPayloadError, decode, encode
from zendyn.actors.measure.report import malformed_payloads, stale_results
from zendyn.actors.shells.credentials import with_credentials
from zendyn.actors.shells.run import Run

from .fuzz import flood
from .labrun import wait_for_router
from .netns import Lab
from .scenario import Fault

__all__ = ["ROGUE_TICK", "Injector", "Routers", "Worker", "local_workers", "popen_router"]

ROGUE_TICK = 1 << 40  # the first tick of a rogue's frames: well formed, never a real tick


@dataclass
class Worker:
    id: str
    host: str
    pid: int


@dataclass
class Routers:
    """The scenario's routers by name (PIDs), killed with SIGKILL or started again."""

    pids: dict[str, int]
    start: Callable[[str], int]  # starts router `name` again; its PID once it listens

    def kill(self, target: str) -> str:
        name = next(iter(self.pids)) if target == "random" else target
        pid = self.pids.pop(name)
        os.kill(pid, signal.SIGKILL)
        with contextlib.suppress(ChildProcessError):  # reaped if it is our child
            os.waitpid(pid, 0)
        return name

    def restart(self, target: str) -> str:
        name = self.kill(target)
        self.pids[name] = self.start(name)
        return name


@dataclass
class Injector:
    """Fires each fault once, from the run's progress callback (`__call__`)."""

    run: Run
    faults: list[Fault]
    workers: Callable[[], list[Worker]]  # the current worker processes
    lab: Lab | None = None
    routers: Routers | None = None
    sessions: Mapping[str, Path] = field(default_factory=dict)  # rogue role -> Zenoh config
    router: str = ""  # where a rogue connects
    seed: int = 0
    started: float = field(default_factory=time.monotonic)
    stopped: list[int] = field(default_factory=list)  # PIDs under SIGSTOP
    rogues: list[dict[str, Any]] = field(default_factory=list)  # {"connected", "delivered"}
    fuzzed: list[dict[str, int]] = field(default_factory=list)  # what each fuzz must count
    log: list[dict[str, Any]] = field(default_factory=list)  # what was done, when

    def __post_init__(self) -> None:
        self.rng = random.Random(self.seed)
        self.pending = list(self.faults)

    def __call__(self, done: int, total: int) -> None:
        elapsed = time.monotonic() - self.started
        for fault in list(self.pending):
            due = fault.at_tick is not None and done >= fault.at_tick
            if due or (fault.at_s is not None and elapsed >= fault.at_s):
                self.pending.remove(fault)
                self.log.append({"action": fault.action, "target": fault.target,
                                 "tick": done, "s": round(elapsed, 3),
                                 "detail": self._inject(fault)})  # fmt: skip

    def _targets(self, target: str) -> list[Worker]:
        alive = [w for w in self.workers() if _alive(w.pid) and w.pid not in self.stopped]
        if target == "random":
            return [self.rng.choice(alive)] if alive else []
        return [w for w in alive if target in (w.id, w.host)]

    def _inject(self, fault: Fault) -> str:
        action = fault.action
        if action in ("kill-worker", "stop-worker"):
            hit = self._targets(fault.target)
            for w in hit:
                os.kill(w.pid, signal.SIGKILL if action == "kill-worker" else signal.SIGSTOP)
                if action == "stop-worker":
                    self.stopped.append(w.pid)
            return ", ".join(w.id for w in hit) or "no live worker matched"
        if action == "resume-worker":
            named = {w.pid for w in self.workers() if fault.target in (w.id, w.host)}
            pids = [p for p in self.stopped if fault.target == "random" or p in named]
            for pid in pids:
                os.kill(pid, signal.SIGCONT)
                self.stopped.remove(pid)
            return f"resumed {len(pids)}"
        if action in ("restart-router", "kill-router"):
            assert self.routers is not None
            if action == "kill-router":
                return f"killed {self.routers.kill(fault.target)}"
            return f"restarted {self.routers.restart(fault.target)}"
        if action in ("cut-link", "heal-link"):
            assert self.lab is not None
            self.lab.set_link(fault.target, up=action == "heal-link")
            return fault.target
        if action == "fuzz":
            return self._fuzz(fault)
        if action == "malformed-payload":
            key = self.run.keys.under(fault.key)
            assert self.run.session is not None
            for i in range(fault.count):
                self.run.session.put(key, b"ZDYN\x01garbage" + bytes([i % 256]))
            return f"{fault.count} on {key}"
        return self._rogue(fault)

    def _fuzz(self, fault: Fault) -> str:
        """`count` malformed messages on every key the run's workers and driver read, from
        a session with the run's credentials (blocking until Zenoh takes each, and until
        the workers answer a query sent after them)."""
        run = self.run
        assert run.placement is not None
        messages = flood(run.schema, run.placement, run.id, run.options.batch)
        conf = zenoh_config(mode="client", connect=[run.endpoint])  # reaches every worker
        with_credentials(conf, run.id, connect=False)
        with zenoh.open(conf) as session:
            messages.send(session, self.rng, fault.count, dashboard=False)
            # a query behind the puts on the same link: once the workers answer, none of
            # the flood still waits in this session's queue when it closes
            for _ in session.get(run.keys.stats(), timeout=10.0):
                pass
        self.fuzzed.append(messages.expected(len(run.placement.workers)))
        return f"{fault.count} malformed messages on {len(messages.round(dashboard=False))} keys"

    def _rogue(self, fault: Fault) -> str:
        """Connect with `credentials` and publish well-formed, wrong frames on `key`;
        count what reaches a listener of the driver's (which may listen to everything)."""
        key = self.run.keys.under(fault.key)
        seen: list[int] = []

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                if decode(sample.payload.to_bytes(), self.run.id).first == ROGUE_TICK:
                    seen.append(1)
            except MalformedPayloadError:
                pass

        assert self.run.session is not None
        listener = self.run.session.declare_subscriber(key, on_sample)
        conf = zenoh.Config.from_file(str(self.sessions[fault.credentials]))
        conf.insert_json5("connect/endpoints", json.dumps([self.router]))
        conf.insert_json5("connect/timeout_ms", "3000")
        try:
            session = zenoh.open(conf)
        except zenoh.ZError:
            listener.undeclare()
            self.rogues.append(
                {"credentials": fault.credentials, "connected": False, "delivered": 0}
            )
            return "refused"
        frame = encode(self.run.id, ROGUE_TICK, np.full((1, self.run.schema.n), 1e6))
        with session:
            for _ in range(fault.count):
                session.put(key, frame)
            time.sleep(0.5)
        listener.undeclare()
        self.rogues.append(
            {"credentials": fault.credentials, "connected": True, "delivered": len(seen)}
        )
        return f"connected, {len(seen)} of {fault.count} delivered"

    def settle(self, seconds: float = 10.0) -> None:
        """After the stream, wait (at most `seconds`) until the workers and the driver have
        counted as many frames as the fuzz faults sent them: when the run ends, some may
        still be on their way to a busy worker (CI saw 23 of 2,835 arrive too late for the
        count), or in the driver's inbox, which it now works through (CI counted 2,828 of
        2,835: the driver's last ones, left in its inbox). A message that never arrives
        still fails `fuzz_accounted`."""
        want = {k: sum(f[k] for f in self.fuzzed) for k in ("malformed_payloads", "stale_results")}
        deadline = time.monotonic() + seconds
        while self.fuzzed and time.monotonic() < deadline:
            while self.run.driver.pump(0.0):  # what reached the driver after its last tick
                pass
            stats = self.run.collect_stats()
            got = {
                "malformed_payloads": malformed_payloads(self.run, stats),
                "stale_results": stale_results(self.run, stats),
            }
            if all(got[k] >= want[k] for k in want):
                return
            time.sleep(0.2)

    def release(self) -> None:
        """Resume any worker still stopped (a scenario never leaves a process frozen)."""
        for pid in self.stopped:
            if _alive(pid):
                os.kill(pid, signal.SIGCONT)
        self.stopped.clear()


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except FileNotFoundError:
        return False


def local_workers(run: Run) -> list[Worker]:
    """The run's own local worker processes."""
    return [Worker(wid, "local", pid) for wid, pid in run.local_workers().items()]


def popen_router(cmd: list[str]) -> subprocess.Popen[str]:
    """Start a router command and return once it listens."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    wait_for_router(proc)
    return proc
