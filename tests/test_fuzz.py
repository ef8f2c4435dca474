"""A flood of malformed messages during a real run, on every key that a worker, the driver
and a dashboard read: random bytes, truncated and oversized frames, wrong magic, run id,
shapes and tick counts, ticks off the batch grid, non-finite values, stale placement tags,
JSON of wrong types, nulls and huge numbers. The run completes, every tick equals
Pinocchio, no process dies or is lost, the counters account for every message, and no
process grows by more than 50 MB (the dashboard: beyond what it grows by recording)."""

from __future__ import annotations

import json
import random
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import zenoh
from conftest import CLI, children
from zendyn.actors.credentials import run_config
from zendyn.actors.hosting import host
from zendyn.actors.keys import RunKeys
from zendyn.actors.placement import place
from zendyn.actors.transport import loopback_endpoint
from zendyn.actors.wire import encode
from zendyn.schema import build_schema, load_robot

RUN, BATCH, TICKS, WORKERS = "fuzz1", 16, 160_000, ("w0", "w1", "w2")
ROUNDS = 60  # of every generator on every key: over 10,000 messages in all


def frames(run: str, shape: tuple[int, ...], ticks_last: bool) -> list[Callable[[], bytes]]:
    """Generators of malformed frames for a key that expects `shape` per tick."""

    def good(first: int = 0, count: int = BATCH, of: tuple[int, ...] = shape) -> bytes:
        values = np.zeros((*of, count) if ticks_last else (count, *of))
        return encode(run, first, values, ticks_last=ticks_last)

    def non_finite() -> bytes:
        values = np.full((*shape, BATCH) if ticks_last else (BATCH, *shape), np.nan)
        return encode(run, 0, values, ticks_last=ticks_last)

    return [
        lambda: random.randbytes(random.randrange(0, 300)),
        lambda: good()[: random.randrange(1, len(good()))],  # truncated
        lambda: good() + random.randbytes(64),  # oversized
        lambda: b"XXXX" + good()[4:],  # wrong magic
        lambda: encode("other-run", 0, np.zeros((BATCH, *shape))),  # another run's
        lambda: good(of=(*shape, 2)),  # wrong shape
        lambda: good(first=3),  # off the batch grid
        lambda: good(count=BATCH + 1),  # more ticks than a batch
        non_finite,
    ]


def json_garbage() -> list[Callable[[], bytes]]:
    """Generators of malformed JSON control messages."""
    values: list[object] = [None, "x", -1, 2**80, 1e308, [], {}, [1, 2], {"a": None}]
    return [
        lambda: random.randbytes(random.randrange(0, 200)),
        lambda: json.dumps({"version": random.choice(values), "pid": 1, "actors": 3}).encode(),
        lambda: json.dumps({"version": 9, "workers": None, "nodes": {}}).encode(),
        lambda: json.dumps({"version": 99, "workers": ["w0"], "nodes": {"w0": ["c/9/9"]}}).encode(),
        lambda: json.dumps(random.choice(values)).encode(),
        lambda: b'{"version": 1e999, "time": NaN}',
        lambda: json.dumps({"time": 1.0, "frames": "many"}).encode(),
        lambda: json.dumps({"worker": "w0", "groups": [[None]]}).encode(),
    ]


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return 0.0


def test_a_flood_of_malformed_messages_changes_nothing(tmp_path: Path) -> None:
    random.seed(17)
    schema = build_schema(load_robot("ur5"))
    keys, n = RunKeys(RUN), schema.n
    placement = place(schema, WORKERS)
    # the keys each reader subscribes to, and the malformed messages for them
    to_workers: dict[str, list[tuple[str, Callable[[], bytes]]]] = {}
    for w in WORKERS:
        hosting = host(schema, placement, w, "link")
        to_workers[w] = [
            (keys.link(channel.split(":", 1)[1], w), make)
            for channel, fields in hosting.inputs.items()
            for make in frames(RUN, (sum(f.width for f in fields),), ticks_last=True)
        ]
    to_driver = [(keys.link(w, "sink"), make) for w in WORKERS for make in frames(RUN, (1,), True)]
    to_driver += [(keys.ready(w), make) for w in WORKERS for make in json_garbage()]
    to_all_workers = [(keys.placement, make) for make in json_garbage()]
    to_all_workers += [(keys.stop, lambda: random.randbytes(random.randrange(0, 40)))]
    shapes = {"q": (n,), "dq": (n,), "ddq": (n,), "fext": (n, 6), "QD/1": ()}
    to_dashboard = [
        (f"{keys.root}/{k}", make)
        for k, shape in shapes.items()
        for make in frames(RUN, shape, False)
    ]
    to_dashboard += [(keys.telemetry("w0"), make) for make in frames(RUN, (5,), False)]
    to_dashboard += [
        (keys.telemetry("w0", part), make)
        for part in ("counters", "layout")
        for make in json_garbage()
    ]
    to_dashboard += [(f"{keys.root}/QD/99", lambda: encode(RUN, 0, np.zeros(BATCH)))]

    endpoint = loopback_endpoint()
    out = tmp_path / "run.json"
    run = subprocess.Popen(
        [*CLI, "run", "--run", RUN, "--listen", endpoint, "--ticks", str(TICKS), "--batch",
         str(BATCH), "--json", str(out), "--quiet"],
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
        sent = {"workers": 0, "driver": 0, "all workers": 0, "dashboard": 0}
        with zenoh.open(conf) as fuzz:
            block = zenoh.CongestionControl.BLOCK
            stale = keys.link("src", "w0")
            for _ in range(ROUNDS):
                for reader, targets in (
                    ("workers", [t for w in WORKERS for t in to_workers[w]]),
                    ("driver", to_driver),
                    ("all workers", to_all_workers),
                    ("dashboard", to_dashboard),
                ):
                    for key, make in targets:
                        fuzz.put(key, make(), congestion_control=block)
                        sent[reader] += 1
                frame = encode(RUN, 0, np.zeros((6, BATCH)), ticks_last=True)
                fuzz.put(stale, frame, attachment=b"0", congestion_control=block)  # stale tag
                sent["workers"] += 1
            assert sum(sent.values()) >= 10_000, sent
            assert run.poll() is None, "the run ended before the flood did: make it longer"
        time.sleep(3.0)  # the flood worked through (it waits in the readers' queues)
        assert run.poll() is None, "the run ended before the flood was worked through"
        after = {pid: rss_mb(pid) for pid in pids | {dash.pid}}
        flood_s = time.monotonic() - flood_began
        assert run.wait(timeout=300) == 0, (tmp_path / "run.err").read_text()[-2000:]
        assert dash.wait(timeout=120) == 0
        done = dash.stdout.read()
    finally:
        for proc in (run, dash):
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    summary = json.loads(out.read_text())
    assert summary["completed"] == TICKS and summary["recoveries"] == []
    assert summary["max_abs_diff_pinocchio"] <= 1e-9 * 1e3
    assert sorted(w["id"] for w in summary["workers"]) == list(WORKERS)
    # every message accounted for, by its readers
    workers_malformed = sum(w["malformed"] for w in summary["workers"])
    assert summary["stale_results"] == ROUNDS  # the frames with an old placement tag
    assert workers_malformed == sent["workers"] - ROUNDS
    by_kind = summary["malformed_control"]
    sinks = ROUNDS * len(WORKERS) * len(frames(RUN, (1,), True))
    assert summary["malformed_payloads"] - workers_malformed == sinks
    assert by_kind.get("ready", 0) == sent["driver"] - sinks
    per_worker = [w["malformed_control"] for w in summary["workers"]]
    each = ROUNDS * len(to_all_workers)
    assert [c.get("placement", 0) + c.get("stop", 0) for c in per_worker] == [each] * 3
    rejected = int(done.split(", ")[1].split()[0])
    assert rejected == sent["dashboard"], done
    grown = {pid: after[pid] - before[pid] for pid in pids}  # the driver and workers
    assert max(grown.values()) <= 50, grown
    recording = (before[dash.pid] - quiet) / 4.0 * flood_s  # at its pace without a flood
    assert after[dash.pid] - before[dash.pid] - recording <= 50, (quiet, before, after)
