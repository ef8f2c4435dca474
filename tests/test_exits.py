"""Clean exits: SIGTERM or SIGINT to a zendyn process ends everything it started (workers,
the Rerun viewer, routers and namespace hosts of a scenario) within 10 s, and no listener
of its tree is left; a run stopped so still writes its checked summary."""

from __future__ import annotations

import json
import os
import selectors
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import CLI, children, listening, running
from zendyn.actors.data.transport import free_port
from zendyn.deploy.lab.netns import _namespaces

ROOT = Path(__file__).resolve().parent.parent
EXIT_WITHIN_S = 10.0


def _wait_for(proc: subprocess.Popen[bytes], marker: bytes, timeout: float) -> bytes:
    """Read `proc`'s stderr until `marker` appears; returns what was read."""
    assert proc.stderr is not None
    seen = b""
    sel = selectors.DefaultSelector()
    sel.register(proc.stderr, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout
    while marker not in seen:
        assert time.monotonic() < deadline, f"no {marker!r} within {timeout} s: {seen[-2000:]!r}"
        assert proc.poll() is None, f"exited early ({proc.returncode}): {seen[-2000:]!r}"
        if sel.select(timeout=0.5):
            seen += os.read(proc.stderr.fileno(), 65536)
    return seen


def _ends_everything(proc: subprocess.Popen[bytes], sig: signal.Signals) -> tuple[set, set]:
    """Send `sig` to `proc` alone; assert that it and every process it started are gone
    within EXIT_WITHIN_S; returns the tree and its listeners as they were before."""
    tree = children(proc.pid)
    sockets = listening(tree)
    sent = time.monotonic()
    proc.send_signal(sig)
    proc.wait(timeout=EXIT_WITHIN_S + 20)
    while running(tree) and time.monotonic() - sent < EXIT_WITHIN_S:
        time.sleep(0.1)
    took = time.monotonic() - sent
    left = running(tree)
    assert not left, f"{sig.name}: processes of the tree left after {took:.1f} s: {left}"
    assert took <= EXIT_WITHIN_S, f"{sig.name}: the tree took {took:.1f} s to end"
    assert proc.returncode == (143 if sig == signal.SIGTERM else 130)
    return tree, sockets


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_to_run_with_the_dashboard_ends_workers_viewer_and_listeners(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, sig: signal.Signals
) -> None:
    for var in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME"):
        monkeypatch.setenv(var, str(tmp_path / var.lower()))
    port = free_port()
    out, summary = tmp_path / "tau.npz", tmp_path / "run.json"
    cmd = [*CLI, "run", "--dashboard", "--port", str(port), "--ticks", "400000", "--batch", "1",
           "--progress", "--out", str(out), "--json", str(summary)]  # fmt: skip
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)  # fmt: skip
    try:
        _wait_for(proc, b"ticks", timeout=120)  # the progress bar: the run streams
        time.sleep(1.0)
        tree, sockets = _ends_everything(proc, sig)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert len(tree) >= 6, tree  # driver, 3 workers, the dashboard, its viewer
    assert ("127.0.0.1", port) in sockets, sockets
    assert not listening(tree)
    assert out.is_file(), "what was computed before the signal is written (--out)"
    # the run stopped gently: the batches in flight completed, every tick checked
    ran, ticks = json.loads(summary.read_text()), np.load(out)["tick"]
    assert ran["stopped_early"] and 0 < ran["completed"] < ran["ticks"] == 400_000
    assert ticks.tolist() == list(range(ran["completed"]))
    assert ran["max_abs_diff_pinocchio"] <= 1e-9 * 1e3


def test_sigterm_to_a_lab_scenario_ends_its_router_workers_and_namespaces(tmp_path: Path) -> None:
    if os.geteuid() != 0:
        pytest.skip("namespace hosts need root")
    before = set(_namespaces())
    # the library's three-host scenario, long enough to be under way when the signal comes
    library = (ROOT / "tests" / "scenarios" / "hosts-three.toml").read_text()
    scenario = tmp_path / "hosts-three-long.toml"
    scenario.write_text(library.replace("ticks = 3000", "ticks = 3000000"))
    proc = subprocess.Popen([*CLI, "scenario", "run", str(scenario)], stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        # the scenario, the router, 3 workers and the driver on its host (ip netns exec)
        while len(children(proc.pid)) < 6 or not set(_namespaces()) - before:
            assert time.monotonic() < deadline and proc.poll() is None, "no lab came up"
            time.sleep(0.2)
        time.sleep(1.0)  # the driver places the workers and streams
        tree, _ = _ends_everything(proc, signal.SIGTERM)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert len(tree) >= 5, tree  # scenario, router, 3 workers (and the driver)
    assert set(_namespaces()) <= before, "the lab's namespaces are removed"
