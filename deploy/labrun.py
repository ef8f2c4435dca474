"""One run spread over the hosts of a namespace lab: a router, workers per host, a driver.

The layout the tests and `benchmarks/bench_hosts.py` use: the router on host `router`,
the driver (`zendyn run --workers 0`) on host `driver`, and `workers[h]` workers on each
worker host h, every session a peer that connects to the router and listens on its host's
address (so peers of one host, or of two hosts, may also talk directly).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from typing import Any

from zendyn.schema import RunError

from .netns import Lab

__all__ = ["ROUTER_PORT", "lab_hosts", "run_across"]

ROUTER_PORT = 7447
CLI = [sys.executable, "-m", "zendyn.actors.cli"]


def lab_hosts(workers: Mapping[str, int]) -> list[str]:
    """The lab's hosts for a layout: the router, the driver, then the worker hosts."""
    return ["router", "driver", *workers]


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


def run_across(
    lab: Lab, run: str, workers: Mapping[str, int], args: Sequence[str], timeout: float = 300
) -> dict[str, Any]:
    """Start the router and the workers of `workers` (host -> count) in `lab`, drive run
    `run` with `zendyn run ARGS` on the driver host, and return its JSON summary."""
    router = f"tcp/{lab.address('router')}:{ROUTER_PORT}"
    proc = lab.popen(
        "router", [*CLI, "router", "--listen", router], stdout=subprocess.PIPE, text=True
    )
    _wait_line(proc, "zendyn router", 30)
    for host, count in workers.items():
        for i in range(count):
            lab.popen(host, [
                *CLI, "worker", "--run", run, "--id", f"{host}-w{i}", "--host", host,
                "--connect", router, "--listen", f"tcp/{lab.address(host)}:0",
            ], stdin=subprocess.DEVNULL)  # fmt: skip
    driver = [
        "ip", "netns", "exec", lab.namespace("driver"), *CLI, "run", "--run", run,
        "--workers", "0", "--expect-workers", str(sum(workers.values())),
        "--connect", router, "--listen", f"tcp/{lab.address('driver')}:0", "--json", "-", *args,
    ]  # fmt: skip
    done = subprocess.run(driver, capture_output=True, text=True, timeout=timeout, check=False)
    if done.returncode != 0:
        msg = f"the driver exited {done.returncode}: {done.stderr.strip()[-2000:]}"
        raise RunError(msg)
    return dict(json.loads(done.stdout))
