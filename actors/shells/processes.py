"""A run's local workers: starting one, and ending a child process this process started
(wait for it to leave, then SIGTERM, then SIGKILL; only ever by PID, on a process we hold).

A local worker is forked from a fork server (multiprocessing's `forkserver`) that has
imported the worker's modules and loaded the compiled kernels once (zendyn.actors.shells.
warm): each worker then starts in milliseconds rather than spending about a second of CPU
on the same imports, which on a machine of few cores the run's other processes wait for.

With `RunOptions.in_process`, a local worker is a thread of the run's own process on its
session instead (`Hosted`): frames between it and the driver go through no socket and no
thread of Zenoh's (`LocalBus`), which halves a tick's round trip and more, while every
worker shares the driver's GIL."""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import random
import subprocess
import sys
import threading
import time
import types
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from setproctitle import setproctitle
from zendyn.schema import ZendynError
from zendyn.schema.compute.allocator import keep_temporaries_in_heap

from ..data.bus import LocalBus
from ..data.transport import SWITCH_INTERVAL_S, zenoh_config
from .acl import identity_config
from .worker import Worker
from .worker_process import WorkerSpec, serve_worker

EPHEMERAL = "tcp/127.0.0.1:0"  # a port the system picks as the worker binds: none to race for

_FORKS = multiprocessing.get_context("forkserver")
_FORKS.set_forkserver_preload(["zendyn.actors.shells.warm"])

__all__ = ["Forked", "Hosted", "LocalWorkers", "end_process", "spawn_worker", "warm_up"]

log = logging.getLogger("zendyn.worker")


def warm_up() -> None:
    """Start the fork server now (it imports for about a second), so that it is ready by
    the time the first worker is asked for; once per process, a no-op after."""
    from multiprocessing import forkserver

    forkserver.ensure_running()


def _worker_main(
    spec: WorkerSpec, endpoints: list[str], client: bool, config: str | None,
    env: dict[str, str], log: str | None,
) -> None:  # fmt: skip
    """A forked worker (see `spawn_worker`) in environment `env`: the run's, as a child
    process of the run would have (the fork server's is as it was when it started). Named
    `zendyn worker ...` in `ps`; its stderr appended to `log` if given (else the fork
    server's, the run's); an error is one line and exit code 2, as the CLI's."""
    os.environ.clear()
    os.environ.update(env)
    if log is not None:
        fd = os.open(log, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        os.dup2(fd, 2)
        os.close(fd)
    setproctitle(f"zendyn worker --run {spec.run} --id {spec.worker_id}")
    keep_temporaries_in_heap()
    listen = [] if client else [EPHEMERAL]  # its port told to peers by gossip
    try:
        conf = zenoh_config(None if config is None else Path(config), None, endpoints, listen)
        sys.exit(serve_worker(spec, conf, config is not None, True, False))
    except ZendynError as exc:
        print(f"zendyn: error: {exc}", file=sys.stderr)
        sys.exit(2)


class Forked:
    """A forked worker process with the part of `subprocess.Popen`'s interface the run uses
    (`pid`, `returncode`, `poll`, `wait`, `terminate`, `kill`)."""

    def __init__(self, process: multiprocessing.process.BaseProcess) -> None:
        self.process = process

    pid = property(lambda self: self.process.pid)
    returncode = property(lambda self: self.process.exitcode)
    what = property(lambda self: f"pid {self.pid}")  # which worker, in a message

    def poll(self) -> int | None:
        return self.process.exitcode

    def wait(self, timeout: float | None = None) -> int:
        self.process.join(timeout)
        if self.process.exitcode is None:
            raise subprocess.TimeoutExpired(f"worker pid {self.pid}", timeout or 0.0)
        return self.process.exitcode

    def terminate(self) -> None:
        self.process.terminate()

    def kill(self) -> None:
        self.process.kill()


class Hosted:
    """A worker hosted in a thread of this process on `bus`'s session, its frames to and from
    the driver handed over in the publisher's thread (`RunOptions.in_process`, `LocalBus`),
    with `Forked`'s interface: its `pid` is this process's, `terminate` and `kill` tell it
    to leave (a thread cannot be killed), its exit code is 1 if it failed."""

    def __init__(self, bus: LocalBus, run: str, worker: str, extensions: tuple[str, ...]) -> None:
        self.worker = Worker(bus.session, run, worker, transport="in-process",
                             allow_extensions=extensions, bus=bus)  # fmt: skip
        self.returncode: int | None = None
        self.pid = os.getpid()
        self.what = f"{worker}, a thread of this process"  # which worker, in a message
        # not a daemon: the threads zenoh-python starts for its subscribers' callbacks take
        # the daemon flag of the thread that declares them, and a daemon one that wakes while
        # the interpreter finalizes aborts the process ("FATAL: exception not rethrown")
        self._thread = threading.Thread(target=self._serve, name=f"worker {worker}")
        sys.setswitchinterval(SWITCH_INTERVAL_S)  # as a worker process sets its own
        self._thread.start()

    def _serve(self) -> None:
        code = 1
        try:
            self.worker.start()
            self.worker.serve()
            code = 0
        except ZendynError as exc:
            log.error("worker %s: %s", self.worker.id, exc)
        finally:
            self.worker.close()
            self.returncode = code

    def poll(self) -> int | None:
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        self._thread.join(timeout)
        if self.returncode is None:
            raise subprocess.TimeoutExpired(f"worker {self.worker.id}", timeout or 0.0)
        return self.returncode

    def terminate(self) -> None:
        self.worker.stopping.set()

    kill = terminate


def spawn_worker(
    run: str, worker: str, endpoints: Sequence[str], client: bool, extensions: list[str],
    config: Path | None, log: Path | None,
) -> Forked:  # fmt: skip
    """Start worker `worker` of `run` connected to `endpoints`: the run's listening endpoint,
    or for a client of routers, those routers (then the worker is their client too). A
    `{worker}` in the config's path: each worker's own identity."""
    spec = WorkerSpec(run, worker, allow_extensions=tuple(extensions))
    path = None if config is None else identity_config(str(config), worker)
    where = None if log is None else str(log)
    args = (spec, list(endpoints), client, path, dict(os.environ), where)
    process = _FORKS.Process(target=_worker_main, args=args, daemon=True)
    with _main_unseen():
        process.start()
    return Forked(process)


@contextlib.contextmanager
def _main_unseen() -> Iterator[None]:
    """Hide this process's `__main__` while a worker is forked: multiprocessing would have
    the child import it again (a user's script run once more in every worker, unless it
    guards itself with `if __name__ == "__main__"`; code read from stdin not found at
    all). A forked worker needs nothing of it."""
    main = sys.modules["__main__"]
    sys.modules["__main__"] = types.ModuleType("__main__")
    try:
        yield
    finally:
        sys.modules["__main__"] = main


def end_process(
    proc: subprocess.Popen[Any] | Forked | Hosted, wait_s: float, grace_s: float
) -> None:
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
    """A run's own workers, `w0`, `w1`, ...: processes (see `spawn_worker`), or with a
    `bus` threads of this process on its session (`Hosted`)."""

    run: str
    endpoints: tuple[str, ...]
    client: bool
    extensions: list[str]
    config: Path | None
    log: Path | None  # where their stderr goes (None: this process's)
    bus: LocalBus | None = None
    processes: dict[str, Forked | Hosted] = field(default_factory=dict)

    def spawn(self, count: int) -> None:
        """Start `count` more."""
        for _ in range(count):
            wid = f"w{len(self.processes)}"
            if self.bus is not None:
                self.processes[wid] = Hosted(self.bus, self.run, wid, tuple(self.extensions))
                continue
            self.processes[wid] = spawn_worker(
                self.run, wid, self.endpoints, self.client, self.extensions, self.config,
                self.log,
            )  # fmt: skip

    def exited(self) -> list[Forked | Hosted]:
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
