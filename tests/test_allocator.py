"""A run's set-up is kept out of the collector's full passes while it streams, and nothing
it left as cyclic garbage outlives it (zendyn.schema.compute.allocator)."""

from __future__ import annotations

import gc
import weakref

from zendyn.actors import Run, RunOptions
from zendyn.actors.data.trajectory import make_trajectory
from zendyn.schema import build_schema, load_robot
from zendyn.schema.compute.allocator import Frozen


class Cycle:
    """An object that only the cyclic collector can free."""

    def __init__(self) -> None:
        self.me = self


def test_a_frozen_cycle_outlives_full_passes_until_the_last_holder_thaws() -> None:
    """Frozen objects are skipped by a full pass; holders nest; the first freeze after the
    last thaw frees what was frozen and became garbage meanwhile."""
    first, second, later = Frozen(), Frozen(), Frozen()
    cycle = Cycle()
    ref = weakref.ref(cycle)
    first.freeze()
    second.freeze()
    del cycle
    gc.collect()
    assert ref() is not None  # frozen: the full pass did not see it
    first.thaw()
    first.thaw()  # a second thaw of one holder is no thaw of another's
    assert gc.get_freeze_count() > 0
    second.thaw()
    assert gc.get_freeze_count() == 0
    later.freeze()  # the next run's set-up: what the thawed left is freed first
    try:
        assert ref() is None
    finally:
        later.thaw()


def test_a_run_streams_frozen_and_a_stopped_run_is_freed_by_the_next() -> None:
    """While a run (driver and an in-process worker, on Zenoh over loopback) streams, its
    set-up is frozen; once stopped, nothing is, and the next run's start frees it."""
    schema = build_schema(load_robot("ur5"))
    opt = RunOptions(workers=1, batch=8, window=2, placement="replicas", in_process=True)
    traj = make_trajectory(schema.robot, "sinusoid", 64)
    frozen_while_streaming = []
    with Run(schema, opt) as run:
        for _ in run.stream(traj):
            frozen_while_streaming.append(gc.get_freeze_count())
    assert min(frozen_while_streaming) > 10_000  # the modules, kernels, schema, the run
    assert gc.get_freeze_count() == 0
    ref = weakref.ref(run)
    del run
    with Run(schema, opt) as again:
        assert ref() is None
        assert len(list(again.stream(traj))) == 8
