"""A lab of hosts on one machine: Linux network namespaces joined by a bridge.

Each named host is a namespace with its own loopback and one interface `eth0` (a veth
pair into a hub namespace that holds the bridge), addressed 10.77.0.<i>/24. Nothing touches
the machine's own namespace, so the lab's traffic never leaves it. Needs root and iproute2.

    with Lab(["router", "h1", "h2"]) as lab:
        proc = lab.popen("h1", ["zendyn", "worker", ...])
        lab.address("router")        # "10.77.0.1"
        lab.set_link("h2", up=False) # cut h2 off (and heal it again with up=True)

Closing the lab ends the processes it started (by PID), then any other process left in
its namespaces (all started inside them by this lab's own processes), then removes them.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import subprocess
import time
from collections.abc import Sequence
from typing import Any

from zendyn.schema import ZendynError

__all__ = ["Lab", "sweep"]

SUBNET = "10.77.0"
_NAME = re.compile(r"^zd(\d+)x[0-9a-f]+-")


def _ip(*args: str, namespace: str | None = None) -> None:
    cmd = ["ip", *args] if namespace is None else ["ip", "netns", "exec", namespace, "ip", *args]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        msg = f"{' '.join(cmd)}: {done.stderr.strip() or done.returncode}"
        raise ZendynError(msg)


def _namespaces() -> list[str]:
    out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, check=False)
    return [line.split()[0] for line in out.stdout.splitlines() if line.strip()]


def _pids(namespace: str) -> list[int]:
    out = subprocess.run(
        ["ip", "netns", "pids", namespace], capture_output=True, text=True, check=False
    )
    return [int(p) for p in out.stdout.split()]


def _remove(namespace: str) -> None:
    """End what runs in `namespace` (TERM, then KILL after 5 s) and delete it."""
    deadline = time.monotonic() + 5.0
    sent = signal.SIGTERM
    while pids := _pids(namespace):
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, sent)
        time.sleep(0.05)
        if time.monotonic() > deadline:
            sent = signal.SIGKILL
    subprocess.run(["ip", "netns", "del", namespace], capture_output=True, check=False)


def sweep() -> list[str]:
    """Remove the namespaces of labs whose process is gone (a crashed test); returns them."""
    gone = []
    for ns in _namespaces():
        m = _NAME.match(ns)
        if m and not os.path.exists(f"/proc/{m.group(1)}"):
            _remove(ns)
            gone.append(ns)
    return gone


class Lab:
    """Hosts as network namespaces on one bridge (see the module docstring)."""

    def __init__(self, hosts: Sequence[str]) -> None:
        if shutil.which("ip") is None or os.geteuid() != 0:
            msg = "a namespace lab needs root and iproute2 (apt-get install iproute2)"
            raise ZendynError(msg)
        if len(set(hosts)) != len(hosts) or not 0 < len(hosts) < 250:
            msg = f"lab hosts must be 1 to 249 distinct names, got {list(hosts)}"
            raise ZendynError(msg)
        self.hosts = list(hosts)
        self.tag = f"zd{os.getpid()}x{os.urandom(2).hex()}"
        self.hub = f"{self.tag}-hub"
        self.processes: list[subprocess.Popen[Any]] = []
        self._made: list[str] = []

    @classmethod
    def attach(cls, tag: str, hosts: Sequence[str]) -> Lab:
        """A handle on a lab another process made (to cut links, start processes on its
        hosts); closing it ends only what it started, never the namespaces."""
        lab = cls.__new__(cls)
        lab.hosts, lab.tag, lab.hub = list(hosts), tag, f"{tag}-hub"
        lab.processes, lab._made = [], []
        return lab

    def namespace(self, host: str) -> str:
        return f"{self.tag}-{host}"

    def address(self, host: str) -> str:
        return f"{SUBNET}.{self.hosts.index(host) + 1}"

    def __enter__(self) -> Lab:
        try:
            self._create()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _create(self) -> None:
        sweep()
        for ns in [self.hub, *map(self.namespace, self.hosts)]:
            _ip("netns", "add", ns)
            self._made.append(ns)
            _ip("link", "set", "lo", "up", namespace=ns)
        _ip("link", "add", "br0", "type", "bridge", namespace=self.hub)
        _ip("link", "set", "br0", "up", namespace=self.hub)
        for i, host in enumerate(self.hosts):
            ns, port = self.namespace(host), f"v{i}"
            _ip("link", "add", port, "type", "veth", "peer", "name", "eth0", "netns", ns,
                namespace=self.hub)  # fmt: skip
            _ip("link", "set", port, "master", "br0", namespace=self.hub)
            _ip("link", "set", port, "up", namespace=self.hub)
            _ip("addr", "add", f"{self.address(host)}/24", "dev", "eth0", namespace=ns)
            _ip("link", "set", "eth0", "up", namespace=ns)

    def popen(self, host: str, cmd: Sequence[str], **kwargs: Any) -> subprocess.Popen[Any]:
        """Start `cmd` on `host` (in its namespace); the lab ends it when it closes."""
        proc = subprocess.Popen(["ip", "netns", "exec", self.namespace(host), *cmd], **kwargs)
        self.processes.append(proc)
        return proc

    def set_link(self, host: str, up: bool) -> None:
        """Cut `host` off the bridge (`up=False`) or restore it, as a pulled cable would."""
        port = f"v{self.hosts.index(host)}"
        _ip("link", "set", port, "up" if up else "down", namespace=self.hub)

    def close(self) -> None:
        for proc in self.processes:
            if proc.poll() is None:
                proc.terminate()
        deadline = time.monotonic() + 5.0
        for proc in self.processes:
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for ns in reversed(self._made):
            _remove(ns)
        self._made.clear()
