"""A flood of malformed messages during a real run, on every key that a worker, the driver
and a dashboard read: random bytes, truncated and oversized frames, wrong magic, run id,
shapes and tick counts, ticks off the batch grid, non-finite values, stale placement tags,
JSON of wrong types, nulls and huge numbers. The run completes, every tick equals
Pinocchio, no process dies or is lost, the counters account for every message, and no
process grows by more than 50 MB (the dashboard: beyond what it grows by recording)."""

from __future__ import annotations

import json
import random
import signal
import subprocess
import time
from pathlib import Path

import pytest
import zenoh
from conftest import CLI, children, until
from zendyn.actors.core.placement import place
from zendyn.actors.data.keys import RunKeys
from zendyn.actors.data.transport import loopback_endpoint
from zendyn.actors.shells.credentials import run_config
from zendyn.deploy.lab.fuzz import flood
from zendyn.schema import build_schema, load_robot

RUN, BATCH, TICKS, WORKERS = "fuzz1", 16, 5_000_000, ("w0", "w1", "w2")  # stopped by SIGINT
ROUNDS = 60  # of every generator on every key: over 10,000 messages in all


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return 0.0


def _judged(session: zenoh.Session) -> tuple[int, int]:
    """The stale and malformed frames the run's workers have counted so far (@stats)."""
    stats = [json.loads(r.ok.payload.to_bytes()) for r in
             session.get(RunKeys(RUN).stats(), timeout=10.0) if r.ok is not None]  # fmt: skip
    return sum(s["stale"] for s in stats), sum(s["malformed"] for s in stats)


@pytest.mark.long
def test_a_flood_of_malformed_messages_changes_nothing(tmp_path: Path) -> None:
    schema = build_schema(load_robot("ur5"))
    messages = flood(schema, place(schema, WORKERS), RUN, BATCH)
    count = ROUNDS * len(messages.round())

    endpoint = loopback_endpoint()
    out = tmp_path / "run.json"
    run = subprocess.Popen(
        [*CLI, "run", "--run", RUN, "--listen", endpoint, "--ticks", str(TICKS), "--batch",
         str(BATCH), "--placement", "balanced", "--json", str(out), "--quiet"],
        stderr=(tmp_path / "run.err").open("w"),
    )  # fmt: skip
    dash = subprocess.Popen(
        [*CLI, "dashboard", "--run", RUN, "--connect", endpoint, "--save", str(tmp_path / "d.rrd"),
         "--no-robot"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert dash.stdout is not None
        assert any(line.startswith("dashboard ready") for line in dash.stdout)
        time.sleep(1.0)
        pids = children(run.pid) | {run.pid}
        quiet = rss_mb(dash.pid)  # the dashboard grows with what it records: its own pace
        time.sleep(4.0)
        before = {pid: rss_mb(pid) for pid in pids | {dash.pid}}
        flood_began = time.monotonic()
        run_file = run_config(RUN)  # a session with the run's credentials
        assert run_file is not None
        conf = zenoh.Config.from_file(str(run_file))
        with zenoh.open(conf) as fuzz:
            messages.send(fuzz, random.Random(17), count)
            assert count >= 10_000, count
            assert run.poll() is None, "the run ended before the flood did: make it longer"
            # the flood worked through the workers' queues (a sleep of 3 s fell 2 short of
            # 60 stale frames once, in the suite on two busy cores)
            until(lambda: _judged(fuzz) == (messages.sent["stale"], messages.sent["to_workers"]),
                  "the workers to have judged every frame of the flood", 120.0)  # fmt: skip
        time.sleep(1.0)
        after = {pid: rss_mb(pid) for pid in pids | {dash.pid}}
        assert run.poll() is None, (tmp_path / "run.err").read_text()[-2000:]
        flood_s = time.monotonic() - flood_began
        run.send_signal(signal.SIGINT)  # it stops gently: what it sent completes, is checked
        assert run.wait(timeout=300) == 130, (tmp_path / "run.err").read_text()[-2000:]
        assert dash.wait(timeout=120) == 0
        done = dash.stdout.read()
    finally:
        for proc in (run, dash):
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    summary = json.loads(out.read_text())
    assert summary["stopped_early"] and summary["recoveries"] == []
    assert 0 < summary["completed"] < TICKS and summary["completed"] % BATCH == 0
    assert summary["max_abs_diff_pinocchio"] <= 1e-9 * 1e3
    assert sorted(w["id"] for w in summary["workers"]) == list(WORKERS)
    # every message accounted for, by its readers
    want, sent = messages.expected(len(WORKERS)), messages.sent
    assert summary["stale_results"] == want["stale_results"] == ROUNDS
    assert summary["malformed_payloads"] == want["malformed_payloads"]
    assert sum(w["malformed"] for w in summary["workers"]) == sent["to_workers"]
    assert summary["malformed_control"].get("ready", 0) == want["malformed_ready"]
    per_worker = [w["malformed_control"] for w in summary["workers"]]
    each = want["malformed_control_per_worker"]
    assert [c.get("placement", 0) + c.get("stop", 0) for c in per_worker] == [each] * 3
    rejected = int(done.split(", ")[1].split()[0])
    assert rejected == sent["to_dashboard"], done
    grown = {pid: after[pid] - before[pid] for pid in pids}  # the driver and workers
    assert max(grown.values()) <= 50, grown
    recording = (before[dash.pid] - quiet) / 4.0 * flood_s  # at its pace without a flood
    assert after[dash.pid] - before[dash.pid] - recording <= 50, (quiet, before, after)
