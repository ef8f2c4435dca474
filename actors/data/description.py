"""A run's description: everything a worker needs to rebuild the run's schema (JSON).

The driver serves it on `zendyn/<run>/@run`; a worker on any host rebuilds the same schema
from the URDF text it carries, so workers need no files of their own.
"""

from __future__ import annotations

import argparse
from collections.abc import Collection
from typing import Any

import numpy as np
from zendyn.schema import Extension, Schema, build_schema
from zendyn.schema.model.robot import robot_from_model, robot_from_urdf_text

__all__ = [
    "add_allow_extension", "describe", "extension_modules", "refusal", "refused_extensions",
    "schema_from_description",
]  # fmt: skip

FORMAT = 1


def describe(schema: Schema, **settings: Any) -> dict[str, Any]:
    """The description of a run of `schema`; `settings` (batch, ...) are passed along."""
    robot = schema.robot
    if not robot.urdf_text:
        msg = "a robot without URDF text cannot be described to remote workers"
        raise ValueError(msg)
    return {
        "format": FORMAT,
        "robot": robot.name,
        "dof": robot.n,
        "joints": list(robot.joint_names),
        "urdf_text": robot.urdf_text,
        "urdf_path": str(robot.urdf),  # for viewers on the same host (mesh files)
        "locked": list(robot.locked),
        "armature": robot.armature.tolist(),
        "gravity": schema.gravity.tolist(),
        "extensions": [{"ref": e.ref, "params": dict(e.params)} for e in schema.extensions],
        "granularity": schema.granularity,
        **settings,
    }


def extension_modules(schema: Schema) -> list[str]:
    """The modules whose code `schema`'s extensions run (what a worker must allow)."""
    return sorted({e.ref.partition(":")[0] for e in schema.extensions})


def refused_extensions(info: dict[str, Any], allow: Collection[str]) -> list[str]:
    """The extensions a description names whose module is neither zendyn's own nor in
    `allow`: code chosen by whoever answered the description query, never imported."""
    refs = [str(e["ref"]) for e in info.get("extensions", [])]
    return [
        ref
        for ref in refs
        if (module := ref.partition(":")[0]) not in allow
        and module != "zendyn"
        and not module.startswith("zendyn.")
    ]


def add_allow_extension(parser: argparse.ArgumentParser) -> None:
    """`--allow-extension MODULE`, for a process that rebuilds a schema from a run's
    description (a worker, a dashboard)."""
    parser.add_argument(
        "--allow-extension", action="append", default=[], metavar="MODULE",
        help="import this extension module if the run names it (repeatable; zendyn's own"
        " are allowed): a description comes from the network, so no other code is run",
    )  # fmt: skip


def refusal(run: str, refused: list[str]) -> str:
    """The one line a worker or dashboard leaves with when it refuses a run's extension."""
    module = refused[0].partition(":")[0]
    return (
        f"run {run!r} names extension {refused[0]!r}, whose code this process does not allow;"
        f" start it with --allow-extension {module} to run it"
    )


def schema_from_description(info: dict[str, Any]) -> Schema:
    """The schema a description describes (the same nodes, in the same order)."""
    robot = robot_from_urdf_text(info["urdf_text"], info["robot"], tuple(info["locked"]))
    armature = np.asarray(info.get("armature", []), dtype=float)
    if armature.size and np.any(armature != robot.armature):
        model = robot.model.copy()
        model.armature = armature
        robot = robot_from_model(model, robot.name, robot.urdf, robot.urdf_text, robot.locked)
    extensions = [Extension(e["ref"], e["params"]) for e in info.get("extensions", [])]
    return build_schema(robot, info["gravity"], extensions, info.get("granularity", "node"))
