"""The object schema: only non-zero objects, computed levels, typed references, keys."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from zendyn.schema import NodeId, build_schema, load_robot
from zendyn.schema.analysis.summary import level_violations, paper_counts, schema_summary
from zendyn.schema.model import build
from zendyn.schema.model.robot import robots_root


@pytest.mark.parametrize("n", range(1, 13))
def test_serial_revolute_chain_has_the_papers_counts(random_robot, n: int) -> None:
    schema = build_schema(random_robot(n, seed=n, kinds=("revolute", "continuous")))
    counts, paper = schema.counts(), paper_counts(n)
    assert counts["dA"] == paper["N1"] == n * (n + 1) // 2
    assert counts["ddA"] == paper["N2"] == sum(k * (k + 1) // 2 for k in range(1, n + 1))
    assert counts["m"] == paper["N2"]  # s <= j <= k
    assert counts["c"] == sum(k * k * (k + 1) // 2 for k in range(1, n + 1))
    for kind in ("H", "A", "QG", "QF", "M", "C", "Q", "QD"):
        assert counts[kind] == n


def test_paper_examples() -> None:
    assert paper_counts(6) == {"N1": 21, "N2": 56}
    assert paper_counts(7) == {"N1": 28, "N2": 84}
    assert build_schema(load_robot("panda")).counts()["ddA"] == 84


def test_prismatic_proximal_second_derivatives_do_not_exist(random_robot) -> None:
    robot = random_robot(7, seed=11)
    schema = build_schema(robot)
    assert robot.prismatic.any()
    for node in schema.nodes:
        if node.kind.name == "ddA":
            k, i, j = node.id.index
            assert not robot.prismatic[i - 1] and i <= j <= k
    expected = sum(
        sum(len(path) - a for a, i in enumerate(path) if not robot.prismatic[i - 1])
        for path in (robot.supports(k) for k in range(1, robot.n + 1))
    )
    assert schema.counts()["ddA"] == expected


def test_tree_derivatives_exist_only_for_ancestors(random_robot) -> None:
    robot = random_robot(8, seed=5, tree=True, kinds=("revolute",))
    assert len(set(robot.parents)) < robot.n  # a real branch
    schema = build_schema(robot)
    for node in schema.nodes:
        if node.kind.name == "dA":
            k, s = node.id.index
            assert s in robot.supports(k)
        if node.kind.name == "m":
            s, j, k = node.id.index
            assert {s, j} <= set(robot.supports(k))
    depth_sum = sum(len(robot.supports(k)) for k in range(1, robot.n + 1))
    assert schema.counts()["dA"] == depth_sum < robot.n * (robot.n + 1) // 2


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_levels_are_computed_from_the_dependencies(name: str) -> None:
    schema = build_schema(load_robot(name))
    for node in schema.nodes:
        inputs = node.input_ids()
        expected = 0 if not inputs else 1 + max(schema.node(i).depth for i in inputs)
        assert node.depth == expected
    assert level_violations(schema) == []
    summary = schema_summary(schema)
    paper = {row["level"]: row for row in summary["paper_level_summary"]}
    # level II starts at depth 1 (A_01 reads q) and III ends where IV starts
    assert paper["II"]["depths"][0] == 1
    assert paper["III"]["depths"][1] < paper["IV"]["depths"][0]
    assert summary["paper_levels"] == {
        "q": "0", "dq": "0", "ddq": "0", "fext": "0", "base": "0", "H": "I", "FG": "I",
        "A": "II", "dA": "II", "ddA": "II", "dAH": "III", "m": "III", "c": "III",
        "QG": "III", "QF": "III", "M": "IV", "C": "IV", "Mddq": "IV", "dqCdq": "IV",
        "Q": "IV", "QD": "IV",
    }  # fmt: skip


def test_nodes_list_inputs_before_consumers_and_reference_typed_ids() -> None:
    schema = build_schema(load_robot("ur5"))
    seen: set[NodeId] = set()
    for node in schema.nodes:
        for role, ids in zip(node.kind.roles, node.inputs, strict=True):
            for i in ids:
                assert isinstance(i, NodeId) and i in seen and i.kind in role.kinds
        seen.add(node.id)


def test_keys_follow_the_key_space() -> None:
    schema = build_schema(load_robot("ur5"))
    keys = {node.id.key("run1") for node in schema.nodes}
    assert "zendyn/run1/dA/3/2" in keys
    assert "zendyn/run1/c/1/2/3/4" in keys
    assert "zendyn/run1/q" in keys
    assert len(keys) == len(schema.nodes)


def test_schema_is_immutable() -> None:
    schema = build_schema(load_robot("ur5"))
    node = schema.nodes[20]
    with pytest.raises(dataclasses.FrozenInstanceError):
        node.depth = 0  # type: ignore[misc]
    with pytest.raises(TypeError):
        schema.by_id[node.id] = node  # type: ignore[index]
    array = next(v for n in schema.nodes for v in n.params.values())
    with pytest.raises(ValueError, match="read-only"):
        array[...] = 0
    assert not schema.robot.axes.flags.writeable


def test_ops_are_counted_per_node_and_summed() -> None:
    schema = build_schema(load_robot("ur5"))
    total = schema.ops()
    assert total.mul == sum(n.ops.mul for n in schema.nodes if not n.kind.constant)
    c = [n for n in schema.nodes if n.kind.name == "c"]
    assert all(n.ops.mul == 12 and n.ops.add == 11 for n in c)
    # far below the classic 4x4 Lagrange-Euler count (about 66,000 mul for n = 6)
    assert total.mul < 66_000 / 5


def test_gravity_must_be_three_finite_numbers() -> None:
    from zendyn.schema import InputError

    with pytest.raises(InputError, match="gravity"):
        build_schema(load_robot("ur5"), gravity=(0, 0))
    with pytest.raises(InputError, match="gravity"):
        build_schema(load_robot("ur5"), gravity=(0, 0, np.nan))


def test_a_slow_build_says_so_while_it_runs_and_the_summary_says_how_long(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(build, "BUILD_NOTICE_S", 0.0)  # every build is "slow"
    schema = build_schema(load_robot("ur5"))
    err = capsys.readouterr().err.splitlines()
    assert err == [
        "zendyn: building the schema of ur5 (6 links): a large tree takes seconds",
        f"zendyn: schema of ur5 built: 491 nodes in {schema.build_seconds:.1f} s",
    ]
    summary = schema_summary(schema)
    assert summary["nodes"] == len(schema.nodes) == 491
    assert summary["build_seconds"] == round(schema.build_seconds, 3) > 0
    monkeypatch.undo()
    build_schema(load_robot("ur5"))
    assert capsys.readouterr().err == ""  # a quick build says nothing


def test_a_mimic_joint_is_listed_and_adds_no_node_kind() -> None:
    robot = load_robot(robots_root() / "panda_description/urdf/panda.urdf")
    summary = schema_summary(build_schema(robot))
    assert (summary["dof"], summary["links"], len(summary["joints"])) == (8, 9, 8)
    assert summary["mimic"] == [{"joint": "panda_finger_joint2", "follows": "panda_finger_joint1",
                                 "multiplier": 1.0, "offset": 0.0}]  # fmt: skip
    assert set(summary["counts"]) == set(schema_summary(build_schema(load_robot("ur5")))["counts"])
    assert not summary["level_violations"]
