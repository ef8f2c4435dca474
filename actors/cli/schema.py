"""The schema layer's CLI commands: `zendyn schema` and `zendyn dynamics`.

Thin layers over the library: parse, call, print. Errors are `ZendynError`s, which the
CLI's main turns into one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import numpy as np
from zendyn.schema.analysis.crosscheck import pinocchio_dynamics
from zendyn.schema.analysis.summary import schema_summary, summary_table
from zendyn.schema.compute import stored
from zendyn.schema.compute.reference import Evaluator
from zendyn.schema.errors import InputError
from zendyn.schema.model.build import DEFAULT_GRAVITY, Extension, Schema, build_schema
from zendyn.schema.model.products import GRANULARITIES
from zendyn.schema.model.robot import BUILTIN_ROBOTS, load_robot

from .words import examples

__all__ = [
    "add_robot_options",
    "parse_vector",
    "register",
    "schema_from_args",
]

FRICTION_REF = "zendyn.schema.friction:joint_friction"


def parse_vector(option: str, text: str, length: int | None = None) -> np.ndarray:
    """'v,v,...' as floats; raises `InputError` naming the option on a bad value or length."""
    try:
        values = np.array([float(v) for v in text.replace(" ", "").split(",") if v], dtype=float)
    except ValueError:
        msg = f"{option}: {text!r} is not a comma-separated list of numbers"
        raise InputError(msg) from None
    if length is not None and len(values) != length:
        msg = f"{option} has {len(values)} values, expected {length}"
        raise InputError(msg)
    if not np.all(np.isfinite(values)):
        msg = f"{option} has a non-finite value (NaN or inf): {text}"
        raise InputError(msg)
    return values


def add_robot_options(parser: argparse.ArgumentParser) -> None:
    """--robot and --gravity, shared by every command that builds a schema."""
    parser.add_argument(
        "--robot",
        default="ur5",
        help=f"built-in robot ({', '.join(sorted(BUILTIN_ROBOTS))}) or a path to a URDF file",
    )
    parser.add_argument(
        "--gravity",
        default=",".join(map(str, DEFAULT_GRAVITY)),
        help="gravity in the base frame, gx,gy,gz (default 0,0,-9.81)",
    )
    parser.add_argument(
        "--friction", metavar="VISCOUS,COULOMB",
        help="add joint friction b dq + f tanh(dq/v) to every joint (the friction extension)",
    )  # fmt: skip
    parser.add_argument(
        "--extension", action="append", default=[], metavar="MODULE:FUNCTION[=JSON]",
        help="add a schema extension with JSON keyword parameters (repeatable)",
    )  # fmt: skip
    parser.add_argument(
        "--granularity", choices=GRANULARITIES, default="node",
        help="node (the card's objects) or element: level IV's products as information "
        "graphs, one actor per scalar product and a cascade of adders",
    )  # fmt: skip


def _extensions(args: argparse.Namespace) -> list[Extension]:
    out = []
    if args.friction:
        b, f = parse_vector("--friction", args.friction, 2)
        out.append(Extension(FRICTION_REF, {"viscous": float(b), "coulomb": float(f)}))
    for text in args.extension:
        ref, _, params = text.partition("=")
        try:
            out.append(Extension(ref, json.loads(params) if params else {}))
        except json.JSONDecodeError as exc:
            msg = f"--extension {text!r}: parameters are not JSON ({exc})"
            raise InputError(msg) from None
    return out


def schema_from_args(args: argparse.Namespace) -> Schema:
    robot = load_robot(args.robot)
    gravity = parse_vector("--gravity", args.gravity, 3)
    try:
        return build_schema(robot, gravity, _extensions(args), args.granularity)
    except (TypeError, ValueError) as exc:
        msg = f"extension parameters: {exc}"
        raise InputError(msg) from None


def _print_json(obj: Any) -> None:
    json.dump(obj, sys.stdout, indent=2)
    sys.stdout.write("\n")


def _evaluator(args: argparse.Namespace) -> tuple[Evaluator, bool]:
    """The command's evaluator, and whether its plan came from the store (a schema with
    extensions is built every time: see zendyn.schema.compute.stored)."""
    if args.friction or args.extension:
        return Evaluator(schema_from_args(args)), False
    gravity = parse_vector("--gravity", args.gravity, 3)
    return stored.evaluator(load_robot(args.robot), gravity, args.granularity)


def _schema(args: argparse.Namespace) -> int:
    summary = schema_summary(schema_from_args(args))
    if args.json:
        _print_json(summary)
    else:
        print(summary_table(summary))
    return 0


def _dynamics(args: argparse.Namespace) -> int:
    ev, from_store = _evaluator(args)
    robot = ev.robot
    n = robot.n
    q = parse_vector("--q", args.q, n)
    dq = parse_vector("--dq", args.dq, n) if args.dq else np.zeros(n)
    links = robot.links
    fext = parse_vector("--fext", args.fext, 6 * links).reshape(links, 6) if args.fext else None
    if args.tau is not None:
        tau = parse_vector("--tau", args.tau, n)
        ddq = ev.forward(q, dq, tau, fext)[0]
    else:
        ddq = parse_vector("--ddq", args.ddq, n) if args.ddq else np.zeros(n)
    d = ev(q, dq, ddq, fext)
    ref = pinocchio_dynamics(ev, q, dq, ddq, None if fext is None else fext[None])
    ours = {"tau": d.tau_model[0], "M": d.M[0], "gravity": d.gravity[0], "coriolis": d.coriolis[0]}
    theirs = {"tau": ref.tau[0], "M": ref.M[0], "gravity": ref.gravity[0]}
    theirs["coriolis"] = ref.coriolis[0]
    diffs = {k: float(np.max(np.abs(ours[k] - theirs[k]))) for k in ours}
    result = {
        "robot": robot.name,
        "dof": n,
        "q": q.tolist(),
        "dq": dq.tolist(),
        "ddq": ddq.tolist(),
        **{k: v.tolist() for k, v in ours.items()},
        "tau": d.tau[0].tolist(),
        "tau_model": d.tau_model[0].tolist(),
        "QG": d.QG[0].tolist(),
        "QF": d.QF[0].tolist(),
        "pinocchio_max_abs_diff": max(diffs.values()),
        "pinocchio_diffs": diffs,
        "plan_from_store": from_store,
    }
    if args.json:
        _print_json(result)
        return 0
    np.set_printoptions(precision=6, suppress=True, linewidth=120)
    print(f"zendyn dynamics: {robot.name} ({n} DoF)")
    for key in ("q", "dq", "ddq", "tau", "gravity", "coriolis"):
        print(f"{key:>9} = {np.array(result[key])}")
    print(f"{'M':>9} =\n{d.M[0]}")
    print(f"max |zendyn - pinocchio| = {result['pinocchio_max_abs_diff']:.3e}")
    return 0


def register(commands: argparse._SubParsersAction) -> None:
    """Add `schema` and `dynamics` to the CLI."""
    p = commands.add_parser(
        "schema", help="the object schema of a robot, by level",
        **examples("zendyn schema --robot ur5", "zendyn schema --robot panda --json"),
    )  # fmt: skip
    add_robot_options(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_schema)

    p = commands.add_parser(
        "dynamics", help="the reference evaluator for one state",
        **examples(
            "zendyn dynamics --robot ur5 --q 0,-1.57,1.57,0,0,0 --dq 0.1,0,0,0,0,0 --json",
            "zendyn dynamics --robot ur5 --q 0,-1.57,1.57,0,0,0 --tau 0,0,0,0,0,0",
        ),
    )  # fmt: skip
    add_robot_options(p)
    p.add_argument("--q", required=True, help="joint positions q1,...,qn")
    p.add_argument("--dq", help="joint velocities (default zeros)")
    p.add_argument("--ddq", help="joint accelerations (default zeros): inverse dynamics")
    p.add_argument("--tau", help="drive forces: forward dynamics instead (ddq from tau)")
    p.add_argument(
        "--fext",
        help="external loads, 6 values fx,fy,fz,mx,my,mz per link (a mimic joint's included)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_dynamics)
