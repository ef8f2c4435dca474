"""A worker process's life, from its Zenoh config to its exit: the body of `zendyn worker`
and of a local worker forked by its run (zendyn.actors.shells.processes). SIGINT and SIGTERM
make it leave cleanly, as the run's stop message does."""

from __future__ import annotations

import logging
import signal
import sys
from dataclasses import dataclass

import zenoh

from ..data.bus import ZenohBus
from ..data.keys import checked_worker_id
from ..data.transport import SWITCH_INTERVAL_S, describe_transport, frames_shared
from .credentials import open_run_session
from .worker import Worker

__all__ = ["WorkerSpec", "serve_worker"]


@dataclass(frozen=True)
class WorkerSpec:
    """Who a worker is and how it waits: what `zendyn worker`'s options say besides Zenoh's."""

    run: str
    worker_id: str | None = None  # None: <host>-<pid>
    host: str | None = None  # None: the hostname
    startup_timeout: float = 60.0  # for the run's description (a worker started first)
    driver_grace: float = 10.0  # for a lost driver to come back (a router restart)
    allow_extensions: tuple[str, ...] = ()


def serve_worker(
    spec: WorkerSpec, conf: zenoh.Config, own_config: bool, connect: bool, listen_only: bool
) -> int:
    """Join the run with `conf` (`own_config`: the user's, else the local run's credentials
    are looked up; `connect`: it was told where to connect; `listen_only`: it waits for a
    driver to connect to it, so needs no credentials), host actors until told to stop,
    leave; returns the exit code (0)."""
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    worker_id = checked_worker_id(spec.worker_id)  # a bad id fails before any connection
    session = open_run_session(conf, spec.run, own_config, connect, wait=not listen_only)
    sys.setswitchinterval(SWITCH_INTERVAL_S)  # a link waits for the GIL no more than this
    worker = Worker(
        session, spec.run, worker_id, startup_timeout=spec.startup_timeout, host=spec.host,
        driver_grace=spec.driver_grace, transport=describe_transport(conf),
        allow_extensions=spec.allow_extensions, bus=ZenohBus(session, frames_shared(conf)),
    )  # fmt: skip
    for sig in (signal.SIGTERM, signal.SIGINT):  # Ctrl-C: leave cleanly, like the stop key
        signal.signal(sig, lambda *_: worker.stopping.set())
    try:
        worker.start()
        worker.serve()
    finally:
        worker.close()
        session.close()
    return 0
