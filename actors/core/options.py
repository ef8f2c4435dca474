"""How a run is set up (`RunOptions`), and a fresh run id."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from zendyn.schema import RunError

from .driver_core import RECONNECT_GRACE
from .hosting import SOURCES

__all__ = ["RunOptions", "new_run_id"]


def new_run_id() -> str:
    """A run id unique on this machine and unlikely elsewhere: the PID and 24 random bits."""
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
    # how long a recovery waits for lost workers to come back through a router (DriverCore)
    reconnect_grace: float = RECONNECT_GRACE
    chaos: int = 0  # faults to inject: SIGKILL of a random local worker, then a replacement
    chaos_seed: int = 0
    record_events: bool = False
    telemetry: bool = True  # workers publish spans on @telemetry (the dashboard's data)
    worker_log: Path | None = None  # where local workers' stderr goes (default: inherited)
    insecure: bool = False  # a local run without per-run credentials: any local process joins
    profile: Path | None = None  # the model's calibration, for placement "auto"
    # the local workers as threads of this process on the run's own session: no process or
    # socket between the driver and them (a tick's round trip), but one GIL for all
    in_process: bool = False
    # the ticks come from a live source (`Run.answer_live`): a batch goes out as soon as the
    # window has room, with the ticks that have come (`batch` at most; DriverCore's gather)
    live: bool = False

    def check(self) -> None:
        """Refuse, in one line, the options no run can start with."""
        if self.batch < 1 or self.window < 1:
            msg = f"--batch and --window must be at least 1, got {self.batch} and {self.window}"
            raise RunError(msg)
        if self.sources not in SOURCES:
            msg = f"sources must be one of {', '.join(SOURCES)}, got {self.sources!r}"
            raise RunError(msg)
        if not 0 <= self.reconnect_grace < float("inf"):
            msg = f"--reconnect-grace must be a number of seconds >= 0, got {self.reconnect_grace}"
            raise RunError(msg)
        if self.live and self.sources != "link":
            msg = f"a live source's ticks go to the workers on links, not sources={self.sources!r}"
            raise RunError(msg)
        if self.in_process and (self.chaos or self.worker_config):
            what = "--chaos kills" if self.chaos else "--worker-config configures"
            msg = f"{what} worker processes, and --in-process starts none"
            raise RunError(msg)
