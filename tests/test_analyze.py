"""`zendyn analyze` and zendyn.schema.analysis.parallelism: work, span, the paper's matrix analysis
from explicit information graphs, list schedules, and the plots read back."""

from __future__ import annotations

import itertools
import math
import subprocess
from pathlib import Path

import pytest
from conftest import CLI, zendyn_json
from PIL import Image
from rerun.chunk import RrdReader
from zendyn.schema import build_schema, load_robot
from zendyn.schema.analysis.parallelism import (
    Dag,
    closed_form,
    graph_figures,
    list_schedule,
    matmat_graph,
    matvec_graph,
    schema_dag,
    slowdowns,
)


@pytest.mark.parametrize("n", [2, 3, 4, 6, 7, 8])
def test_matrix_graphs_match_the_paper_where_it_is_exact(n: int) -> None:
    """The graphs count what is really computed: n² products and n(n-1) additions per
    mat-vec (the paper's T1 = 2n² counts n more), p = n² (n³), and a cascade of
    ceil(log2 n) addition steps after one multiplication step (the paper: 1 + log2 n)."""
    mv, mm = graph_figures(matvec_graph(n), n), graph_figures(matmat_graph(n), n)
    assert (mv["T1"], mv["p"], mv["Tp"]) == (2 * n * n - n, n * n, 1 + math.ceil(math.log2(n)))
    assert (mm["T1"], mm["p"], mm["Tp"]) == (n * (2 * n * n - n), n**3, mv["Tp"])
    assert mv["Sp"] == pytest.approx(mv["T1"] / mv["Tp"]) and mv["Ep"] == pytest.approx(
        mv["Sp"] / mv["p"]
    )
    paper = closed_form("matvec", n)
    assert paper["T1"] == 2 * n * n and paper["p"] == n * n
    assert paper["Ep"] == pytest.approx(2 / (1 + math.log2(n)))  # (14) with (13) and p = n²
    if n & (n - 1) == 0:  # a power of two: the cascade is exactly log2 n deep
        assert mv["Tp"] == paper["Tp"] and mm["Tp"] == closed_form("matmat", n)["Tp"]


def test_list_schedule_on_a_known_graph() -> None:
    """A fork of four unit tasks, then a join: 1 + 4/p + 1 steps on p processors."""
    order = ("a", "b1", "b2", "b3", "b4", "c")
    inputs = {
        "a": (),
        "b1": ("a",),
        "b2": ("a",),
        "b3": ("a",),
        "b4": ("a",),
        "c": ("b1", "b2", "b3", "b4"),
    }
    dag = Dag(order, dict.fromkeys(order, 1.0), inputs, dict.fromkeys(order, "x"))
    assert [list_schedule(dag, p)["makespan"] for p in (1, 2, 4, 8)] == [6, 4, 3, 3]
    assert list_schedule(dag, 2)["speedup"] == pytest.approx(6 / 4)


@pytest.mark.parametrize("robot", ["ur5", "panda"])
def test_schedules_and_the_level_that_slows_down_most(robot: str) -> None:
    schema = build_schema(load_robot(robot))
    dag = schema_dag(schema)
    work = sum(n.ops.total for n in schema.nodes if n.kind.computed and not n.kind.constant)
    spans = [list_schedule(dag, p) for p in (1, 2, 4, 8, 1000)]
    assert spans[0]["makespan"] == work
    assert all(a["makespan"] >= b["makespan"] for a, b in itertools.pairwise(spans))
    critical = max(dag.finish_times().values())
    assert spans[-1]["makespan"] == pytest.approx(critical)  # enough processors: the span
    for s in spans:  # Graham: list scheduling is within 2x of the optimum
        assert s["makespan"] <= work / s["processors"] + critical
    for entry in slowdowns(dag, [1, 2, 4]):
        slow = entry["slowdown"]
        assert max(slow, key=slow.get) == "III"  # the paper's conclusion, checked


def test_analyze_json_contract_and_plots(tmp_path: Path) -> None:
    a = zendyn_json("analyze", "--robot", "ur5", "--processors", "1", "2", "4", "--json", "-",
                    "--rerun-save", str(tmp_path / "a.rrd"), "--png", str(tmp_path / "a.png"))  # fmt: skip
    for key in ("work", "span", "levels", "matvec", "matmat", "schedule"):
        assert key in a
    assert a["work"] == 8412 + 6878 and 0 < a["span"] < a["work"]
    assert a["parallelism"] == pytest.approx(a["work"] / a["span"])
    assert sum(lv["work"] for lv in a["levels"]) == a["work"]
    assert all({"level", "work", "span", "nodes"} <= set(lv) for lv in a["levels"])
    for m in a["matvec"] + a["matmat"]:
        assert {"n", "p", "T1", "Tp", "Sp", "Ep"} <= set(m)
    assert {m["n"] for m in a["matvec"]} == {4, 6}
    assert [e["processors"] for e in a["schedule"]] == [1, 2, 4]
    assert all({"processors", "makespan", "speedup", "efficiency"} <= set(e) for e in a["schedule"])
    assert a["slowest_level"] == {"1": "III", "2": "III", "4": "III"}
    paths = {str(c.entity_path) for c in RrdReader(tmp_path / "a.rrd").stream()}
    assert {"/schedule/speedup", "/levels/work", "/schedule/slowdown/III"} <= paths
    with Image.open(tmp_path / "a.png") as image:
        assert (
            image.size[0] > 1000 and len(image.convert("L").getcolors(maxcolors=1 << 16) or ()) > 10
        )


def test_measured_speedup_beside_the_prediction() -> None:
    a = zendyn_json(
        "analyze", "--robot", "ur3", "--processors", "1", "2", "--measure", "1", "2", "--json", "-"
    )
    runs = a["measured"]
    assert [r["workers"] for r in runs] == [1, 2] and runs[0]["speedup"] == 1.0
    assert all(r["ticks_per_s"] > 0 and r["predicted_speedup"] >= 1.0 for r in runs)


def test_analyze_refuses_bad_counts() -> None:
    done = subprocess.run(
        [*CLI, "analyze", "--processors", "0"], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 2 and "counts >= 1" in done.stderr and done.stderr.count("\n") == 1
