"""Failure recovery with real processes and real signals: a worker killed or hung mid-run,
workers lost until none is left, and a chaos soak whose processes must keep a flat resident
memory. A router restarted and a link cut on namespace hosts are scenarios
(tests/scenarios/hosts-*.toml); the cores' recovery, fault by fault, is tests/test_local.py."""

from __future__ import annotations

import json
import os
import random
import re
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import CLI, children, local_workers
from zendyn.actors.data.keys import RunKeys
from zendyn.actors.data.transport import loopback_endpoint, open_session, zenoh_config
from zendyn.actors.data.wire import encode
from zendyn.actors.shells.fetch import fetch_constants
from zendyn.actors.shells.serving import constants_handler
from zendyn.schema import NodeId, RunError, build_schema, constant_values, load_robot


def _workers(driver: subprocess.Popen[bytes], count: int, timeout: float = 60) -> list[int]:
    """The PIDs of the driver's `count` local workers, once they are all started."""
    deadline = time.monotonic() + timeout
    while len(pids := local_workers(driver.pid)) < count:
        assert driver.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    return pids


def _check(summary: dict, tau_file: Path, ticks: int, torn_at: int | None = None) -> None:
    """Every tick exactly once, in order, and equal to Pinocchio; no malformed frame, but
    at the worker `torn_at` (a PID) when a fault may have cut frames in flight to it."""
    assert summary["completed"] == ticks
    saved = np.load(tau_file)
    assert (saved["tick"] == np.arange(ticks)).all()
    assert summary["max_abs_diff_pinocchio"] <= 1e-9
    torn = sum(w["malformed"] for w in summary["workers"] if w["pid"] == torn_at)
    assert summary["malformed_payloads"] == torn, summary["workers"]


def _streaming(
    proc: subprocess.Popen[bytes], tmp_path: Path, past: int = 0, timeout: float = 180
) -> int:
    """Wait until the run streams (its progress bar shows more than `past` delivered
    ticks); the count it shows."""
    deadline = time.monotonic() + timeout
    while not (
        shown := re.findall(r"\] (\d+)/\d+ ticks", (tmp_path / "stderr.txt").read_text())
    ) or (int(shown[-1]) <= past):
        assert proc.poll() is None and time.monotonic() < deadline, "the run never streamed"
        time.sleep(0.05)
    return int(shown[-1])


def _run(tmp_path: Path, *args: str) -> tuple[subprocess.Popen[bytes], Path, Path]:
    out, tau = tmp_path / "summary.json", tmp_path / "tau.npz"
    proc = subprocess.Popen([*CLI, "run", "--json", str(out), "--out", str(tau), "--quiet", "--progress", *args],
                            stderr=open(tmp_path / "stderr.txt", "w"))  # noqa: SIM115  # fmt: skip
    return proc, out, tau


def test_sigkill_of_a_random_worker_at_a_random_tick(tmp_path: Path) -> None:
    rng = random.Random(os.getpid())
    proc, out, tau = _run(
        tmp_path, "--ticks", "20000", "--batch", "4", "--workers", "3", "--placement", "balanced"
    )  # its actors move to the others
    victim = rng.choice(_workers(proc, 3))
    # a random tick, a while into the stream (chosen by count: a sleep after the first
    # delivery once outlasted the whole stream on a loaded machine)
    shown = _streaming(proc, tmp_path, past=rng.randrange(400, 8000))
    assert proc.poll() is None and shown < 20000, "the run ended before the fault"
    os.kill(victim, signal.SIGKILL)
    assert proc.wait(timeout=300) == 0, (tmp_path / "stderr.txt").read_text()[-3000:]
    s = json.loads(out.read_text())
    _check(s, tau, 20000)
    lost = [r for r in s["recoveries"] if r["event"] == "lost"]
    assert len(lost) == 1 and lost[0]["actors_moved"] > 0
    assert lost[0]["detected_after_ms"] is not None and lost[0]["recovered_after_ms"] > 0
    assert len(s["workers"]) == 2 and victim not in [w["pid"] for w in s["workers"]]


def test_a_lost_replica_leaves_its_batches_to_the_other_lanes(tmp_path: Path) -> None:
    """With `replicas`, a killed worker's lane goes; its batches in flight are replayed on
    the remaining lanes, every tick exactly once."""
    proc, out, tau = _run(tmp_path, "--ticks", "20000", "--batch", "4", "--placement", "replicas")
    victim = random.Random(os.getpid()).choice(_workers(proc, 3))
    _streaming(proc, tmp_path, past=2000)  # a while into the stream, by count (as above)
    assert proc.poll() is None, "the run ended before the fault"
    os.kill(victim, signal.SIGKILL)
    assert proc.wait(timeout=300) == 0, (tmp_path / "stderr.txt").read_text()[-3000:]
    s = json.loads(out.read_text())
    _check(s, tau, 20000)
    assert [r["event"] for r in s["recoveries"]] == ["lost"]
    assert len(s["workers"]) == 2 and all(w["actors"] == 474 for w in s["workers"])


def test_a_hung_worker_is_replaced_and_its_late_results_never_reach_the_sink(
    tmp_path: Path,
) -> None:
    proc, out, tau = _run(tmp_path, "--ticks", "40000", "--batch", "8", "--workers", "3")
    victim = _workers(proc, 3)[1]
    _streaming(proc, tmp_path, past=4000)
    assert proc.poll() is None, "the run ended before the fault"
    os.kill(victim, signal.SIGSTOP)
    try:
        time.sleep(4.0)  # longer than the lease (1.5 s): detected and re-placed meanwhile
    finally:
        os.kill(victim, signal.SIGCONT)  # it wakes with its old placement and queued frames
    assert proc.wait(timeout=300) == 0, (tmp_path / "stderr.txt").read_text()[-3000:]
    s = json.loads(out.read_text())
    # exactly once: nothing stale or doubled was delivered. The resumed worker may find a
    # link frame cut in flight while it was stopped (seen once: a zeroed header); its wire
    # check drops it, and only there may a malformed frame be counted
    _check(s, tau, 40000, torn_at=victim)
    lost = [r for r in s["recoveries"] if r["event"] == "lost"]
    assert lost and lost[0]["detected_after_ms"] is not None
    assert lost[0]["detected_after_ms"] < 10_000  # our lease, not Zenoh's default of 10 s
    print(f"hung worker detected after {lost[0]['detected_after_ms']:.0f} ms, "
          f"recovered after {lost[0]['recovered_after_ms']:.0f} ms")  # fmt: skip


def test_workers_lost_one_by_one_until_none_is_left(tmp_path: Path) -> None:
    """Two losses are survived; the third leaves no worker: the run names the ticks it could
    not complete, exits non-zero, and keeps the results it had."""
    # one batch in flight: 200,000 ticks then outlast the three faults (with 8 in flight a
    # faster run finished on its last worker before the third kill, which found it gone)
    proc, out, tau = _run(tmp_path, "--ticks", "200000", "--batch", "8", "--window", "1",
                          "--workers", "3", "--rejoin-timeout", "2")  # fmt: skip
    pids = _workers(proc, 3)
    _streaming(proc, tmp_path, past=2000)
    for pid in pids:
        assert proc.poll() is None, "the run ended before the faults"
        os.kill(pid, signal.SIGKILL)
        time.sleep(1.5)
    assert proc.wait(timeout=120) == 2
    err = (tmp_path / "stderr.txt").read_text().strip().splitlines()[-1]
    assert err.startswith("zendyn: error: run ") and "no worker left (lost: " in err
    assert "ticks not completed: " in err and not out.exists()
    saved = np.load(tau)  # what was delivered before: contiguous from tick 0
    assert len(saved["tick"]) > 0 and (saved["tick"] == np.arange(len(saved["tick"]))).all()


def _rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (FileNotFoundError, ProcessLookupError):  # gone before, or while, it was read
        return None
    return None


@pytest.mark.long
def test_a_chaos_soak_keeps_every_tick_and_a_flat_memory(tmp_path: Path) -> None:
    """100,000 ticks at batch 8 while --chaos kills three workers (replacements start):
    nothing lost, and no process's resident memory grows after its warm-up by 10% or more.

    Warm-up: a process's first third, and 2 s after every placement it lives through (the
    first, and each re-placement): a worker that takes a lost worker's actors allocates for
    them, and keeps that high-water mark (about +10-15% here); what must not grow is the
    memory between faults, tick after tick. Seed 32 puts the three faults at 20-38% of the
    batches, so every process that lives on has the run's last half, fault-free, to measure
    (seed 7's last fault at 62% left some runs too little of it once ticks got faster)."""
    proc, out, tau = _run(tmp_path, "--ticks", "100000", "--batch", "8", "--chaos", "3",
                          "--seed", "32", "--placement", "balanced")  # fmt: skip
    samples: dict[int, list[tuple[float, int]]] = {}
    replaced: list[float] = []  # when the driver published a new placement
    deadline = time.monotonic() + 600
    streamed = "100000/100000 ticks"  # the progress bar's end: then the summary is computed
    while proc.poll() is None and time.monotonic() < deadline:
        log = (tmp_path / "stderr.txt").read_text()
        if streamed in log:
            break
        if " ticks" in log:  # streaming (the first placement was taken), then every
            # re-placement: a worker lost, or a replacement joined (it takes actors)
            replaced += [time.monotonic()] * (1 + log.count("; placement ") - len(replaced))
        for pid in children(proc.pid):
            rss = _rss_kib(pid)
            if rss is not None:
                samples.setdefault(pid, []).append((time.monotonic(), rss))
        time.sleep(0.05)  # often enough for a process that lives a few seconds (a quiet hour)
    assert proc.wait(timeout=300) == 0, (tmp_path / "stderr.txt").read_text()[-3000:]
    s = json.loads(out.read_text())
    _check(s, tau, 100000)
    assert sum(r["event"] == "lost" for r in s["recoveries"]) >= 2  # a kill may hit a spare
    joined = [r for r in s["recoveries"] if r["event"] == "joined"]
    assert joined and all(r["actors_moved"] > 0 for r in joined)  # replacements take actors
    assert len(replaced) >= 3  # the first placement and two re-placements at least
    checked = 0
    for pid, series in samples.items():
        born, died = series[0][0], series[-1][0]
        lived = [t for t in replaced if born < t < died]
        warm_end = max(born + (died - born) / 3, lived[-1] + 2.0 if lived else 0.0)
        later = [rss for t, rss in series if t >= warm_end]
        if len(later) < 12:  # too short a life after its warm-up to say anything
            continue
        warm, end = np.median(later[:4]), np.median(later[-4:])
        assert end < 1.10 * warm, (pid, warm, end, [rss for _, rss in series])
        print(f"pid {pid}: {warm / 1024:.0f} -> {end / 1024:.0f} MiB over {len(later)} samples")
        checked += 1
    assert checked >= 2  # at least the driver and a worker that lived through the soak


def test_a_worker_asks_for_the_run_s_constants_until_they_are_served() -> None:
    """Just after the network changed, a query may find no queryable and end at once with
    no reply: the worker asks again, with a growing pause, instead of leaving its run (the
    run's queryable appears here 1 s after the worker first asked); a constant nobody
    serves is still a one-line error once its patience is spent."""
    schema = build_schema(load_robot("ur5"))
    ids = tuple(n.id for n in schema.nodes if n.kind.name == "FG")
    values = constant_values(schema)
    keys = RunKeys("late1")
    replies = {keys.node(i): encode("late1", 0, values[i][None]) for i in ids}
    endpoint = loopback_endpoint()
    with (
        open_session(zenoh_config(listen=[endpoint])) as server,
        open_session(zenoh_config(connect=[endpoint])) as session,
    ):
        known: dict[NodeId, np.ndarray] = {}
        t0 = time.monotonic()
        assert not list(session.get(keys.nodes("FG"), timeout=5.0))  # no queryable: no reply
        assert time.monotonic() - t0 < 2.5  # and at once, not after its timeout
        timer = threading.Timer(1.0, lambda: server.declare_queryable(
            keys.nodes("FG"), constants_handler(keys, "FG", replies)))  # fmt: skip
        timer.start()
        got = fetch_constants(session, keys, schema, known, ids)
        timer.join()
        assert set(got) == set(ids)
        assert all(np.array_equal(got[i], values[i]) for i in ids)
        t0 = time.monotonic()
        with pytest.raises(RunError, match=r"constants not served by the run: \['H/1'") as e:
            fetch_constants(session, keys, schema, known, (NodeId.parse("H/1"),), patience=1.0)
        assert "the run's driver not seen (no token); linked to 1 Zenoh peer(s)" in str(e.value)
        assert 1.0 <= time.monotonic() - t0 < 8.0
