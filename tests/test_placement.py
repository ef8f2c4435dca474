"""Placement: deterministic, balanced, by level, from a file, and refusals."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from zendyn.actors.core.placement import Placement, actors, place
from zendyn.schema import NodeId, ZendynError, build_schema, load_robot

SCHEMA = build_schema(load_robot("ur5"))


def test_every_actor_is_placed_once_and_deterministically() -> None:
    a = place(SCHEMA, ["w2", "w0", "w1"])
    b = place(SCHEMA, ["w0", "w1", "w2"])
    assert a == b
    assert set(a.assign) == {n.id for n in actors(SCHEMA)}
    assert not any(i.kind in ("q", "H", "FG", "base") for i in a.assign)


@pytest.mark.parametrize("workers", [1, 2, 3, 5])
def test_balanced_by_operation_count(workers: int) -> None:
    p = place(SCHEMA, [f"w{i}" for i in range(workers)])
    loads = [sum(SCHEMA.node(i).ops.total for i in p.hosted(w)) for w in p.workers]
    assert max(loads) - min(loads) <= max(n.ops.total for n in SCHEMA.nodes) + 1


def test_level_policy_puts_one_paper_level_per_worker() -> None:
    p = place(SCHEMA, ["a", "b", "c"], "level")
    for w in p.workers:
        assert len({SCHEMA.node(i).paper_level for i in p.hosted(w)}) == 1


def test_placement_file_rules_first_match_wins(tmp_path: Path) -> None:
    path = tmp_path / "p.json"
    rules = [
        {"match": "A/1", "worker": 2},
        {"match": "level:II", "worker": 0},
        {"match": "c", "worker": 1},
    ]
    path.write_text(json.dumps({"rules": rules}))
    p = place(SCHEMA, ["a", "b", "c"], str(path))
    assert p.assign[NodeId("A", (1,))] == "c"
    assert p.assign[NodeId("A", (2,))] == "a" and p.assign[NodeId("ddA", (3, 1, 2))] == "a"
    assert all(w == "b" for i, w in p.assign.items() if i.kind == "c")


def test_json_round_trip() -> None:
    p = place(SCHEMA, ["a", "b"], version=4)
    assert Placement.from_json(p.to_json()) == p


def test_refusals(tmp_path: Path) -> None:
    with pytest.raises(ZendynError, match="no live worker"):
        place(SCHEMA, [])
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"rules": [{"match": "c", "worker": 7}]}))
    with pytest.raises(ZendynError, match=r"7 names no live worker \(live: 0, 1\)"):
        place(SCHEMA, ["a", "b"], str(bad))
    with pytest.raises(
        ZendynError, match="expected balanced, level, replicas, lanes:K, host:FILE or a placement"
    ):
        place(SCHEMA, ["a"], "fastest")
    with pytest.raises(ZendynError, match="lanes:K needs a whole number K >= 1"):
        place(SCHEMA, ["a"], "lanes:0")


def test_host_rules_pin_actors_to_hosts_and_balance_the_rest(tmp_path: Path) -> None:
    """`host:FILE` (TOML table, first match wins): level III on host b's two workers,
    balanced between them; the rest spread over all workers of every host."""
    rules = tmp_path / "hosts.toml"
    rules.write_text('"QD/*" = "a"\n"level:III" = "b"\n')
    hosts = {"w0": "a", "w1": "b", "w2": "b", "w3": "c"}
    p = place(SCHEMA, sorted(hosts), f"host:{rules}", hosts=hosts)
    level3 = [i for i in p.assign if SCHEMA.node(i).paper_level == "III"]
    assert level3 and {p.assign[i] for i in level3} == {"w1", "w2"}
    assert {p.assign[i] for i in p.assign if i.kind == "QD"} == {"w0"}
    rest = {p.assign[i] for i in p.assign if i.kind != "QD" and i not in level3}
    assert rest == set(hosts)  # balanced over all four workers
    counts = [sum(1 for i in level3 if p.assign[i] == w) for w in ("w1", "w2")]
    assert min(counts) > 0.3 * len(level3)


def test_host_rules_refuse_a_host_without_workers(tmp_path: Path) -> None:
    rules = tmp_path / "hosts.json"
    rules.write_text(json.dumps({"rules": [{"match": "c", "host": "lab9"}]}))
    with pytest.raises(ZendynError, match=r"'lab9' names no live worker \(live: a, b\)"):
        place(SCHEMA, ["w0", "w1"], f"host:{rules}", hosts={"w0": "a", "w1": "b"})
    rules.write_text(json.dumps({"rules": [{"match": "c", "worker": 0}]}))
    with pytest.raises(ZendynError, match="each rule must be"):
        place(SCHEMA, ["w0"], f"host:{rules}", hosts={"w0": "a"})


def test_replicas_and_lanes_host_the_whole_schema_once_per_lane() -> None:
    every = {n.id for n in actors(SCHEMA)}
    r = place(SCHEMA, ["w2", "w0", "w1"], "replicas", version=3)
    assert [lane.workers for lane in r.lanes] == [("w0",), ("w1",), ("w2",)]
    assert all(set(r.hosted(w)) == every for w in r.workers)
    assert [r.lane_for(b) for b in range(5)] == [0, 1, 2, 0, 1]
    two = place(SCHEMA, ["w0", "w1", "w2"], "lanes:2")
    assert [lane.workers for lane in two.lanes] == [("w0", "w2"), ("w1",)]
    assert set(two.hosted("w0")) | set(two.hosted("w2")) == every
    assert not set(two.hosted("w0")) & set(two.hosted("w2"))  # balanced within the lane
    assert two.lane("w2")[0] == 0 and two.lane("w1")[0] == 1
    for p in (r, two):
        assert Placement.from_json(p.to_json()) == p
    one = place(SCHEMA, ["w0"], "replicas")  # a single lane is a plain placement
    assert not one.lanes and set(one.assign) == every


def test_a_laned_placement_names_no_single_worker_per_node() -> None:
    schema = build_schema(load_robot("ur5"))
    laned = place(schema, ["w0", "w1"], "replicas")
    node = NodeId("QD", (1,))
    with pytest.raises(ValueError, match="hosts every node once per lane"):
        laned.worker_of(node)
    assert {lane.worker_of(node) for lane in laned.lanes} == {"w0", "w1"}
