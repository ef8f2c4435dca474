"""Shared fixtures: robots (built-in arms and random URDFs) and random states."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import zenoh
from zendyn.actors.data.transport import zenoh_config
from zendyn.actors.shells.credentials import with_credentials
from zendyn.schema import Robot, load_robot
from zendyn.schema.model.chains import random_urdf, write_urdf

STATES = 200  # random states per robot for every correctness check


def random_state(robot: Robot, seed: int, ticks: int = STATES) -> tuple[np.ndarray, ...]:
    """q within joint limits (or +-pi), dq, ddq and external loads, one row per tick."""
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    hi = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
    q = rng.uniform(lo, hi, (ticks, robot.n))
    dq = rng.uniform(-3, 3, (ticks, robot.n))
    ddq = rng.uniform(-5, 5, (ticks, robot.n))
    fext = rng.normal(scale=5.0, size=(ticks, robot.links, 6))
    return q, dq, ddq, fext


def run_client(run_id: str, endpoint: str) -> zenoh.Config:
    """A session's config for local run `run_id` at `endpoint`: with the run's credentials,
    as any of the user's processes (an insider: the run refuses everyone else)."""
    conf = zenoh_config(connect=[endpoint])
    assert with_credentials(conf, run_id, connect=False) is not None, "the run has no client config"
    return conf


@pytest.fixture(scope="session")
def urdf_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("urdf")


@pytest.fixture(scope="session")
def random_robot(urdf_dir: Path):
    """Factory: a random robot from its URDF text, cached per arguments."""
    cache: dict[tuple, Robot] = {}

    def make(n: int, seed: int, **kw) -> Robot:
        key = (n, seed, tuple(sorted(kw.items())))
        if key not in cache:
            name = f"r{n}_{seed}_{abs(hash(key)) % 10**6}"
            cache[key] = load_robot(write_urdf(urdf_dir, name, random_urdf(n, seed, **kw)))
        return cache[key]

    return make


CLI = [sys.executable, "-m", "zendyn.actors.cli"]
# .ci/run sets this: there a test whose system program is missing fails instead of skipping
SYSTEM_REQUIRED = os.environ.get("ZENDYN_SYSTEM_PROGRAMS") == "required"


def need(program: str | None, package: str) -> None:
    """Skip the test when a system `program` is not installed, in one line that names the
    Debian package to install; where they are required (CI), fail instead."""
    if program is not None and (os.path.exists(program) or shutil.which(program)):
        return
    line = f"needs {program or package}: apt-get install {package} (.ci/run installs it)"
    if SYSTEM_REQUIRED:
        pytest.fail(line)
    pytest.skip(line)


def until(done: Callable[[], bool], what: str, timeout: float = 30.0) -> None:
    """Wait for `done` (polled every 10 ms), failing with `what` after `timeout` s."""
    deadline = time.monotonic() + timeout
    while not done():
        assert time.monotonic() < deadline, f"not within {timeout} s: {what}"
        time.sleep(0.01)


def zendyn_json(*args: str, timeout: float = 300) -> dict:
    """Run `zendyn ARGS` (which must print one JSON object) and return the object."""
    out = subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout, check=True)
    return json.loads(out.stdout)


def listening(pids: set[int]) -> set[tuple[str, int]]:
    """(address, port) of every listening TCP socket owned by one of `pids`."""
    inodes = set()
    for pid in pids:
        for fd in Path(f"/proc/{pid}/fd").glob("*"):
            try:
                target = fd.readlink().as_posix()
            except OSError:
                continue
            if target.startswith("socket:["):
                inodes.add(target[8:-1])
    out = set()
    for table, width in (("/proc/net/tcp", 8), ("/proc/net/tcp6", 32)):
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] == "0A" and fields[9] in inodes:  # LISTEN
                addr, port = fields[1].split(":")
                if width == 8:
                    ip = ".".join(str(int(addr[i : i + 2], 16)) for i in (6, 4, 2, 0))
                else:
                    ip = "::1" if addr == "0" * 24 + "01000000" else addr
                out.add((ip, int(port, 16)))
    return out


def children(pid: int) -> set[int]:
    """`pid` and every process below it (from /proc: this machine's own processes)."""
    found, todo = set(), [pid]
    while todo:
        p = todo.pop()
        found.add(p)
        with contextlib.suppress(OSError):  # a process may be gone between two reads
            for task in Path(f"/proc/{p}/task").iterdir():
                with contextlib.suppress(OSError):
                    todo += [int(c) for c in (task / "children").read_text().split()]
    return found


def local_workers(pid: int) -> list[int]:
    """The `zendyn worker` processes below `pid` (a run's local workers: forked from its fork
    server, they name themselves so), by PID; not a worker's own child, which has its name
    until it execs (a fault test once picked one, gone a moment later)."""

    def named(p: int) -> bool:
        return Path(f"/proc/{p}/cmdline").read_bytes().startswith(b"zendyn worker ")

    found = []
    for p in sorted(children(pid) - {pid}):
        with contextlib.suppress(OSError):
            status = Path(f"/proc/{p}/status").read_text()
            parent = int(
                next(ln for ln in status.splitlines() if ln.startswith("PPid:")).split()[1]
            )
            if named(p) and not named(parent):
                found.append(p)
    return found


def running(pids: set[int]) -> list[int]:
    """Those of `pids` that still run (neither gone nor a zombie waiting for its parent)."""
    left = []
    for pid in sorted(pids):
        with contextlib.suppress(OSError):
            if "zombie" not in Path(f"/proc/{pid}/status").read_text():
                left.append(pid)
    return left
