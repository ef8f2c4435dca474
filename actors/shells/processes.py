"""A run's local worker processes: starting one, and ending a child process this process
started (wait for it to leave, then SIGTERM, then SIGKILL; only ever by PID, on a process
we hold)."""

from __future__ import annotations

import random
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from ..data.transport import connect_args
from .acl import identity_config

EPHEMERAL = "tcp/127.0.0.1:0"  # a port the system picks as the worker binds: none to race for

__all__ = ["LocalWorkers", "end_process", "spawn_worker"]


def spawn_worker(
    run: str, worker: str, endpoints: Sequence[str], client: bool, extensions: list[str],
    config: Path | None, stderr: IO[bytes] | None,
) -> subprocess.Popen[bytes]:  # fmt: skip
    """Start worker `worker` of `run` connected to `endpoints`: the run's listening endpoint,
    or for a client of routers, those routers (then the worker is their client too). A
    `{worker}` in the config's path: each worker's own identity."""
    cmd = [sys.executable, "-m", "zendyn.actors.cli", "worker", "--run", run, "--id", worker,
           *connect_args(endpoints)]  # fmt: skip
    cmd += [] if client else ["--listen", EPHEMERAL]  # its port told to peers by gossip
    cmd += [a for m in extensions for a in ("--allow-extension", m)]
    if config is not None:
        cmd += ["--config", identity_config(str(config), worker)]
    return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stderr=stderr)


def end_process(proc: subprocess.Popen[Any], wait_s: float, grace_s: float) -> None:
    """Give `proc` `wait_s` seconds to exit by itself, then SIGTERM it and give it `grace_s`
    more, then SIGKILL it; returns once it has exited."""
    try:
        proc.wait(timeout=wait_s)
    except subprocess.TimeoutExpired:
        proc.terminate()
        try:
            proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@dataclass
class LocalWorkers:
    """A run's own worker processes, `w0`, `w1`, ... (see `spawn_worker`)."""

    run: str
    endpoints: tuple[str, ...]
    client: bool
    extensions: list[str]
    config: Path | None
    stderr: IO[bytes] | None
    processes: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)

    def spawn(self, count: int) -> None:
        """Start `count` more."""
        for _ in range(count):
            wid = f"w{len(self.processes)}"
            self.processes[wid] = spawn_worker(
                self.run, wid, self.endpoints, self.client, self.extensions, self.config,
                self.stderr,
            )  # fmt: skip

    def exited(self) -> list[subprocess.Popen[bytes]]:
        """The ones that have exited."""
        return [p for p in self.processes.values() if p.poll() is not None]

    def kill_one(self, rng: random.Random) -> tuple[str, int, float] | None:
        """SIGKILL a live one drawn from `rng` and start a replacement: (id, PID, when), or
        None if none is live."""
        alive = sorted(w for w, p in self.processes.items() if p.poll() is None)
        if not alive:
            return None
        victim = rng.choice(alive)
        at = time.time()
        self.processes[victim].kill()
        self.spawn(1)
        return victim, self.processes[victim].pid, at

    def end(self, within_s: float) -> None:
        """Let each leave (the run stopped) within `within_s` in all, then end it by PID."""
        deadline = time.monotonic() + within_s
        for p in self.processes.values():
            end_process(p, max(0.1, deadline - time.monotonic()), grace_s=3.0)
