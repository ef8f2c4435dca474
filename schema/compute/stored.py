"""Built plans kept on disk: a robot's second evaluator in a new process loads its plan
(a few megabytes of arrays) instead of building the schema and planning again (TIAGo
dual's 71,163 nodes: about 4 s). A stored plan is found by what it was built from: the
robot's joints and inertias, gravity, granularity and the source of this package, so a
changed URDF, setting or version of zendyn builds afresh. Schemas with extensions are not
stored (their kernels are the user's code). docs/schema.md, "Stored plans".
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import tempfile
import zipfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..model.build import DEFAULT_GRAVITY, build_schema
from ..model.robot import Robot
from .plan import Layout, Program
from .reference import Evaluator

__all__ = ["NO_STORE_ENV", "cache_dir", "evaluator", "plan_key", "stored_plan_path"]

NO_STORE_ENV = "ZENDYN_NO_STORE"  # set (to anything but "" or "0"): build every time
VERSION = 1  # of the file's layout
_PROGRAM = ("ops", "outs", "arg_at", "args", "par_at", "pars")
_ROBOT = ("prismatic", "placements", "axes", "mass", "com", "inertia", "coordinate",
          "multiplier", "offset", "armature")  # fmt: skip


def cache_dir() -> Path:
    """zendyn's directory in the user's cache ($XDG_CACHE_HOME, else ~/.cache)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "zendyn"


@functools.cache
def _source_digest() -> str:
    """The digest of this package's source: a plan stored by other code is not reused."""
    h, package = hashlib.sha256(), Path(__file__).parent.parent
    for path in sorted(package.rglob("*.py")):
        h.update(str(path.relative_to(package)).encode() + b"\0" + path.read_bytes())
    return h.hexdigest()


def plan_key(robot: Robot, gravity: Sequence[float] | np.ndarray, granularity: str) -> str:
    """What a plan was built from, as a digest."""
    h = hashlib.sha256(f"{VERSION}\0{_source_digest()}\0{granularity}\0".encode())
    h.update(repr((robot.joint_names, robot.coordinates, robot.parents)).encode())
    for name in _ROBOT:
        h.update(np.ascontiguousarray(getattr(robot, name), dtype=float).tobytes())
    h.update(np.asarray(gravity, dtype=float).tobytes())
    return h.hexdigest()[:32]


def stored_plan_path(robot: Robot, gravity: Sequence[float] | np.ndarray, granularity: str) -> Path:
    """Where the plan of `robot`'s schema with these settings is kept."""
    return cache_dir() / "plans" / f"{robot.name}-{plan_key(robot, gravity, granularity)}.npz"


def _store(ev: Evaluator, path: Path) -> None:
    """Write `ev`'s plan to `path` atomically (a reader never sees half a file)."""
    plan = ev.plan
    assert all(isinstance(r, tuple) for r in plan.runs), "only compiled runs are stored"
    meta = {
        "sizes": plan.sizes,
        "shapes": {k: list(v) for k, v in plan.shapes.items()},
        "constant_kinds": sorted(plan.constant_kinds),
        "results": {k: [c.start, c.stop, list(shape)] for k, (c, shape) in ev.results.items()},
    }
    arrays = {f"program_{f}": getattr(plan.program, f) for f in _PROGRAM}
    arrays |= {f"constant_{k}": np.asarray(v) for k, v in ev.constants.items()
               if k in plan.constant_kinds}  # fmt: skip
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile(dir=path.parent, suffix=".tmp", delete=False) as f:
        np.savez(f, meta=np.array(json.dumps(meta)), runs=np.array(plan.runs, dtype=np.int64),
                 gather=ev.gather, **arrays)  # fmt: skip
    os.replace(f.name, path)


def _load(path: Path, robot: Robot, gravity: np.ndarray, granularity: str) -> Evaluator | None:
    """The evaluator stored at `path`, or None if there is none or it cannot be read."""
    try:
        with np.load(path, allow_pickle=False) as f:
            meta = json.loads(str(f["meta"]))
            program = Program(*(f[f"program_{name}"] for name in _PROGRAM))
            runs: list = [(int(a), int(b)) for a, b in f["runs"].reshape(-1, 2)]
            constants = {k: f[f"constant_{k}"] for k in meta["constant_kinds"]}
            gather = f["gather"]
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None
    shapes = {k: tuple(v) for k, v in meta["shapes"].items()}
    layout = Layout(meta["sizes"], shapes, program, runs, set(meta["constant_kinds"]))
    results = {k: (slice(a, b), tuple(s)) for k, (a, b, s) in meta["results"].items()}
    return Evaluator.restored(robot, gravity, granularity, layout, constants, gather, results)


def evaluator(
    robot: Robot, gravity: Sequence[float] = DEFAULT_GRAVITY, granularity: str = "node"
) -> tuple[Evaluator, bool]:
    """The evaluator of `robot`'s schema (no extensions), and whether its plan came from
    the store: loaded when it was built before, else built and stored (unless the
    environment sets ZENDYN_NO_STORE)."""
    g = np.asarray(gravity, dtype=float)
    if os.environ.get(NO_STORE_ENV, "") not in ("", "0"):
        return Evaluator(build_schema(robot, g, (), granularity)), False
    path = stored_plan_path(robot, g, granularity)
    ev = _load(path, robot, g, granularity)
    if ev is not None:
        return ev, True
    ev = Evaluator(build_schema(robot, g, (), granularity))
    with contextlib.suppress(OSError):  # a read-only or full cache: it works without
        _store(ev, path)
    return ev, False
