"""The runtime in one process over the in-memory bus (zendyn.actors.core.local): the driver's and
workers' cores, the real kernels, keys and wire format, deliveries in a seeded order with
injected faults. Exactly-once delivery and recovery are checked exactly (the ticks
delivered, the cores' instructions); the runtime tests that mean "the runtime does X" run
over the bus and over Zenoh (real processes on loopback)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from zendyn.actors.core.local import Faults, LocalRun
from zendyn.actors.data.trajectory import Trajectory, make_trajectory
from zendyn.actors.shells.run import Run, RunOptions
from zendyn.schema import Evaluator, RunError, Schema, build_schema, load_robot

TICKS, BATCH = 160, 8


@pytest.fixture(scope="module")
def ur5() -> Schema:
    return build_schema(load_robot("ur5"))


def _trajectory(schema: Schema, ticks: int = TICKS) -> Trajectory:
    return make_trajectory(schema.robot, "random", ticks, seed=1)


def _every_tick_once(schema: Schema, traj: Trajectory, out: list[tuple[int, np.ndarray]]) -> None:
    """Each batch once, in tick order, and equal to the reference evaluator."""
    assert [first for first, _ in out] == list(range(0, traj.ticks, BATCH))
    tau = np.concatenate([t for _, t in out])
    ref = Evaluator(schema)(*traj.slice(0, traj.ticks)).tau
    assert np.max(np.abs(tau - ref) / np.maximum(1, np.abs(ref))) <= 1e-12


def _local(schema: Schema, policy: str = "balanced", **kw: object) -> LocalRun:
    return LocalRun(schema, 3, policy, batch=BATCH, **kw)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("policy", "sources", "seed"),
    list(itertools.product(["balanced", "replicas", "level"], ["link", "keys"], [0, 1])),
)
def test_every_tick_once_whatever_the_faults(
    ur5: Schema, policy: str, sources: str, seed: int
) -> None:
    """Reordered, late, repeated and dropped frames, a lost worker, a hung one that resumes
    with frames of its old placement, a worker joining: every tick once, exact."""
    faults = Faults(late=0.05, repeat=0.05, drop=0.02, lose={"w1": 20 + seed},
                    hang={"w2": (35, 1.5)}, join={"w4": 50})  # fmt: skip
    run = _local(ur5, policy, seed=seed, faults=faults, sources=sources)
    traj = _trajectory(ur5)
    _every_tick_once(ur5, traj, run.stream(traj))
    events = {(r.worker, r.event) for r in run.driver.recoveries}
    assert {("w1", "lost"), ("w2", "lost")} <= events


@pytest.mark.parametrize(("policy", "seed"), [("balanced", 0), ("replicas", 1), ("level", 2)])
def test_a_live_source_s_gathered_batches_are_each_delivered_once_whatever_the_faults(
    ur5: Schema, policy: str, seed: int
) -> None:
    """Ticks that come a few at a time go out in batches of the ones waiting (sizes 1 to
    BATCH, anywhere on the grid), and every tick is delivered once, in order, exact, through
    the same faults as above."""
    faults = Faults(late=0.05, repeat=0.05, drop=0.02, lose={"w1": 20 + seed},
                    hang={"w2": (35, 1.5)}, join={"w4": 50})  # fmt: skip
    run = _local(ur5, policy, seed=seed, faults=faults, live=True)
    traj = _trajectory(ur5)
    out = run.stream(traj)
    counts = [len(tau) for _, tau in out]
    assert [first for first, _ in out] == np.cumsum([0, *counts[:-1]]).tolist()
    assert sum(counts) == traj.ticks and max(counts) <= BATCH and len(set(counts)) > 2
    tau = np.concatenate([t for _, t in out])
    ref = Evaluator(ur5)(*traj.slice(0, traj.ticks)).tau
    assert np.max(np.abs(tau - ref) / np.maximum(1, np.abs(ref))) <= 1e-12
    events = {(r.worker, r.event) for r in run.driver.recoveries}
    assert {("w1", "lost"), ("w2", "lost")} <= events


def test_the_same_seed_gives_the_same_run(ur5: Schema) -> None:
    faults = Faults(late=0.1, repeat=0.1, lose={"w0": 50})
    logs = []
    for seed in (7, 7, 8):
        run = _local(ur5, seed=seed, faults=faults)
        run.stream(_trajectory(ur5))
        logs.append(run.log)
    assert logs[0] == logs[1]
    assert logs[0] != logs[2]


def test_a_lost_worker_is_placed_around_and_its_batches_in_flight_replayed(ur5: Schema) -> None:
    """The driver publishes placement 2 over the two left, and once both took it, drives
    again exactly the batches that were in flight (not delivered), each once."""
    run = _local(ur5, seed=3, faults=Faults(lose={"w1": 60}))
    traj = _trajectory(ur5)
    _every_tick_once(ur5, traj, run.stream(traj))
    driver = [ins for who, ins in run.log if who == "driver"]
    placed = driver.index("Placed(v2)")
    assert "PublishPlacement(v2)" in driver[:placed]
    assert driver[placed + 1 :].index("Recovered(2)") >= 0
    replays = [
        i for i in driver[placed + 1 : driver.index("Recovered(2)")] if i.startswith("Publish(")
    ]
    (lost,) = run.driver.recoveries
    assert (lost.worker, lost.event) == ("w1", "lost")
    assert lost.ticks_replayed == BATCH * len(replays) > 0
    assert lost.actors_moved > 0
    delivered_before = sum(1 for i in driver[:placed] if i.startswith("Deliver("))
    assert len(replays) <= run.window and delivered_before + len(replays) <= TICKS // BATCH


def test_a_dropped_link_frame_is_driven_again_and_recomputed(ur5: Schema) -> None:
    """With frames lost between workers, a batch stalls until the driver drives it again;
    every worker of the lane then computes it anew (a batch released longer ago than the
    expiry opens again), and the run completes instead of stalling."""
    run = _local(ur5, seed=2, faults=Faults(drop=0.05))
    traj = _trajectory(ur5)
    _every_tick_once(ur5, traj, run.stream(traj))
    assert run.driver.redriven > 0
    assert any(i.startswith("Redriven(") for _, i in run.log)


def test_a_hung_worker_is_placed_around_and_comes_back(ur5: Schema) -> None:
    """A worker that hangs past its lease is seen lost and placed again; when it resumes it
    handles what it was sent meanwhile (frames of an old placement count stale wherever they
    land, never mixed in) and is live again; every tick once, whatever the seed."""
    for seed in range(4):
        faults = Faults(hang={"w2": (30, 0.35)})
        run = _local(ur5, "replicas", seed=seed, faults=faults, lease_s=0.3)
        traj = _trajectory(ur5, 480)
        _every_tick_once(ur5, traj, run.stream(traj))
        (lost,) = [r for r in run.driver.recoveries if r.event == "lost"]
        assert lost.worker == "w2"
        assert "w2" in run.driver.live and run.workers["w2"].hung_until is None


@pytest.mark.parametrize("missed", ["unheard", "unready"])
def test_a_placement_or_ready_message_missed_is_sent_again(ur5: Schema, missed: str) -> None:
    """A worker back from a hang misses the placement that places it again (its session
    was reconnecting), or the driver misses its ready message: the placement goes out
    again, the worker takes it or says ready again, and the run goes on (it stalled)."""
    faults = Faults(hang={"w2": (30, 0.35)}, **{missed: {"w2": {3: 1}}})  # type: ignore[arg-type]
    run = _local(ur5, seed=1, faults=faults, lease_s=0.3)
    traj = _trajectory(ur5, 480)
    _every_tick_once(ur5, traj, run.stream(traj))
    driver = [ins for who, ins in run.log if who == "driver"]
    assert driver.count("PublishPlacement(v3)") == 2 and "Placed(v3)" in driver
    if missed == "unready":  # w2 took it the first time: the second makes it say so again
        assert ("w2", "Announce(v3)") in run.log


def test_a_worker_deaf_to_a_placement_is_placed_around(ur5: Schema) -> None:
    """A worker back from a hang that never hears the placement that places it again (its
    session came back deaf): past the expiry, the driver takes it as lost and places the
    run over the others, which complete it (it stalled for good)."""
    faults = Faults(hang={"w2": (30, 0.35)}, unheard={"w2": {3: 1000}})
    run = _local(ur5, seed=1, faults=faults, lease_s=0.3)
    traj = _trajectory(ur5, 480)
    _every_tick_once(ur5, traj, run.stream(traj))
    assert run.driver.placement is not None and run.driver.placement.version == 4
    assert run.driver.placement.workers == ("w0", "w1")
    assert "w2" not in run.driver.live  # lost to the run until its token comes again


def test_a_worker_joining_a_replicas_run_gets_a_lane(ur5: Schema) -> None:
    """A worker that joins takes the current placement (which has no lane for it) and then
    the next, which gives it one."""
    run = _local(ur5, "replicas", seed=1, faults=Faults(join={"w3": 20}))
    traj = _trajectory(ur5)
    _every_tick_once(ur5, traj, run.stream(traj))
    assert [(r.worker, r.event) for r in run.driver.recoveries] == [("w3", "joined")]
    assert run.driver.placement is not None and "w3" in run.driver.placement.workers


def test_no_worker_left_fails_naming_the_ticks_not_completed(ur5: Schema) -> None:
    faults = Faults(lose={"w0": 30, "w1": 30, "w2": 30})
    run = _local(ur5, seed=0, faults=faults, rejoin_timeout=2.0)
    with pytest.raises(
        RunError, match=r"no worker left \(lost: w\d, w\d, w\d\) for 2 s; ticks not"
    ):
        run.stream(_trajectory(ur5))


@pytest.mark.parametrize("transport", ["memory", "zenoh"])
@pytest.mark.parametrize("policy", ["balanced", "replicas"])
def test_the_runtime_delivers_every_tick_once(ur5: Schema, transport: str, policy: str) -> None:
    """The same runtime, over the in-memory bus and over Zenoh (3 worker processes)."""
    traj = _trajectory(ur5)
    if transport == "memory":
        out = _local(ur5, policy).stream(traj)
    else:
        with Run(ur5, RunOptions(workers=3, batch=BATCH, placement=policy)) as run:
            out = list(run.stream(traj))
        assert run.malformed == run.stale == run.duplicates == 0
    _every_tick_once(ur5, traj, out)


@pytest.mark.parametrize("transport", ["memory", "zenoh"])
def test_a_lost_worker_costs_no_tick(ur5: Schema, transport: str) -> None:
    """A worker lost while streaming: placed around, its batches in flight replayed, every
    tick once (in memory its token goes; over Zenoh `--chaos` SIGKILLs a worker process)."""
    traj = _trajectory(ur5, 2000)
    if transport == "memory":
        run = _local(ur5, seed=4, faults=Faults(lose={"w2": 200}))
        out, recoveries = run.stream(traj), run.driver.recoveries
    else:
        with Run(ur5, RunOptions(workers=3, batch=BATCH, chaos=1, chaos_seed=4)) as zrun:
            out = list(zrun.stream(traj))
        recoveries = zrun.recoveries
    _every_tick_once(ur5, traj, out)
    assert [r.event for r in recoveries][:1] == ["lost"] and recoveries[0].ticks_replayed > 0
