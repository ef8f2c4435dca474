"""One run spread over the hosts of a namespace lab: routers, workers per host, a driver.

The layout the tests and `benchmarks/bench_hosts.py` use: the router on host `router`
(redundant ones on `router2`, `router3`, each meshed with those before it), the driver
(`zendyn run --workers 0`) on host `driver`, and `workers[h]` workers on each worker host
h, every session a peer that connects to the routers and listens on its host's address
(so peers of one host, or of two hosts, may also talk directly), or a client of them.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from typing import Any

from zendyn.actors.data.transport import connect_args
from zendyn.deploy.inventory import router_names
from zendyn.schema import RunError

from .netns import Lab

__all__ = [
    "ROUTER_PORT",
    "driver_command",
    "lab_hosts",
    "mesh_commands",
    "router_command",
    "router_endpoint",
    "run_across",
    "start_router",
    "start_routers",
    "start_workers",
    "wait_for_router",
    "worker_hosts",
]

ROUTER_PORT = 7447
CLI = [sys.executable, "-m", "zendyn.actors.cli"]


def lab_hosts(workers: Mapping[str, int], routers: int = 1) -> list[str]:
    """The lab's hosts for a layout: the routers, the driver, then the worker hosts."""
    return [*router_names(routers), "driver", *workers]


def wait_for_router(proc: subprocess.Popen[str], timeout: float = 30) -> None:
    """Return once `zendyn router` (started with stdout=PIPE, text) says it listens."""
    _wait_line(proc, "zendyn router", timeout)


def _wait_line(proc: subprocess.Popen[str], prefix: str, timeout: float) -> None:
    assert proc.stdout is not None
    deadline = time.monotonic() + timeout
    for line in proc.stdout:
        if line.startswith(prefix):
            return
        if time.monotonic() > deadline:
            break
    msg = f"no {prefix!r} from pid {proc.pid} (exit code {proc.poll()})"
    raise RunError(msg)


def router_endpoint(lab: Lab, host: str = "router") -> str:
    return f"tcp/{lab.address(host)}:{ROUTER_PORT}"


def router_command(lab: Lab, host: str = "router", connect: Sequence[str] = ()) -> list[str]:
    """`zendyn router` listening on `host`'s address (run it on that host), meshed with
    the routers at `connect`."""
    return [*CLI, "router", "--listen", router_endpoint(lab, host), *connect_args(connect)]


def start_router(lab: Lab, host: str, command: Sequence[str]) -> subprocess.Popen[str]:
    """A router's `command` on `host`; returns once it listens."""
    proc = lab.popen(host, list(command), stdout=subprocess.PIPE, text=True)
    wait_for_router(proc)
    return proc


def start_routers(lab: Lab, routers: int = 1) -> dict[str, subprocess.Popen[str]]:
    """The lab's routers, meshed (`mesh_commands`), each started once it listens."""
    return {r: start_router(lab, r, cmd) for r, cmd in mesh_commands(lab, routers).items()}


def mesh_commands(lab: Lab, routers: int = 1) -> dict[str, list[str]]:
    """The lab's routers (`router_names`) as commands, each meshed with those before it."""
    names = router_names(routers)
    return {
        r: router_command(lab, r, [router_endpoint(lab, o) for o in names[:i]])
        for i, r in enumerate(names)
    }


def start_workers(
    lab: Lab, run: str, workers: Mapping[str, int], routers: Sequence[str], mode: str = "peer"
) -> dict[str, subprocess.Popen[bytes]]:
    """`workers[h]` workers on each host h (ids `<h>-w<i>`), connected to `routers` (a
    client to the first that answers); in peer mode they also listen on their host's
    address, so peers can reach each other."""
    procs = {}
    for wid, host in worker_hosts(workers).items():
        listen = ["--listen", f"tcp/{lab.address(host)}:0"] if mode == "peer" else []
        procs[wid] = lab.popen(host, [
            *CLI, "worker", "--run", run, "--id", wid, "--host", host,
            "--mode", mode, *connect_args(routers), *listen,
        ], stdin=subprocess.DEVNULL)  # fmt: skip
    return procs


def worker_hosts(workers: Mapping[str, int]) -> dict[str, str]:
    """The ids of a layout's workers (`<host>-w<i>`, `workers[h]` on each host h), each
    with its host."""
    return {f"{host}-w{i}": host for host, count in workers.items() for i in range(count)}


def driver_command(
    lab: Lab, run: str, workers: int, routers: Sequence[str], args: Sequence[str],
    mode: str = "peer",
) -> list[str]:  # fmt: skip
    """`zendyn run ARGS` on the host `driver`, for `workers` remote workers, as a command."""
    listen = ["--listen", f"tcp/{lab.address('driver')}:0"] if mode == "peer" else []
    return [
        "ip", "netns", "exec", lab.namespace("driver"), *CLI, "run", "--run", run,
        "--workers", "0", "--expect-workers", str(workers), "--mode", mode,
        *connect_args(routers), *listen, *args,
    ]  # fmt: skip


def run_across(
    lab: Lab, run: str, workers: Mapping[str, int], args: Sequence[str], timeout: float = 300
) -> dict[str, Any]:
    """Start the router and the workers of `workers` (host -> count) in `lab`, drive run
    `run` with `zendyn run ARGS` on the driver host, and return its JSON summary."""
    start_routers(lab)
    routers = [router_endpoint(lab)]
    start_workers(lab, run, workers, routers)
    cmd = driver_command(lab, run, sum(workers.values()), routers, ["--json", "-", *args])
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    if done.returncode != 0:
        msg = f"the driver exited {done.returncode}: {done.stderr.strip()[-2000:]}"
        raise RunError(msg)
    return dict(json.loads(done.stdout))
