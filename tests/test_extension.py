"""The open schema: a user's node kind (joint friction) in the schema, the reference
evaluator and the actor runtime, unchanged, on any worker."""

from __future__ import annotations

import json
import os
import signal
import subprocess

import numpy as np
import pytest
from conftest import CLI, until, zendyn_json
from zendyn.actors.data.trajectory import make_trajectory
from zendyn.actors.data.transport import loopback_endpoint
from zendyn.actors.shells.run import Run, RunOptions
from zendyn.schema import (
    Evaluator,
    Extension,
    InputError,
    NodeId,
    build_schema,
    load_robot,
    max_rel_diff,
    pinocchio_dynamics,
)

B, F = np.array([0.1, 0.2, 0.3, 0.1, 0.05, 0.05]), 1.5
FRICTION = Extension(
    "zendyn.schema.friction:joint_friction",
    {"viscous": B.tolist(), "coulomb": F, "smoothing": 0.01},
)


def with_friction(tau: np.ndarray, dq: np.ndarray) -> np.ndarray:
    return tau + B * dq + F * np.tanh(dq / 0.01)


def test_friction_nodes_feed_the_drive_force() -> None:
    schema = build_schema(load_robot("ur5"), extensions=[FRICTION])
    assert schema.counts()["friction"] == 6
    assert NodeId("friction", (3,)) in schema.node(NodeId("QD", (3,))).input_ids()
    rng = np.random.default_rng(0)
    q, dq, ddq = (rng.uniform(-2, 2, (200, 6)) for _ in range(3))
    ev = Evaluator(schema)
    ref = pinocchio_dynamics(schema, q, dq, ddq)
    d = ev(q, dq, ddq)
    assert max_rel_diff(d.tau, with_friction(ref.tau, dq)) <= 1e-9
    assert max_rel_diff(d.tau_model, ref.tau) <= 1e-9
    assert max_rel_diff(ev.forward(q, dq, d.tau), ddq) <= 1e-9


def test_the_runtime_runs_the_new_kind_on_its_workers() -> None:
    schema = build_schema(load_robot("ur5"), extensions=[FRICTION])
    traj = make_trajectory(schema.robot, "sinusoid", 160)
    with Run(schema, RunOptions(workers=2, batch=8)) as run:
        tau = np.concatenate([t for _, t in run.stream(traj)])
        hosts = {w for i, w in run.placement.assign.items() if i.kind == "friction"}
    q, dq, ddq, fext = traj.slice(0, 160)
    assert hosts  # placed on a worker like any other actor
    assert max_rel_diff(tau, Evaluator(schema)(q, dq, ddq, fext).tau) <= 1e-12
    assert (
        max_rel_diff(tau, with_friction(pinocchio_dynamics(schema, q, dq, ddq, fext).tau, dq))
        <= 1e-9
    )


def test_cli_friction_option() -> None:
    s = zendyn_json(
        "run", "--ticks", "64", "--workers", "2", "--friction", "0.2,1.0", "--json", "-"
    )
    assert s["completed"] == 64 and s["max_abs_diff_reference"] <= 1e-11
    assert s["max_abs_diff_pinocchio"] <= 1e-9  # the rigid-body part, friction taken off


def test_bad_extensions_are_refused() -> None:
    robot = load_robot("ur5")
    with pytest.raises(InputError, match="expected 'module:function'"):
        build_schema(robot, extensions=[Extension("nope")])
    with pytest.raises(InputError, match="cannot be loaded"):
        build_schema(robot, extensions=[Extension("zendyn.schema.friction:nothing")])
    with pytest.raises(ValueError, match="non-negative"):
        build_schema(robot, extensions=[Extension(FRICTION.ref, {"viscous": -1.0})])


def test_workers_import_only_the_extensions_they_allow(tmp_path) -> None:
    """An extension module outside zendyn runs on the run's own local workers (the run
    allows them its modules), and a worker started by hand without `--allow-extension`
    refuses the run with one line naming it, without importing it."""
    marker = tmp_path / "imported"
    (tmp_path / "userfriction.py").write_text(
        "from pathlib import Path\n"
        f"Path({str(marker)!r}).touch()\n"
        "from zendyn.schema.friction import joint_friction\n"
    )
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    ext = ["--extension", 'userfriction:joint_friction={"viscous": 0.2}']
    done = subprocess.run(
        [*CLI, "run", "--robot", "ur5", "--ticks", "64", "--batch", "16", *ext, "--json", "-"],
        capture_output=True, text=True, env=env, timeout=300, check=True,
    )  # fmt: skip
    assert json.loads(done.stdout)["completed"] == 64
    marker.unlink()
    endpoint = loopback_endpoint()
    serve = subprocess.Popen(
        [*CLI, "run", "--serve", "--run", "ext1", "--listen", endpoint, "--workers", "0", *ext],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
    )  # fmt: skip
    try:
        until(marker.exists, "the driver imports the extension", timeout=120)
        marker.unlink()  # (the driver's own import)
        worker = subprocess.run(
            [*CLI, "worker", "--run", "ext1", "--connect", endpoint],
            capture_output=True, text=True, env=env, timeout=120,
        )  # fmt: skip
    finally:
        serve.send_signal(signal.SIGINT)
        serve.wait(timeout=30)
    assert worker.returncode == 2
    (line,) = worker.stderr.strip().splitlines()
    assert "'userfriction:joint_friction'" in line and "--allow-extension userfriction" in line
    assert not marker.exists()
