"""The Rerun dashboard of a real run, read back with Rerun's own reader."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest
from conftest import CLI, zendyn_json
from rerun.chunk import RrdReader
from zendyn.actors.core.placement import place
from zendyn.actors.data.transport import loopback_endpoint
from zendyn.dashboards.recorder import RecentLatencies
from zendyn.dashboards.timeline import ROW, WIDTH, Firing, critical_path
from zendyn.schema import Schema, build_schema, load_robot
from zendyn.schema.model.robot import robots_root


@pytest.fixture(autouse=True)
def _rerun_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Keep Rerun's files (and analytics) out of the home folder."""
    for var in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME"):
        monkeypatch.setenv(var, str(tmp_path / var.lower()))


def columns(chunk: Any) -> dict[str, list]:
    """A chunk's columns as lists (log_time aside: not needed, not convertible)."""
    table = chunk.to_record_batch()
    return {
        f.name: table.column(f.name).to_pylist()
        for f in table.schema
        if not pa.types.is_timestamp(f.type)
    }


def read(path: Path) -> dict[str, dict[str, list]]:
    """entity path -> column name -> every value logged (rows of all chunks, in order)."""
    out: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path.startswith("/__"):  # the recording's own properties
            continue
        for name, values in columns(chunk).items():
            out[chunk.entity_path][name] += values
    return out


def by_tick(path: Path) -> dict[str, dict[int, dict[str, Any]]]:
    """entity path -> tick -> column name -> the value logged there (one row per tick)."""
    out: dict[str, dict[int, dict[str, Any]]] = defaultdict(lambda: defaultdict(dict))
    for chunk in RrdReader(str(path)).stream():
        got = columns(chunk)
        for at, tick in enumerate(got.get("tick", ())):
            row = out[chunk.entity_path][tick]
            row.update({name: values[at] for name, values in got.items()})
    return out


def check_timeline(rrd: Path, schema: Schema, workers: list[str], policy: str) -> int:
    """Every batch's timeline: one bar per group firing, each on the row of the worker that
    fired it (the placement's), its edges at the firing's start and end, and each depth's
    window equal to the level latency logged from the same spans. Returns the batches."""
    rows = by_tick(rrd)
    placement = place(schema, workers, policy)
    hosted = {
        w: Counter((str(i.kind), schema.node(i).depth) for i in placement.hosted(w))
        for w in workers
    }
    for tick, bar in rows["/timeline/firings"].items():
        lane = sorted(set(bar["worker"]))
        fired = {w: Counter() for w in lane}
        for w, kind, depth, count in zip(bar["worker"], bar["kind"], bar["depth"], bar["count"],
                                         strict=True):  # fmt: skip
            fired[w][(kind, depth)] += count
        assert fired == {w: hosted[w] for w in lane}, tick  # each hosted node fired once
        if not placement.lanes:
            assert lane == workers
        total = max(bar["published_ms"])
        for at, (centre, half) in enumerate(
            zip(bar["Boxes2D:centers"], bar["Boxes2D:half_sizes"], strict=True)
        ):
            assert centre[1] == workers.index(bar["worker"][at]) * ROW
            start, end = bar["start_ms"][at], bar["end_ms"][at]
            assert centre[0] - half[0] == pytest.approx(start / total * WIDTH, abs=1e-3)
            if (end - start) / total * WIDTH > 2.0:  # wider than the narrowest bar drawn
                assert centre[0] + half[0] == pytest.approx(end / total * WIDTH, abs=1e-3)
        for d in set(bar["depth"]):
            at = [i for i, depth in enumerate(bar["depth"]) if depth == d]
            window = max(bar["published_ms"][i] for i in at) - max(
                bar["available_ms"][i] for i in at
            )
            (logged,) = rows[f"/latency/level/{d}"][tick]["Scalars:scalars"]
            assert window == pytest.approx(logged, abs=1e-6), (tick, d)
    return len(rows["/timeline/firings"])


def test_recording_of_a_run(tmp_path: Path) -> None:
    rrd, ticks, batch = tmp_path / "run.rrd", 400, 8
    summary = zendyn_json("run", "--robot", "ur5", "--ticks", str(ticks), "--batch", str(batch),
                          "--placement", "balanced", "--rerun-save", str(rrd), "--json", "-",
                          "--quiet")  # fmt: skip
    data = read(rrd)
    schema = build_schema(load_robot("ur5"))
    graph = data["/schema/graph"]
    (ids,) = graph["GraphNodes:node_ids"]
    (edges,) = graph["GraphEdges:edges"]
    assert sorted(ids) == sorted(str(n.id) for n in schema.nodes)
    assert len(edges) == sum(len(n.input_ids()) for n in schema.nodes)
    assert {(e["first"], e["second"]) for e in edges} == {
        (str(s), str(n.id)) for n in schema.nodes for s in n.input_ids()
    }
    (positions,) = graph["GraphNodes:positions"]
    depth = {str(n.id): n.depth for n in schema.nodes}
    assert all(x == depth[i] * 200.0 for i, (x, _y) in zip(ids, positions, strict=True))  # by level
    batches = ticks // batch
    for level in summary["levels"]:
        series = data[f"/latency/level/{level['level']}"]
        values = np.concatenate(series["Scalars:scalars"])
        assert len(series["tick"]) == batches == len(values)
        assert np.percentile(values, 50) == pytest.approx(level["p50_ms"], rel=1e-9)
        assert np.percentile(values, 99) == pytest.approx(level["p99_ms"], rel=1e-9)
    rows = by_tick(rrd)
    for level in summary["levels"]:  # the windows' p50/p99 from the first batch on
        d = level["level"]
        p50 = np.concatenate(data[f"/latency/window/p50/{d}"]["Scalars:scalars"])
        assert len(p50) == batches and p50[0] == data[f"/latency/level/{d}"]["Scalars:scalars"][0]
        ms = [r["Scalars:scalars"][0] for _, r in sorted(rows[f"/latency/level/{d}"].items())]
        for p in (50, 99):  # each over the 50 batches up to its own, as numpy has it
            got = [r["Scalars:scalars"][0]
                   for _, r in sorted(rows[f"/latency/window/p{p}/{d}"].items())]  # fmt: skip
            want = [np.percentile(ms[max(0, i - 49) : i + 1], p) for i in range(len(ms))]
            assert got == pytest.approx(want, rel=1e-9, abs=1e-12)
    tick_ms = {t: r["Scalars:scalars"][0] for t, r in rows["/latency/tick"].items()}
    assert len(tick_ms) == batches
    for t, total in tick_ms.items():  # queueing + the DAG = the tick latency
        parts = (rows[f"/latency/tick/{p}"][t]["Scalars:scalars"][0] for p in ("queueing", "dag"))
        assert sum(parts) == pytest.approx(total, abs=1e-6) and total >= 0
    assert check_timeline(rrd, schema, ["w0", "w1", "w2"], "balanced") == batches
    groups = data["/schema/groups"]
    (group_ids,) = groups["GraphNodes:node_ids"]
    expected = defaultdict(list)
    for n in schema.nodes:
        expected[f"{n.id.kind}@{n.depth}"].append(n)
    assert group_ids == list(expected)  # one graph node per (kind, depth) group
    (keys,) = groups["keys"]
    assert keys == [" ".join(n.id.key(summary["run"]) for n in ns) for ns in expected.values()]
    (radii,) = groups["GraphNodes:radii"]
    sizes = [len(ns) for ns in expected.values()]
    assert all((a < b) == (sa < sb) for a, sa in zip(radii, sizes, strict=True)
               for b, sb in zip(radii, sizes, strict=True))  # fmt: skip
    latest = groups["latest_compute_ms"][-1]
    computed = [ns[0].kind.computed and not ns[0].kind.constant for ns in expected.values()]
    assert all(np.isfinite(ms) == c for ms, c in zip(latest, computed, strict=True))
    for s in range(1, 7):
        ours = np.concatenate(data[f"/tau/zendyn/{s}"]["Scalars:scalars"])
        theirs = np.concatenate(data[f"/tau/pinocchio/{s}"]["Scalars:scalars"])
        assert len(ours) == len(theirs) == ticks
        assert np.max(np.abs(ours - theirs)) < 1e-9
    assert any(k.startswith("/actors/compute/") for k in data) and "/actors/critical_path" in data
    assert all(f"/frames/link{k}" in data for k in range(1, 7))  # frames from the run's A_0k
    for name in schema.robot.joint_names:  # the URDF's geometry, driven by the run's q
        assert len(data[f"/robot/joints/{name}"]["tick"]) == ticks
    assert "/hosting" in data and os.path.getsize(rrd) > 10_000


def test_timeline_of_lanes(tmp_path: Path) -> None:
    """With replicas, each batch is one worker's: its timeline has that worker's bars only."""
    rrd, ticks, batch = tmp_path / "lanes.rrd", 320, 16
    zendyn_json("run", "--robot", "ur5", "--ticks", str(ticks), "--batch", str(batch),
                "--workers", "2", "--placement", "replicas", "--rerun-save", str(rrd),
                "--json", "-", "--quiet")  # fmt: skip
    schema = build_schema(load_robot("ur5"))
    assert check_timeline(rrd, schema, ["w0", "w1"], "replicas") == ticks // batch


def test_critical_path_walks_back_through_the_latest_inputs() -> None:
    """From the firing published last, back through the latest one out before each one's
    inputs were all there; a firing out later than that does not count."""

    def firing(name: str, available: float, published: float) -> Firing:
        return Firing("w0", 0, name, (1,), 1, "III", available, available, published, published)

    a, b = firing("a", 0.0, 1.0), firing("b", 0.5, 1.5)
    c, late = firing("c", 1.6, 3.0), firing("late", 0.0, 2.5)
    d = firing("d", 3.0, 4.0)
    assert critical_path([late, a, d, c, b]) == [d, c, b]
    assert critical_path([]) == []


@pytest.mark.long
def test_a_dashboard_that_fell_behind_reads_no_corrupt_message(tmp_path: Path) -> None:
    """Paused mid-run (as a busy or profiled process is), the dashboard then works through
    its backlog. Samples kept past their callback read overwritten payloads here (72-90
    "bad magic" spans, one for every 1-7 batches drawn); copied in the callback, a few in a
    thousand still arrive corrupt from zenoh 1.10 (0-6 in 700-2,400 batches, with either
    congestion control): rejected and counted, never drawn."""
    endpoint = loopback_endpoint()
    run = subprocess.Popen(
        [*CLI, "run", "--run", "behind1", "--listen", endpoint, "--ticks", "60000", "--batch",
         "16", "--placement", "balanced", "--quiet"], stderr=subprocess.DEVNULL,
    )  # fmt: skip
    dash = subprocess.Popen(
        [*CLI, "dashboard", "--run", "behind1", "--connect", endpoint, "--save",
         str(tmp_path / "d.rrd"), "--no-robot"], stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert dash.stdout is not None
        assert any(line.startswith("dashboard ready") for line in dash.stdout)
        # paused three times while the run streams (its 60,000 ticks take about 7 s here;
        # pauses after its end added 5 s to the test and nothing to what it checks)
        time.sleep(1.0)
        for _ in range(3):
            dash.send_signal(signal.SIGSTOP)
            time.sleep(1.5)
            dash.send_signal(signal.SIGCONT)
            time.sleep(0.5)
        assert run.wait(timeout=300) == 0
        assert dash.wait(timeout=300) == 0
        done = dash.stdout.read()
    finally:
        for proc in (run, dash):
            if proc.poll() is None:
                proc.send_signal(signal.SIGCONT)
                proc.kill()
                proc.wait()
    batches, rejected = (int(part.split()[0]) for part in done.split(": ")[1].split(", "))
    assert batches > 0 and rejected <= 0.02 * batches, done


def test_a_mimic_joint_is_drawn_where_the_joint_it_follows_puts_it(tmp_path: Path) -> None:
    """Panda's hand from its URDF: 8 coordinates, 9 links; the second finger (a mimic of the
    first, multiplier 1, its axis the opposite) moves as the first does, mirrored, and its
    link's frame A_0,9 is logged from the run like every other."""
    rrd, ticks = tmp_path / "hand.rrd", 64
    urdf = robots_root() / "panda_description/urdf/panda.urdf"
    done = subprocess.run([*CLI, "run", "--robot", str(urdf), "--ticks", str(ticks), "--batch",
                           "8", "--rerun-save", str(rrd), "--json", os.devnull],
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    data = read(rrd)
    first, second = (data[f"/robot/joints/panda_finger_joint{j}"] for j in (1, 2))
    # on a failure, the dashboard's own account: its batches and the messages it refused
    said = [line for line in done.stdout.splitlines() + done.stderr.splitlines()
            if "dashboard" in line or "malformed" in line]  # fmt: skip
    assert first["tick"] == second["tick"] == list(range(ticks)), said
    a, b = (np.array(j["Transform3D:translation"])[:, 0] for j in (first, second))
    assert np.ptp(a[:, 1]) > 1e-3  # the finger moves
    assert np.allclose(b[:, 1], -a[:, 1]) and np.allclose(b[:, [0, 2]], a[:, [0, 2]])
    assert all(f"/frames/link{k}" in data for k in range(1, 10))


def test_window_percentiles_are_numpys_over_the_latest_batches() -> None:
    """The level windows' p50/p99 (kept sorted as batches come and go) equal numpy's over
    the latest `size` values, with ties and before the window is full."""
    rng = np.random.default_rng(5)
    values = np.concatenate([rng.exponential(2.0, 300), np.full(40, 0.5), rng.random(200)])
    rng.shuffle(values)
    window = RecentLatencies(50)
    for at, ms in enumerate(values.tolist()):
        window.add(ms)
        recent = values[max(0, at - 49) : at + 1]
        for p in (0, 50, 99, 100):
            assert window.percentile(p) == pytest.approx(np.percentile(recent, p), rel=1e-12)
    assert len(window.sorted) == 50
