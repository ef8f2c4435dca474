"""A run's local worker processes: starting one, and ending a child process this process
started (wait for it to leave, then SIGTERM, then SIGKILL; only ever by PID, on a process
we hold)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import IO, Any

from .acl import identity_config
from .transport import loopback_endpoint

__all__ = ["end_process", "spawn_worker"]


def spawn_worker(
    run: str, worker: str, endpoint: str, client: bool, extensions: list[str],
    config: Path | None, stderr: IO[bytes] | None,
) -> subprocess.Popen[bytes]:  # fmt: skip
    """Start worker `worker` of `run` connected to `endpoint`: the run's listening endpoint,
    or for a client of a router, that router (then the worker is its client too). A
    `{worker}` in the config's path: each worker's own identity."""
    cmd = [sys.executable, "-m", "zendyn.actors.cli", "worker", "--run", run, "--id", worker,
           "--connect", endpoint]  # fmt: skip
    cmd += [] if client else ["--listen", loopback_endpoint()]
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
