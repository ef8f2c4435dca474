"""Stored plans: a second evaluator of a robot loads its plan from the user's cache, gives
the same results bit for bit, and anything the plan was built from changes its key."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import random_state
from zendyn.schema import Evaluator, build_schema, load_robot, pinocchio_dynamics
from zendyn.schema.compute.stored import NO_STORE_ENV, evaluator, stored_plan_path
from zendyn.schema.model.build import DEFAULT_GRAVITY
from zendyn.schema.model.chains import random_urdf, write_urdf


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv(NO_STORE_ENV, raising=False)
    return tmp_path / "zendyn" / "plans"


@pytest.mark.parametrize("kw", [{"tree": True}, {"tree": True, "mimic": 0.4}])
def test_a_stored_plan_gives_the_built_ones_results(cache: Path, random_robot, kw) -> None:
    robot = random_robot(9, 34, **kw)
    built, from_store = evaluator(robot)
    assert not from_store and stored_plan_path(robot, DEFAULT_GRAVITY, "node").is_file()
    loaded, from_store = evaluator(robot)
    assert from_store and loaded.plan is not built.plan
    q, dq, ddq, fext = random_state(robot, 3, ticks=40)
    a, b = built(q, dq, ddq, fext), loaded(q, dq, ddq, fext)
    for name in ("tau", "M", "coriolis", "QG", "QF", "Q"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    ref = pinocchio_dynamics(loaded, q, dq, ddq, fext)
    assert np.max(np.abs(b.tau_model - ref.tau)) <= 1e-9 * max(1.0, np.max(np.abs(ref.tau)))
    assert np.allclose(loaded.forward(q, dq, b.tau, fext), ddq, atol=1e-8)
    assert len(loaded.schema.nodes) == len(built.schema.nodes)  # built on first use


def test_what_a_plan_is_built_from_is_its_key(cache: Path, urdf_dir: Path) -> None:
    text = random_urdf(5, 8)
    robot = load_robot(write_urdf(urdf_dir, "stored_a", text))
    heavier = load_robot(write_urdf(urdf_dir, "stored_b", text.replace('value="', 'value="1', 1)))
    assert robot.mass.tolist() != heavier.mass.tolist()
    paths = {
        stored_plan_path(robot, DEFAULT_GRAVITY, "node").name.split("-")[-1],
        stored_plan_path(heavier, DEFAULT_GRAVITY, "node").name.split("-")[-1],
        stored_plan_path(robot, (0.0, 0.0, -1.62), "node").name.split("-")[-1],
        stored_plan_path(robot, DEFAULT_GRAVITY, "element").name.split("-")[-1],
    }
    assert len(paths) == 4
    same = load_robot(write_urdf(urdf_dir, "stored_a", text))
    assert stored_plan_path(same, DEFAULT_GRAVITY, "node") == stored_plan_path(
        robot, DEFAULT_GRAVITY, "node"
    )
    for granularity in ("node", "element"):  # each its own plan, each equal to the built one
        ev, _ = evaluator(robot, (0.0, 0.0, -1.62), granularity)
        ev, from_store = evaluator(robot, (0.0, 0.0, -1.62), granularity)
        q, dq, ddq, _ = random_state(robot, 5, ticks=8)
        fresh = Evaluator(build_schema(robot, (0.0, 0.0, -1.62), (), granularity))
        assert from_store and np.array_equal(ev(q, dq, ddq).tau, fresh(q, dq, ddq).tau)


def test_a_broken_stored_plan_is_built_again(cache: Path, random_robot) -> None:
    robot = random_robot(6, 2)
    evaluator(robot)
    path = stored_plan_path(robot, DEFAULT_GRAVITY, "node")
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    ev, from_store = evaluator(robot)
    assert not from_store
    q, dq, ddq, _ = random_state(robot, 1, ticks=4)
    assert np.array_equal(ev(q, dq, ddq).tau, Evaluator(build_schema(robot))(q, dq, ddq).tau)
    assert evaluator(robot)[1], "the rebuilt plan was stored again"


def test_the_environment_can_turn_the_store_off(cache: Path, random_robot, monkeypatch) -> None:
    monkeypatch.setenv(NO_STORE_ENV, "1")
    robot = random_robot(4, 3)
    assert evaluator(robot)[1] is False and evaluator(robot)[1] is False
    assert not cache.exists()


def test_zendyn_dynamics_loads_its_plan_the_second_time(tmp_path: Path) -> None:
    env = {"XDG_CACHE_HOME": str(tmp_path), "PATH": "/usr/bin:/bin"}
    cmd = [sys.executable, "-m", "zendyn.actors.cli", "dynamics", "--robot", "panda",
           "--q", "0.1,0.2,0.3,-1,0.5,1,0.2", "--dq", "1,0,0,0,0,0,1", "--json"]  # fmt: skip
    runs = [subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120, check=True)
            for _ in range(2)]  # fmt: skip
    first, second = (json.loads(r.stdout) for r in runs)
    assert (first["plan_from_store"], second["plan_from_store"]) == (False, True)
    assert {k: v for k, v in first.items() if k != "plan_from_store"} == {
        k: v for k, v in second.items() if k != "plan_from_store"
    }
    assert second["pinocchio_max_abs_diff"] < 1e-9
    with_friction = subprocess.run([*cmd, "--friction", "0.1,0.2"], capture_output=True,
                                   text=True, env=env, timeout=120, check=True)  # fmt: skip
    assert json.loads(with_friction.stdout)["plan_from_store"] is False  # extensions: built
