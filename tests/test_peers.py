"""`zendyn bench --peers dask,ray`: the same schema on Dask and Ray, for real, in a
loopback-only network namespace, results equal to the reference."""

from __future__ import annotations

import subprocess
import tempfile
from pathlib import Path

import numpy as np
from conftest import CLI, zendyn_json
from zendyn.actors.peers.tasks import NodeTasks
from zendyn.actors.trajectory import make_trajectory
from zendyn.schema import Evaluator, build_schema, load_robot

ENGINES = {"zendyn", "dask", "ray", "reference", "pinocchio"}


def test_node_tasks_one_call_per_node_equal_the_reference() -> None:
    schema = build_schema(load_robot("panda"))
    tasks = NodeTasks(schema)
    q = make_trajectory(schema.robot, "random", 5, seed=3).slice(0, 5)
    values = tasks.sources(*q)
    for node in tasks.nodes:
        values[node] = tasks.evaluate(node, *(values[i] for i in tasks.inputs(node)))
    tau = np.stack([values[i] for i in tasks.sink], axis=-1)
    assert np.array_equal(tau, Evaluator(schema)(*q).tau)  # the same kernels: bit for bit


def test_peer_benchmark_in_a_loopback_namespace(random_robot) -> None:
    before = set(Path(tempfile.gettempdir()).glob("zendyn-peers-*"))
    urdf = str(random_robot(3, seed=5).urdf)  # a small chain (64 actors) keeps the test short
    r = zendyn_json(
        "bench", "--robot", urdf, "--workers", "2", "--batches", "1,8", "--seconds", "0.3",
        "--peers", "dask,ray", "--json", "-", timeout=900,
    )  # fmt: skip
    assert {(e["engine"], e["batch"]) for e in r["peers"]} == {
        (e, b) for e in ENGINES for b in (1, 8)
    }
    for e in r["peers"]:
        assert e["ticks_per_s"] > 0 and 0 < e["latency_ms"]["p50"] <= e["latency_ms"]["p99"]
    assert {(m["engine"], m["mode"]) for m in r["peer_modes"]} == {
        ("dask", "tasks"), ("ray", "actors"), ("ray", "compiled")}  # fmt: skip
    assert r["peers_equal_reference"] and r["peers_max_abs_diff_reference"] <= 1e-12
    assert r["peer_setting"]["interfaces"] == ["lo"]  # nothing but loopback where they ran
    assert set(r["peer_ratios"]) == ENGINES - {"zendyn"}
    assert set(Path(tempfile.gettempdir()).glob("zendyn-peers-*")) == before  # Ray's files gone


def test_an_unknown_peer_is_one_line_exit_2() -> None:
    out = subprocess.run([*CLI, "bench", "--peers", "spark"], capture_output=True, text=True)
    assert out.returncode == 2 and "unknown engine spark" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
