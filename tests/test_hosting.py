"""A whole run in one process (zendyn.actors.core.local): every worker's hosting and core, real
link layouts and the real wire format, frames delivered in a seeded random order. No
network: this checks the protocol itself reproduces the reference evaluator exactly."""

from __future__ import annotations

import numpy as np
import pytest
from zendyn.actors.core.hosting import cycle_links
from zendyn.actors.core.local import LocalRun
from zendyn.actors.core.placement import place
from zendyn.actors.data.bus import Message
from zendyn.actors.data.trajectory import Trajectory
from zendyn.actors.data.wire import decode
from zendyn.schema import Evaluator, build_schema, load_robot
from zendyn.schema.model.robot import robots_root


def simulate(
    robot: str, workers: int, policy: str, batch: int, ticks: int, seed: int,
    cyclic: bool = False, sources: str = "link",
) -> None:  # fmt: skip
    """Run `ticks` random states with external loads; compare with the reference."""
    schema = build_schema(load_robot(robot))
    ids = [f"w{i}" for i in range(workers)]
    assert bool(cycle_links(schema, place(schema, ids, policy))) == cyclic
    rng = np.random.default_rng(seed)
    q, dq, ddq = (rng.uniform(-2, 2, (ticks, schema.n)) for _ in range(3))
    fext = rng.normal(size=(ticks, schema.robot.links, 6))
    traj = Trajectory(
        "file", schema.n, ticks, 1000.0, links=schema.robot.links, data=(q, dq, ddq, fext)
    )
    run = LocalRun(schema, workers, policy, batch=batch, seed=seed, sources=sources)
    out = run.stream(traj)
    assert [first for first, _ in out] == list(range(0, ticks, batch))
    for w in run.workers.values():  # nothing left open anywhere
        assert not w.core.open and w.core.state is not None and not w.core.state.pending
    tau = np.concatenate([t for _, t in out])
    ref = Evaluator(schema)(q, dq, ddq, fext).tau
    assert np.max(np.abs(tau - ref) / np.maximum(1, np.abs(ref))) <= 1e-12


@pytest.mark.parametrize(
    ("robot", "workers", "policy", "batch", "sources"),
    [
        ("ur5", 3, "balanced", 1, "link"),
        ("ur5", 3, "level", 4, "keys"),
        ("panda", 2, "balanced", 7, "keys"),
        ("panda", 5, "balanced", 130, "link"),
        (str(robots_root() / "pr2_description/urdf/pr2.urdf"), 3, "balanced", 4, "keys"),
    ],
)
def test_simulated_run_equals_the_reference(
    robot: str, workers: int, policy: str, batch: int, sources: str
) -> None:
    simulate(robot, workers, policy, batch, ticks=3 * batch + 2, seed=workers, sources=sources)


@pytest.mark.parametrize(("workers", "batch"), [(2, 1), (2, 5), (2, 130)])
def test_a_placement_with_a_cycle_of_workers_completes(workers: int, batch: int) -> None:
    """`level` on 2 workers puts II and IV on w0, III on w1: w0 -> w1 -> w0. The links of
    the cycle go in parts by depth, the workers fire depth by depth, and nothing waits
    for itself (one message per link would deadlock here)."""
    simulate("panda", workers, "level", batch, ticks=2 * batch + 1, seed=batch, cyclic=True)


@pytest.mark.parametrize(("workers", "policy"), [(1, "balanced"), (3, "balanced"), (2, "replicas")])
def test_batches_without_loads_leave_them_off_and_stay_exact(workers: int, policy: str) -> None:
    """The driver leaves fext off a batch's source link when all its loads are zero (3n
    values a tick instead of 9n); a worker zeroes them, also in a buffer that held loads
    before: loads in every third batch only, and every tick equals the reference."""
    schema = build_schema(load_robot("ur5"))
    batch, ticks = 8, 8 * 12
    rng = np.random.default_rng(workers)
    q, dq, ddq = (rng.uniform(-2, 2, (ticks, schema.n)) for _ in range(3))
    fext = rng.normal(size=(ticks, schema.n, 6))
    fext[(np.arange(ticks) // batch) % 3 != 0] = 0.0
    run = LocalRun(schema, workers, policy, batch=batch, seed=workers, window=2)
    widths: dict[str, set[int]] = {}  # per source link, the values a tick its frames held

    def seen(m: Message) -> None:
        widths.setdefault(m.key, set()).add(decode(m.payload).values.shape[1])

    run.bus.subscribe(run.keys.link("src", "*"), seen)
    traj = Trajectory("file", schema.n, ticks, 1000.0, data=(q, dq, ddq, fext))
    tau = np.concatenate([t for _, t in run.stream(traj)])
    ref = Evaluator(schema)(q, dq, ddq, fext).tau
    assert np.max(np.abs(tau - ref) / np.maximum(1, np.abs(ref))) <= 1e-12
    loaded = [w for w in widths.values() if len(w) == 2]  # the links that carry fext
    assert loaded and all(max(w) - min(w) == 6 * schema.n for w in loaded)
