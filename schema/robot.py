"""Robot models: a URDF (or a built-in arm of example-robot-data) read through Pinocchio.

The `Robot` is the constant half of the model (Pinocchio's `Model`): joint tree, joint
placements and axes, link inertias and armature, in zendyn's coordinates (one value per
joint, 1-based link indices k = 1..n as in the paper). Fixed joints are merged into their
parent body exactly as Pinocchio merges them, because the inertias come from Pinocchio.
"""

from __future__ import annotations

import contextlib
import os
import site
import sys
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from .errors import RobotError

__all__ = [
    "BUILTIN_ROBOTS",
    "Robot",
    "builtin_robot_path",
    "load_robot",
    "robot_from_model",
    "robot_from_urdf_text",
]

# Built-in arms: name -> (path under example-robot-data's robots/, joints to lock).
BUILTIN_ROBOTS: dict[str, tuple[str, tuple[str, ...]]] = {
    "ur3": ("ur_description/urdf/ur3_robot.urdf", ()),
    "ur5": ("ur_description/urdf/ur5_robot.urdf", ()),
    "ur10": ("ur_description/urdf/ur10_robot.urdf", ()),
    "panda": ("panda_description/urdf/panda.urdf", ("panda_finger_joint1", "panda_finger_joint2")),
    "kinova": ("kinova_description/robots/kinova.urdf", ()),
    "z1": ("z1_description/urdf/z1.urdf", ()),
    "xarm7": ("xarm_description/urdf/xarm7.urdf", ()),
    "so101": ("so_arm_description/urdf/so101.urdf", ()),
}

_REVOLUTE = {"RX", "RY", "RZ", "RevoluteUnaligned", "RUBX", "RUBY", "RUBZ"}
_REVOLUTE |= {"RevoluteUnboundedUnaligned"}
_PRISMATIC = {"PX", "PY", "PZ", "PrismaticUnaligned"}


def _robots_root() -> Path:
    """The folder where example-robot-data installs its robots (it ships data, no module)."""
    for base in [*site.getsitepackages(), site.getusersitepackages()]:
        root = Path(base) / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
        if root.is_dir():
            return root
    msg = "example-robot-data is not installed (pip install example-robot-data)"
    raise RobotError(msg)


def builtin_robot_path(name: str) -> Path:
    """Path of a built-in robot's URDF; raises `RobotError` naming the known robots."""
    if name not in BUILTIN_ROBOTS:
        known = ", ".join(sorted(BUILTIN_ROBOTS))
        msg = f"unknown robot {name!r}: expected one of {known} or a path to a .urdf file"
        raise RobotError(msg)
    return _robots_root() / BUILTIN_ROBOTS[name][0]


@dataclass(frozen=True, eq=False)
class Robot:
    """A serial chain or kinematic tree of n one-DoF joints; arrays are read-only.

    Link k's frame is joint k's frame (after the joint's motion); `parents[k-1]` is the
    link that joint k is attached to (0 = the base). `placements[k-1]` is the 4x4
    placement of joint k in its parent's frame at q = 0 (Pinocchio's `jointPlacements`),
    `axes[k-1]` the unit axis in joint k's frame.
    """

    name: str
    urdf: Path
    joint_names: tuple[str, ...]
    prismatic: np.ndarray  # (n,) bool
    parents: tuple[int, ...]
    placements: np.ndarray  # (n, 4, 4)
    axes: np.ndarray  # (n, 3)
    mass: np.ndarray  # (n,)
    com: np.ndarray  # (n, 3), in link k's frame
    inertia: np.ndarray  # (n, 3, 3), rotational inertia about the COM, link frame
    armature: np.ndarray  # (n,)
    lower: np.ndarray  # (n,) position limits (-inf where none)
    upper: np.ndarray  # (n,)
    model: pin.Model  # the Pinocchio model the robot was read from (the reference)
    urdf_text: str = ""  # the URDF it was built from ("" for a hand-made model)
    locked: tuple[str, ...] = ()  # joints locked when building it

    @property
    def n(self) -> int:
        """Number of degrees of freedom (one per joint)."""
        return len(self.joint_names)

    def supports(self, k: int) -> tuple[int, ...]:
        """Joints on the path from the base to link k, base first (k included)."""
        path = []
        while k:
            path.append(k)
            k = self.parents[k - 1]
        return tuple(reversed(path))

    def pin_configuration(self, q: np.ndarray) -> np.ndarray:
        """Pinocchio's configuration vector for zendyn's q (cos/sin for continuous joints)."""
        return pin.integrate(self.model, pin.neutral(self.model), np.asarray(q, dtype=float))


def _mimic_joints(text: str, where: str) -> set[str]:
    """Parse the URDF text (rejecting malformed XML) and return its mimic joints' names."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        msg = f"malformed URDF {where}: {exc}"
        raise RobotError(msg) from None
    if root.tag != "robot":
        msg = f"malformed URDF {where}: root element is <{root.tag}>, expected <robot>"
        raise RobotError(msg)
    return {j.get("name", "?") for j in root.iter("joint") if j.find("mimic") is not None}


@contextlib.contextmanager
def _captured_stderr() -> Iterator[list[str]]:
    """What C++ code writes to this process's stderr (file descriptor 2) meanwhile, as lines
    (Pinocchio's URDF parser prints its reasons there before it raises)."""
    lines: list[str] = []
    sys.stderr.flush()
    with tempfile.TemporaryFile(mode="w+") as sink:
        saved = os.dup(2)
        os.dup2(sink.fileno(), 2)
        try:
            yield lines
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            lines += [line.strip() for line in sink.read().splitlines() if line.strip()]


def _build_model(text: str, where: str, locked: tuple[str, ...]) -> pin.Model:
    """Pinocchio's model of the URDF `text`; a refusal is one line naming the parser's
    reason (what it printed, such as urdfdom's "No name given for the robot.")."""
    try:
        with _captured_stderr() as printed:
            model = pin.buildModelFromXML(text)
    except (RuntimeError, ValueError) as exc:
        said = [
            line.removeprefix("Error:").strip() for line in printed if not line.startswith("at ")
        ]
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        msg = f"malformed URDF {where}: {'; '.join([*said, first])}"
        raise RobotError(msg) from None
    if printed:  # warnings of a model that was built: passed on as they came
        print("\n".join(printed), file=sys.stderr)
    if locked:
        ids = [model.getJointId(name) for name in locked]
        model = pin.buildReducedModel(model, ids, pin.neutral(model))
    return model


def robot_from_urdf_text(
    text: str, name: str, locked: tuple[str, ...] = (), urdf: Path | None = None
) -> Robot:
    """A `Robot` from URDF text (what a worker on another host receives), joints `locked`."""
    where = str(urdf or f"<{name}>")
    mimic = _mimic_joints(text, where)
    return robot_from_model(_build_model(text, where, locked), name, urdf, mimic, text, locked)


def load_robot(robot: str | os.PathLike[str]) -> Robot:
    """Load a built-in robot by name, or any URDF by path, as a zendyn `Robot`.

    Raises `RobotError` with one line naming the problem: a missing or malformed file, an
    unknown name, or an unsupported joint (floating, planar, spherical, mimic, ...).
    """
    text = os.fspath(robot)
    if text in BUILTIN_ROBOTS:
        name, path, locked = text, builtin_robot_path(text), BUILTIN_ROBOTS[text][1]
    elif text.endswith(".urdf") or os.sep in text or Path(text).exists():
        name, path, locked = Path(text).stem, Path(text), ()
    else:
        builtin_robot_path(text)  # raises the unknown-robot error
        raise AssertionError  # pragma: no cover
    if not path.is_file():
        msg = f"URDF file not found: {path}"
        raise RobotError(msg)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        msg = f"cannot read URDF {path}: {exc}"
        raise RobotError(msg) from None
    return robot_from_urdf_text(text, name, locked, path)


def robot_from_model(
    model: pin.Model,
    name: str,
    urdf: Path | None = None,
    mimic: set[str] | None = None,
    urdf_text: str = "",
    locked: tuple[str, ...] = (),
) -> Robot:
    """A zendyn `Robot` from a Pinocchio model (e.g. one whose `armature` you have set).

    `mimic` names joints the URDF declares as mimic joints, which are refused; `urdf_text`
    and `locked` record where the model came from, so other processes can rebuild it.
    """
    path = urdf or Path(f"<{name}>")
    mimic = mimic or set()
    if model.njoints < 2:
        msg = f"robot {name!r} has no movable joints"
        raise RobotError(msg)
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    names, prismatic, axes = [], [], []
    for k in range(1, model.njoints):
        jname, kind = model.names[k], model.joints[k].shortname().removeprefix("JointModel")
        if jname in mimic:
            msg = f"unsupported joint {jname!r} of type mimic in {path}"
            raise RobotError(msg)
        if kind not in _REVOLUTE | _PRISMATIC:
            msg = f"unsupported joint {jname!r} of type {kind} in {path}"
            raise RobotError(msg)
        motion = np.asarray(data.joints[k].S).reshape(6)  # [linear, angular]
        is_prismatic = kind in _PRISMATIC
        names.append(jname)
        prismatic.append(is_prismatic)
        axes.append(motion[:3] if is_prismatic else motion[3:])
    n = model.njoints - 1
    q_lo, q_hi = np.full(n, -np.inf), np.full(n, np.inf)
    for k in range(1, model.njoints):
        j = model.joints[k]
        if j.nq == 1:
            q_lo[k - 1] = model.lowerPositionLimit[j.idx_q]
            q_hi[k - 1] = model.upperPositionLimit[j.idx_q]
    inertias = [model.inertias[k] for k in range(1, model.njoints)]
    arrays = {
        "prismatic": np.array(prismatic, dtype=bool),
        "placements": np.array([model.jointPlacements[k].homogeneous for k in range(1, n + 1)]),
        "axes": np.array(axes, dtype=float),
        "mass": np.array([i.mass for i in inertias]),
        "com": np.array([i.lever for i in inertias]),
        "inertia": np.array([i.inertia for i in inertias]),
        "armature": np.array([model.armature[model.joints[k].idx_v] for k in range(1, n + 1)]),
        "lower": q_lo,
        "upper": q_hi,
    }
    for value in arrays.values():
        value.setflags(write=False)
    return Robot(
        name=name,
        urdf=path,
        joint_names=tuple(names),
        parents=tuple(int(model.parents[k]) for k in range(1, model.njoints)),
        model=model,
        urdf_text=urdf_text,
        locked=tuple(locked),
        **arrays,
    )
