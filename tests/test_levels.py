"""The emerged levels' timing comes from each depth's own groups: every group holds one
kind at one depth, so a depth fires when its own inputs are there, and its latency window
is its own (with groups of a whole kind, depths 4 to 9 of c shared one window)."""

from __future__ import annotations

import numpy as np
import pytest
from zendyn.actors.core.levels import DepthWindows, widen
from zendyn.actors.data.trajectory import make_trajectory
from zendyn.actors.measure.report import summarize
from zendyn.actors.shells.run import Run, RunOptions
from zendyn.schema import Plan, build_schema, load_robot


def test_every_group_is_one_kind_at_one_depth() -> None:
    schema = build_schema(load_robot("ur5"))
    plan = Plan(schema)
    for group in plan.groups:
        nodes = [schema.node(i) for i in group.ids]
        assert {(n.kind.name, n.depth) for n in nodes} == {(group.kind.name, group.depth)}
    c_depths = {g.depth for g in plan.groups if g.kind.name == "c"}
    assert len(c_depths) >= 5  # c spans several emerged depths, one group each


def test_depth_windows_of_a_batch_equal_widening_group_by_group() -> None:
    """A worker's array reduction over its groups gives the windows `widen` would."""
    rng = np.random.default_rng(4)
    depths = [(3,), (1,), (3,), (2, 5), (1,), (5,), ()]  # a group with two depths, one with none
    available, published = rng.uniform(0, 9, len(depths)), rng.uniform(9, 20, len(depths))
    expected: dict[int, list[float]] = {}
    for g, ds in enumerate(depths):
        for d in ds:
            widen(expected, d, float(available[g]), float(published[g]))
    assert DepthWindows(depths)(available, published) == expected
    assert DepthWindows([(), ()])(available[:2], published[:2]) == {}


@pytest.mark.parametrize("workers", [1, 3])
def test_each_depth_has_its_own_window_after_the_depths_it_reads(workers: int) -> None:
    """No two depths report the same window (per batch, and in the summary's p50/p99);
    on one worker a depth's window starts after those of the depths it reads."""
    schema = build_schema(load_robot("ur5"))
    trajectory = make_trajectory(schema.robot, "sinusoid", 640)
    with Run(schema, RunOptions(workers=workers, batch=16, window=2)) as run:
        for _ in run.stream(trajectory):
            pass
        run.collect_stats()
    windows: dict[int, dict[int, list[float]]] = {}  # batch -> depth -> [available, end]
    for stats in run.worker_stats:
        for first, _count, depths in stats["levels"]:
            for depth, (avail, end) in depths.items():
                widen(windows.setdefault(first, {}), int(depth), avail, end)
    reads = {  # depth -> the depths of the computed nodes it reads
        d: {schema.node(i).depth for n in schema.nodes if n.depth == d for i in n.input_ids()
            if schema.node(i).kind.computed and not schema.node(i).kind.constant}
        for d in {n.depth for n in schema.nodes}
    }  # fmt: skip
    assert len(windows) == 640 // 16
    for first, per in windows.items():
        spans = [tuple(w) for w in per.values()]
        assert len(set(spans)) == len(spans), f"batch {first}: two depths share a window"
        if workers > 1:
            # A window starts when the last of its depth's groups has its inputs; on several
            # workers a group may then start before a group of a lower depth elsewhere that
            # it does not read, so the order below holds on one worker only.
            continue
        for depth, (avail, _end) in per.items():
            for src in reads[depth] & per.keys():
                assert avail >= per[src][0], f"batch {first}: depth {depth} before depth {src}"
    levels = summarize(run, trajectory, {"max_abs_diff_reference": 0.0,
                                         "max_abs_diff_pinocchio": 0.0})["levels"]  # fmt: skip
    reported = [(lv["p50_ms"], lv["p99_ms"]) for lv in levels]
    assert len(set(reported)) == len(reported), reported
