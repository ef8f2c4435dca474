"""Element granularity: level IV's products as the paper's information graphs. The results
stay those of the node schema (and Pinocchio's); the emerged levels deepen."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import random_state, zendyn_json
from zendyn.schema import Evaluator, InputError, build_schema, load_robot
from zendyn.schema.analysis.crosscheck import max_rel_diff, pinocchio_dynamics
from zendyn.schema.model.products import cascade_levels


def _depth(schema) -> int:
    return max(n.depth for n in schema.nodes)


@pytest.mark.parametrize("robot", ["ur5", "panda", "so101", "kinova"])
def test_element_schema_equals_the_node_schema_and_pinocchio(robot: str) -> None:
    r = load_robot(robot)
    node, element = build_schema(r), build_schema(r, granularity="element")
    for ticks in (7, 200):  # both plan layouts (kernel per kind, and view-split groups)
        q, dq, ddq, fext = random_state(r, seed=ticks, ticks=ticks)
        a, b = Evaluator(node)(q, dq, ddq, fext), Evaluator(element)(q, dq, ddq, fext)
        assert np.max(np.abs(a.tau - b.tau)) <= 1e-12 * max(1.0, np.max(np.abs(a.tau)))
        assert np.max(np.abs(a.coriolis - b.coriolis)) <= 1e-12 * max(
            1.0, np.max(np.abs(a.coriolis))
        )
        assert max_rel_diff(b.tau, pinocchio_dynamics(element, q, dq, ddq, fext).tau) <= 1e-9


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 7, 8])
def test_cascades_deepen_the_levels_by_log2_n(n: int, random_robot) -> None:
    """One actor per scalar product, pairwise adders: the quadratic form's path gains two
    cascades of L = ceil(log2 n) levels and two product levels in place of one object.
    Revolute joints: every entry of [C_s] can be non-zero, so the products do the node
    form's work (with a prismatic joint the node form skips [C_s]'s zeros, products not)."""
    r = random_robot(n, seed=n, kinds=("revolute", "continuous"))
    node, element = build_schema(r), build_schema(r, granularity="element")
    levels = cascade_levels(n)
    assert levels == max(1, int(np.ceil(np.log2(n))))
    assert _depth(element) - _depth(node) == 2 * levels + 1
    kinds = [k.name for k in element.kinds().values()]
    assert {"Mp", "Cp", "qp", f"Ms{levels}", f"Cs{levels}", f"qs{levels}"} <= set(kinds)
    assert "Mddq" not in kinds and "dqCdq" not in kinds
    count = {k: sum(1 for x in element.nodes if x.kind.name == k) for k in ("Mp", "Cp", "qp")}
    assert count == {"Mp": n * n, "Cp": n**3, "qp": n * n}
    ops = lambda s: sum(x.ops.mul for x in s.nodes), lambda s: sum(x.ops.add for x in s.nodes)
    assert [f(element) for f in ops] == [f(node) for f in ops]  # the same work, spread out
    q, dq, ddq, fext = random_state(r, seed=n, ticks=20)
    assert (
        max_rel_diff(
            Evaluator(element)(q, dq, ddq, fext).tau, Evaluator(node)(q, dq, ddq, fext).tau
        )
        <= 1e-12
    )


def test_a_run_at_element_granularity_and_the_schema_command() -> None:
    s = zendyn_json("run", "--robot", "panda", "--granularity", "element", "--workers", "2",
                    "--ticks", "300", "--json", "-")  # fmt: skip
    assert s["completed"] == 300 and s["max_abs_diff_pinocchio"] <= 1e-9
    assert s["max_abs_diff_reference"] <= 1e-11
    node_levels = {lv["level"] for lv in zendyn_json("run", "--robot", "panda", "--workers", "2",
                                                      "--ticks", "100", "--json", "-")["levels"]}  # fmt: skip
    assert max(lv["level"] for lv in s["levels"]) == max(node_levels) + 2 * cascade_levels(7) + 1
    schema = zendyn_json("schema", "--robot", "panda", "--granularity", "element", "--json")
    assert schema["depth"] == max(node_levels) + 2 * cascade_levels(7) + 1
    a = zendyn_json(
        "analyze",
        "--robot",
        "panda",
        "--granularity",
        "element",
        "--processors",
        "1",
        "--json",
        "-",
    )
    assert (
        a["work"]
        == zendyn_json("analyze", "--robot", "panda", "--processors", "1", "--json", "-")["work"]
    )


def test_unknown_granularity_is_refused() -> None:
    with pytest.raises(InputError, match="granularity must be one of node, element"):
        build_schema(load_robot("ur3"), granularity="atom")
