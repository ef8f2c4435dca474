"""How long a robot takes from its URDF to its first state, beside its joint count.

    python benchmarks/bench_build.py [--json FILE] [--robots NAME_OR_PATH,...]

Per robot, in this one process (kernels compiled or loaded first, timed apart): reading
the URDF (`load_robot`), building the schema (`build_schema`, which counts every node's
operations), the plan and workspace (`Evaluator`), the first state and the median of the
next ones, beside Pinocchio's rnea + crba for one state; then `zendyn dynamics` for one
state as a new process, cold (nothing stored) and warm (its plan stored by the cold run,
zendyn.schema.compute.stored), wall time. Default robots: UR5, Panda's hand
(a mimic finger), PR2 (ten mimic joints), Unitree G1 with hands (43 joints) and TIAGo dual
(101 joints). Targets (issue 34): TIAGo dual's one state at most 10 s from a cold process,
1 s warm.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin
from zendyn.schema import Evaluator, build_schema, load_robot
from zendyn.schema.compute import kernels
from zendyn.schema.model.robot import robots_root

ROBOTS = (
    "ur5",
    "panda_description/urdf/panda.urdf",
    "pr2_description/urdf/pr2.urdf",
    "g1_description/urdf/g1_29dof_with_hand_rev_1_0.urdf",
    "tiago_description/robots/tiago_dual.urdf",
)


def _timed(fn: Callable[[], Any]) -> tuple[Any, float]:
    t0 = time.perf_counter()
    value = fn()
    return value, time.perf_counter() - t0


def measure(robot: str) -> dict[str, Any]:
    """One robot's row: seconds per step, node count, and the steady state per call."""
    where = robot if "/" not in robot or robot.startswith("/") else str(robots_root() / robot)
    r, load_s = _timed(lambda: load_robot(where))
    schema, build_s = _timed(lambda: build_schema(r))
    ev, plan_s = _timed(lambda: Evaluator(schema))
    q = np.random.default_rng(0).uniform(-1, 1, (6, r.n))
    _, first_s = _timed(lambda: ev(q[0], q[1], q[2]))
    next_s = float(np.median([_timed(lambda i=i: ev(q[i], q[i], q[i]))[1] for i in range(6)]))
    data, qp = r.model.createData(), r.pin_configuration(q[0])
    pin_s = float(np.median([_timed(lambda: (pin.rnea(r.model, data, qp, q[1], q[2]),
                                             pin.crba(r.model, data, qp)))[1]
                             for _ in range(6)]))  # fmt: skip
    command = [sys.executable, "-m", "zendyn.actors.cli", "dynamics", "--robot", where,
               "--q", ",".join(["0.1"] * r.n), "--json"]  # fmt: skip
    with tempfile.TemporaryDirectory() as store:
        env = {**os.environ, "XDG_CACHE_HOME": store}
        cold_s, warm_s = (_timed(lambda: subprocess.run(command, env=env, check=True,
                                                        capture_output=True))[1]
                          for _ in range(2))  # fmt: skip
    return {
        "robot": r.name, "dof": r.n, "links": r.links, "mimic": len(r.mimic),
        "nodes": len(schema.nodes), "load_s": load_s, "build_s": build_s, "plan_s": plan_s,
        "first_state_s": first_s, "to_first_state_s": load_s + build_s + plan_s + first_s,
        "next_state_ms": 1e3 * next_s, "pinocchio_state_ms": 1e3 * pin_s,
        "command_cold_s": cold_s, "command_warm_s": warm_s,
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", help="write the rows to this file")
    parser.add_argument(
        "--robots", default=",".join(ROBOTS),
        help="built-in names or URDF paths (relative ones: in example-robot-data)",
    )  # fmt: skip
    args = parser.parse_args()
    compile_s = kernels.compile_kernels(progress=lambda _: None)
    rows = [measure(robot) for robot in args.robots.split(",")]
    print(f"kernels ready in {compile_s:.1f} s (compiled on a machine's first run, else loaded)")
    print(f"{'robot':<26} {'dof':>4} {'links':>5} {'nodes':>7} {'load s':>7} {'build s':>8}"
          f" {'plan s':>7} {'to 1st s':>9} {'next ms':>8} {'pin ms':>7} {'cold s':>7}"
          f" {'warm s':>7}")  # fmt: skip
    for row in rows:
        print(f"{row['robot']:<26} {row['dof']:>4} {row['links']:>5} {row['nodes']:>7}"
              f" {row['load_s']:>7.2f} {row['build_s']:>8.2f} {row['plan_s']:>7.2f}"
              f" {row['to_first_state_s']:>9.2f} {row['next_state_ms']:>8.2f}"
              f" {row['pinocchio_state_ms']:>7.3f} {row['command_cold_s']:>7.2f}"
              f" {row['command_warm_s']:>7.2f}")  # fmt: skip
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"machine": platform.node(), "kernels_s": compile_s, "rows": rows}, f,
                      indent=2)  # fmt: skip


if __name__ == "__main__":
    main()
