"""`zendyn bench --peers dask,ray,dora`: the same schema on Dask, Ray and dora-rs, for
real, in a loopback-only network namespace, results equal to the reference."""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest
from conftest import CLI, zendyn_json
from zendyn.actors.core.hosting import SINK, SOURCE
from zendyn.actors.data.trajectory import make_trajectory
from zendyn.actors.peers.dora_engine import dataflow_yaml
from zendyn.actors.peers.dora_flow import DRIVER, Flow
from zendyn.actors.peers.tasks import NodeTasks
from zendyn.schema import Evaluator, build_schema, load_robot

ENGINES = {"zendyn", "dask", "ray", "dora", "reference", "pinocchio"}


def test_node_tasks_one_call_per_node_equal_the_reference() -> None:
    schema = build_schema(load_robot("panda"))
    tasks = NodeTasks(schema)
    q = make_trajectory(schema.robot, "random", 5, seed=3).slice(0, 5)
    values = tasks.sources(*q)
    for node in tasks.nodes:
        values[node] = tasks.evaluate(node, *(values[i] for i in tasks.inputs(node)))
    tau = np.stack([values[i] for i in tasks.sink], axis=-1)
    assert np.array_equal(tau, Evaluator(schema)(*q).tau)  # the same kernels: bit for bit


@pytest.mark.long
def test_peer_benchmark_in_a_loopback_namespace(
    random_robot, monkeypatch: pytest.MonkeyPatch
) -> None:
    # a temporary folder of its own (tests beside it use /tmp), with a short path: Ray puts
    # Unix sockets under it, whose paths may have 107 characters at most
    tmp = Path(tempfile.mkdtemp(prefix="zp"))
    monkeypatch.setenv("TMPDIR", str(tmp))
    urdf = str(random_robot(3, seed=5).urdf)  # a small chain (64 actors) keeps the test short
    semaphores = set(Path("/dev/shm").glob("sem.*"))  # no other test makes any
    r = zendyn_json(
        "bench", "--robot", urdf, "--workers", "2", "--batches", "1,8", "--seconds", "0.3",
        "--placement", "balanced,replicas",  # dora's two modes: auto is tests/test_bench.py's
        "--peers", "dask,ray,dora", "--telemetry-pairs", "1", "--json", "-", timeout=900,
    )  # fmt: skip
    assert {(e["engine"], e["batch"]) for e in r["peers"]} == {
        (e, b) for e in ENGINES for b in (1, 8)
    }
    for e in r["peers"]:
        assert e["ticks_per_s"] > 0 and 0 < e["latency_ms"]["p50"] <= e["latency_ms"]["p99"]
    assert {(m["engine"], m["mode"]) for m in r["peer_modes"]} == {
        ("dask", "tasks"), ("ray", "actors"), ("ray", "compiled"), ("dora", "balanced"),
        ("dora", "replicas")}  # fmt: skip
    assert r["peers_equal_reference"] and r["peers_max_abs_diff_reference"] <= 1e-12
    assert r["peer_setting"]["interfaces"] == ["lo"]  # nothing but loopback where they ran
    assert set(r["peer_ratios"]) == ENGINES - {"zendyn"}
    same = {(e["engine"], e["mode"], e["batch"]) for e in r["peer_same_placement"]}
    assert same == {("dora", m, b) for m in ("balanced", "replicas") for b in (1, 8)}
    assert not list(tmp.glob("zendyn-peers-*"))  # Ray's files gone
    # dora's semaphores went with the namespace's own /dev/shm (128 pairs a run before)
    assert set(Path("/dev/shm").glob("sem.*")) <= semaphores
    shutil.rmtree(tmp)


def test_a_dora_dataflow_is_the_placements_links(tmp_path: Path) -> None:
    schema = build_schema(load_robot("ur5"))
    for mode in ("balanced", "replicas"):
        flow = Flow(schema, 3, mode)
        nodes = {n["id"]: n for n in flow.nodes()}
        assert set(nodes) == {DRIVER, "w0", "w1", "w2"}
        for node in nodes.values():  # every input is an output of the node it names
            for source in node["inputs"].values():
                sender, output = source.split("/")
                assert output in nodes[sender]["outputs"]
        for w in flow.names:  # each worker reads the links its zendyn hosting reads
            hosting = flow.hosting(w)
            senders = {c.sender for c in hosting.wiring.channels}
            assert {s.split("/")[0] for s in nodes[w]["inputs"].values()} == {
                DRIVER if s == SOURCE else s for s in senders
            }
            assert ("to_sink" in nodes[w]["outputs"]) == any(
                d.receiver == SINK for d in hosting.outputs
            )
        served = [flow.serving(b) for b in range(6)]
        if mode == "replicas":  # the whole schema on each, batches dealt round robin
            assert served == [["w0"], ["w1"], ["w2"], ["w0"], ["w1"], ["w2"]]
            assert all(
                len(flow.placements[w].hosted(w)) == len(flow.placements["w0"].hosted("w0"))
                for w in flow.names
            )
        else:
            assert all(s == ["w0", "w1", "w2"] for s in served)
        text = dataflow_yaml(flow, tmp_path / "d.json", tmp_path / "out.json",
                             {"window": 4, "batches": "1", "seconds": 0.1})  # fmt: skip
        assert text.count("  - id: ") == 4 and "queue_policy: backpressure" in text


def test_an_unknown_peer_is_one_line_exit_2() -> None:
    out = subprocess.run([*CLI, "bench", "--peers", "spark"], capture_output=True, text=True)
    assert out.returncode == 2 and "unknown engine spark" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
