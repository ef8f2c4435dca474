"""Trajectories: generators are consistent and slice-invariant; files drive a real run."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import zendyn_json
from zendyn.actors.data.trajectory import GENERATORS, Cursor, load_trajectory, make_trajectory
from zendyn.actors.measure.report import joined
from zendyn.schema import InputError, load_robot

ROBOT = load_robot("ur5")


@pytest.mark.parametrize("kind", GENERATORS)
def test_generators_are_slice_invariant_and_within_limits(kind: str) -> None:
    traj = make_trajectory(ROBOT, kind, 3000, seed=3)
    whole = traj.slice(0, 3000)
    parts = [traj.slice(a, a + 7) for a in range(0, 3000, 7)]
    for at in range(3):
        np.testing.assert_array_equal(whole[at], np.concatenate([p[at] for p in parts]))
    q = whole[0]
    assert np.all(q >= ROBOT.lower - 1e-12) and np.all(q <= ROBOT.upper + 1e-12)


@pytest.mark.parametrize("kind", GENERATORS)
def test_a_computed_trajectory_holds_the_same_states(kind: str) -> None:
    traj = make_trajectory(ROBOT, kind, 500, seed=2)
    held = traj.computed()
    assert held.data is not None and not held.has_loads and held.ticks == traj.ticks
    for a, b in zip(held.slice(40, 300), traj.slice(40, 300), strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("kind", ["sinusoid", "min-jerk"])
def test_smooth_generators_have_consistent_derivatives(kind: str) -> None:
    q, dq, ddq, _ = make_trajectory(ROBOT, kind, 4000).slice(0, 4000)
    h = 1e-3
    assert np.max(np.abs((q[2:] - q[:-2]) / (2 * h) - dq[1:-1])) < 1e-3 * max(1, np.abs(dq).max())
    assert np.max(np.abs((dq[2:] - dq[:-2]) / (2 * h) - ddq[1:-1])) < 0.05 * max(
        1, np.abs(ddq).max()
    )


def test_npz_with_loads_and_csv_drive_a_run(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    q, dq, ddq = (rng.uniform(-1, 1, (96, 6)) for _ in range(3))
    fext = rng.normal(size=(96, 6, 6))
    np.savez(tmp_path / "t.npz", q=q, dq=dq, ddq=ddq, fext=fext)
    s = zendyn_json(
        "run",
        "--trajectory",
        str(tmp_path / "t.npz"),
        "--workers",
        "2",
        "--batch",
        "8",
        "--json",
        "-",
    )
    assert s["ticks"] == s["completed"] == 96
    assert s["max_abs_diff_pinocchio"] < 1e-9 and s["max_abs_diff_reference"] < 1e-11
    header = ",".join(
        [f"q{j}" for j in range(1, 7)]
        + [f"dq{j}" for j in range(1, 7)]
        + [f"ddq{j}" for j in range(1, 7)]
    )
    np.savetxt(
        tmp_path / "t.csv", np.hstack([q, dq, ddq]), delimiter=",", header=header, comments=""
    )
    traj = load_trajectory(tmp_path / "t.csv", ROBOT)
    assert traj.ticks == 96 and not traj.has_loads
    np.testing.assert_allclose(traj.slice(0, 96)[0], q)
    s = zendyn_json("run", "--trajectory", str(tmp_path / "t.csv"), "--workers", "1", "--json", "-")
    assert s["completed"] == 96 and s["max_abs_diff_pinocchio"] < 1e-9


def test_bad_files_are_named(tmp_path: Path) -> None:
    np.savez(tmp_path / "a.npz", q=np.zeros((5, 6)))
    with pytest.raises(InputError, match=r"missing arrays \['dq', 'ddq'\]"):
        load_trajectory(tmp_path / "a.npz", ROBOT)
    np.savez(
        tmp_path / "b.npz", q=np.zeros((5, 6)), dq=np.zeros((5, 6)), ddq=np.full((5, 6), np.nan)
    )
    with pytest.raises(InputError, match="ddq has a non-finite value"):
        load_trajectory(tmp_path / "b.npz", ROBOT)
    np.savez(tmp_path / "c.npz", q=np.zeros((5, 5)), dq=np.zeros((5, 6)), ddq=np.zeros((5, 6)))
    with pytest.raises(InputError, match=r"q has shape \(5, 5\)"):
        load_trajectory(tmp_path / "c.npz", ROBOT)


@pytest.mark.parametrize("kind", GENERATORS)
def test_a_cursor_slices_as_the_trajectory_does(kind: str) -> None:
    """The driver reads a trajectory a block at a time: inside a block, across its end, and
    back before it (a batch driven again), the values are Trajectory.slice's."""
    traj = make_trajectory(load_robot("ur5"), kind, 1000)
    cursor = Cursor(traj, block=64)
    for start, stop in [(0, 8), (8, 16), (60, 70), (70, 71), (3, 5), (990, 1000)]:
        for got, want in zip(cursor.slice(start, stop), traj.slice(start, stop), strict=True):
            np.testing.assert_array_equal(got, want)


def test_results_are_joined_into_runs_of_consecutive_ticks() -> None:
    tau = [np.full((4, 2), float(i)) for i in range(5)]
    results = [(0, tau[0]), (4, tau[1]), (8, tau[2]), (16, tau[3]), (20, tau[4])]
    runs = list(joined(results, most=8))
    assert [(first, len(t)) for first, t in runs] == [(0, 8), (8, 4), (16, 8)]
    np.testing.assert_array_equal(runs[0][1], np.vstack(tau[:2]))
