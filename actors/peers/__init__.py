"""Peer engines (Dask, Ray, dora-rs) running the same schema, for `zendyn bench --peers`.

They run in a child process inside a network namespace that has only a loopback
interface (Ray binds the machine's routable address even when told 127.0.0.1), with their
temporary files, Ray's `~/.ray` included, in a folder removed afterwards. Install them
with `pip install zendyn[peers]`. A part of the shells' layer (docs/architecture.md): they
may import the schema and the runtime, never the dashboards, the lab, deployment or the
command line.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from zendyn.schema import Schema, ZendynError

from ..data.description import describe

__all__ = ["PEERS", "check_engines", "installed", "measure_peers"]

PEERS = ("dask", "ray", "dora")
DISTRIBUTIONS = {
    "dask": "distributed",
    "ray": "ray",
    "dora": "dora-rs",
}  # engine -> the package it needs
TIMEOUT_S = 1800.0  # the whole peer measurement, at most


def check_engines(engines: list[str]) -> None:
    """Raise a one-line error for an engine name zendyn cannot run, or a missing extra."""
    unknown = sorted(set(engines) - set(PEERS))
    if unknown:
        msg = f"--peers: unknown engine {', '.join(unknown)} (known: {', '.join(PEERS)})"
        raise ZendynError(msg)
    for engine in engines:
        if installed(DISTRIBUTIONS[engine]) is None:
            package = DISTRIBUTIONS[engine]
            msg = f"--peers {engine}: {package} is not installed (pip install zendyn[peers])"
            raise ZendynError(msg)


def installed(distribution: str) -> str | None:
    """The installed version of `distribution`, None if it is not installed."""
    try:
        return importlib.metadata.version(distribution)
    except importlib.metadata.PackageNotFoundError:
        return None


def _isolated() -> list[str]:
    """The command prefix that runs a command in a fresh loopback-only network namespace,
    with a /dev/shm of its own: what the engines leave there (dora's semaphores, 128 pairs a
    run of the peers' tests, and Ray's object store) goes with the namespace."""
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        msg = "--peers needs unshare (util-linux) and ip (iproute2) for a loopback-only namespace"
        raise ZendynError(msg)
    user = [] if os.geteuid() == 0 else ["--map-root-user"]
    inside = 'mount -t tmpfs -o mode=1777 tmpfs /dev/shm && ip link set lo up && exec "$@"'
    return ["unshare", "--net", "--mount", *user, "--", "sh", "-c", inside, "sh"]


def measure_peers(
    schema: Schema,
    engines: list[str],
    workers: int,
    batches: tuple[int, ...],
    window: int,
    seconds: float,
) -> dict[str, Any]:
    """Every peer engine at every batch size, measured in a loopback-only namespace:
    `rows` (one per engine, mode and batch), `interfaces` seen there and `versions`."""
    check_engines(engines)
    with tempfile.TemporaryDirectory(prefix="zendyn-peers-") as tmp:
        folder = Path(tmp)
        (folder / "description.json").write_text(json.dumps(describe(schema)))
        out, log = folder / "peers.json", folder / "peers.log"
        cmd = [
            *_isolated(), sys.executable, "-m", "zendyn.actors.peers", "--folder", tmp,
            "--engines", ",".join(engines), "--workers", str(workers),
            "--batches", ",".join(map(str, batches)), "--window", str(window),
            "--seconds", str(seconds),
        ]  # fmt: skip
        env = {**os.environ, "HOME": tmp, "TMPDIR": tmp, "RAY_TMPDIR": tmp}
        env |= {"RAY_USAGE_STATS_ENABLED": "0", "DASK_TEMPORARY_DIRECTORY": tmp}
        with log.open("w") as sink:
            child = subprocess.Popen(
                cmd, stdout=sink, stderr=subprocess.STDOUT, env=env, cwd=tmp,
                start_new_session=True,
            )  # fmt: skip
            try:
                code = child.wait(timeout=TIMEOUT_S)
            except subprocess.TimeoutExpired:
                code = None
            finally:
                _end_group(child.pid)
        if code != 0 or not out.is_file():
            lines = [ln for ln in log.read_text(errors="replace").splitlines() if ln.strip()]
            why = lines[-1] if lines else f"exit code {code}"
            if code is None:
                why = f"timed out after {TIMEOUT_S:.0f} s"
            msg = f"peer benchmark ({', '.join(engines)}) failed: {why}"
            raise ZendynError(msg)
        results: dict[str, Any] = json.loads(out.read_text())
    return results


def _end_group(pgid: int) -> None:
    """End what is left of the process group the peer child leads (its own helpers)."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, signal.SIGKILL)
