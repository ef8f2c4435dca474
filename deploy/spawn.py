"""`zendyn spawn`: start a lab's router and workers over SSH, check they announced
themselves, and stop them all again (Ctrl-C, `--stop`, or when the run they serve ends).

It uses the system `ssh` (OpenSSH: keys, agents, `~/.ssh/config` and jump hosts all work
as they do for the user). Each remote process runs detached (`nohup`, its log in the
host's `log_dir`); its PID comes back over SSH and goes into a state file, so `--stop`
ends exactly the processes this spawn started.
"""

from __future__ import annotations

import contextlib
import json
import os
import shlex
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import zenoh
from zendyn.actors.data.keys import RunKeys
from zendyn.actors.data.transport import connect_args, open_session
from zendyn.actors.shells.acl import identity_config
from zendyn.schema import RunError

from .inventory import Host, Inventory, router_names

__all__ = ["announced", "spawn", "spawned", "state_path", "stop"]


def _ssh(host: Host, remote: str, timeout: float = 30) -> str:
    cmd = ["ssh", "-o", "BatchMode=yes", "-o", "ConnectTimeout=10", "-p", str(host.port)]
    cmd += ["-i", os.path.expanduser(host.identity)] if host.identity else []
    for option in host.ssh_options:
        cmd += ["-o", option]
    cmd += [f"{host.user}@{host.address}", remote]
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    except subprocess.TimeoutExpired:
        msg = f"ssh to {host.name} ({host.user}@{host.address}:{host.port}) timed out"
        raise RunError(msg) from None
    if done.returncode != 0:
        why = done.stderr.strip().splitlines()[-1:] or [f"exit code {done.returncode}"]
        msg = f"ssh to {host.name} ({host.user}@{host.address}:{host.port}) failed: {why[0]}"
        raise RunError(msg)
    return done.stdout


def _start(host: Host, args: list[str], log: str) -> int:
    """Start `python -m zendyn.actors.cli ARGS` detached on `host`; its PID."""
    cli = " ".join(shlex.quote(a) for a in [host.python, "-m", "zendyn.actors.cli", *args])
    out = _ssh(host, f"nohup {cli} > {shlex.quote(log)} 2>&1 < /dev/null & echo $!")
    try:
        return int(out.strip().splitlines()[-1])
    except (ValueError, IndexError):
        msg = f"ssh to {host.name}: expected a PID, got {out!r}"
        raise RunError(msg) from None


def state_path(inventory: Inventory, run: str, state: Path | None) -> Path:
    return state or inventory.path.with_name(f".spawn-{run}.json")


def stop(inventory: Inventory, run: str, state: Path | None = None) -> int:
    """End the processes a spawn of `run` started (SIGTERM by PID); returns how many."""
    path = state_path(inventory, run, state)
    if not path.exists():
        msg = f"no spawn of run {run!r} recorded in {path}"
        raise RunError(msg)
    started = json.loads(path.read_text())
    by_host: dict[str, list[int]] = {}
    for entry in started:
        by_host.setdefault(entry["host"], []).append(int(entry["pid"]))
    for name, pids in by_host.items():
        _ssh(inventory.host(name), f"kill {' '.join(map(str, pids))} 2>/dev/null; true")
    path.unlink()
    return sum(map(len, by_host.values()))


def announced(session: zenoh.Session, keys: RunKeys) -> set[str]:
    return {
        keys.parse(str(r.ok.key_expr)).worker
        for r in session.liveliness().get(keys.worker(), timeout=2.0)
        if r.ok is not None
    }


def spawn(
    inventory: Inventory, run: str, conf: zenoh.Config, timeout: float = 60.0,
    state: Path | None = None,
) -> set[str]:  # fmt: skip
    """Start the routers (if the inventory has any) and every host's workers for `run`
    (recorded in the state file as they start); wait until each worker announced itself.
    Returns the worker ids."""
    keys = RunKeys(run)
    started: list[dict[str, Any]] = []
    path = state_path(inventory, run, state)

    def record(host: Host, what: str, pid: int) -> None:
        started.append({"host": host.name, "what": what, "pid": pid})
        path.write_text(json.dumps(started))

    for name, r in zip(router_names(len(inventory.routers)), inventory.routers, strict=True):
        host = inventory.host(r.host)
        args = [
            "router",
            *(a for ep in r.listen for a in ("--listen", ep)),
            *connect_args(r.connect),
        ]
        args += ["--config", r.config] if r.config else []
        args += ["--acl", r.acl] if r.acl else []
        record(host, name, _start(host, args, f"{host.log_dir}/zendyn-{name}-{run}.log"))
    if inventory.routers:
        time.sleep(1.0)  # the routers listen before workers try to connect
    expected = set()
    for host in inventory.hosts:
        for i in range(host.workers):
            wid = f"{host.name}-w{i}"
            args = ["worker", "--run", run, "--id", wid, "--host", host.name,
                    "--startup-timeout", "86400"]  # fmt: skip
            args += connect_args(host.connect)
            args += ["--config", identity_config(host.config, wid)] if host.config else []
            args += [a for m in host.allow_extension for a in ("--allow-extension", m)]
            log = f"{host.log_dir}/zendyn-{run}-{wid}.log"
            record(host, wid, _start(host, args, log))
            expected.add(wid)
    session = open_session(conf)
    try:
        deadline = time.monotonic() + timeout
        while (live := announced(session, keys)) < expected:
            if time.monotonic() > deadline:
                late = sorted(expected - live)
                msg = f"workers {late} did not announce themselves within {timeout:.0f} s"
                raise RunError(msg)
            time.sleep(0.5)
    finally:
        session.close()
    return expected


@contextlib.contextmanager
def spawned(
    inventory: Inventory, run: str, conf: zenoh.Config, timeout: float = 60.0
) -> Iterator[set[str]]:
    """`spawn` for the duration of a `with`: its worker ids; then `stop` what it started
    (also when the spawn itself failed half-way)."""
    try:
        yield spawn(inventory, run, conf, timeout)
    finally:
        if state_path(inventory, run, None).exists():
            stop(inventory, run)
