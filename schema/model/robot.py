"""Robot models: a URDF (or a built-in arm of example-robot-data) read through Pinocchio.

The `Robot` is the constant half of the model (Pinocchio's `Model`): joint tree, joint
placements and axes, link inertias and armature, in zendyn's coordinates (1-based link
indices k = 1..links as in the paper). Fixed joints are merged into their parent body exactly
as Pinocchio merges them, because the inertias come from Pinocchio. A mimic joint
(q_k = multiplier * q_j + offset) is a link of its own, driven by the coordinate of the joint
it follows: the robot has one generalised coordinate per independent joint, in Pinocchio's
order (its mimic model, `buildModelFromUrdf(..., mimic=True)`).
"""

from __future__ import annotations

import contextlib
import functools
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

from ..errors import RobotError

__all__ = [
    "BUILTIN_ROBOTS",
    "Robot",
    "builtin_robot_path",
    "load_robot",
    "robot_from_model",
    "robot_from_urdf_text",
    "robots_root",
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


def robots_root() -> Path:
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
    return robots_root() / BUILTIN_ROBOTS[name][0]


@dataclass(frozen=True, eq=False)
class Robot:
    """A serial chain or kinematic tree of one-DoF joints, one per link; arrays are read-only.

    Link k's frame is joint k's frame (after the joint's motion); `parents[k-1]` is the
    link that joint k is attached to (0 = the base). `placements[k-1]` is the 4x4
    placement of joint k in its parent's frame at q = 0 (Pinocchio's `jointPlacements`),
    `axes[k-1]` the unit axis in joint k's frame. Joint k's value is
    `multiplier[k-1] * q[coordinate[k-1]] + offset[k-1]` (1 and 0 but for a mimic joint).
    """

    name: str
    urdf: Path
    joint_names: tuple[str, ...]  # (links,) every movable joint, mimic joints included
    prismatic: np.ndarray  # (links,) bool
    parents: tuple[int, ...]
    placements: np.ndarray  # (links, 4, 4)
    axes: np.ndarray  # (links, 3)
    mass: np.ndarray  # (links,)
    com: np.ndarray  # (links, 3), in link k's frame
    inertia: np.ndarray  # (links, 3, 3), rotational inertia about the COM, link frame
    coordinate: np.ndarray  # (links,) int: the generalised coordinate driving joint k (0-based)
    multiplier: np.ndarray  # (links,)
    offset: np.ndarray  # (links,)
    coordinates: tuple[str, ...]  # (n,) the independent joints, in Pinocchio's order
    armature: np.ndarray  # (n,)
    lower: np.ndarray  # (n,) position limits (-inf where none)
    upper: np.ndarray  # (n,)
    model: pin.Model  # the Pinocchio model the robot was read from (the reference)
    urdf_text: str = ""  # the URDF it was built from ("" for a hand-made model)
    locked: tuple[str, ...] = ()  # joints locked when building it

    @property
    def n(self) -> int:
        """Number of degrees of freedom: generalised coordinates, one per independent joint."""
        return len(self.coordinates)

    @property
    def links(self) -> int:
        """Number of links (movable joints), mimic joints included: n without them."""
        return len(self.joint_names)

    @functools.cached_property
    def coordinate_links(self) -> tuple[int, ...]:
        """The link (0-based) of each coordinate's own joint, in coordinate order."""
        return tuple(self.joint_names.index(name) for name in self.coordinates)

    @functools.cached_property
    def mimic(self) -> tuple[int, ...]:
        """The links whose joints are mimic joints (1-based)."""
        independent = set(self.coordinate_links)
        return tuple(k for k in range(1, self.links + 1) if k - 1 not in independent)

    def coordinate_prismatic(self) -> np.ndarray:
        """(n,) bool: which generalised coordinates are lengths (of a prismatic joint)."""
        return self.prismatic[list(self.coordinate_links)]

    @functools.cached_property
    def free_model(self) -> pin.Model:
        """Pinocchio's model of the URDF with every joint free (mimic joints as joints of
        their own): the oracle's for a robot with mimic joints, parsed once per robot."""
        return pin.buildModelFromXML(self.urdf_text)

    def joint_values(self, q: np.ndarray) -> np.ndarray:
        """Every link's joint value (..., links) from the coordinates q (..., n)."""
        return self.multiplier * np.asarray(q)[..., self.coordinate] + self.offset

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


def _check_xml(text: str, where: str) -> None:
    """Refuse text that is not XML with a <robot> root, in one line (before Pinocchio)."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        msg = f"malformed URDF {where}: {exc}"
        raise RobotError(msg) from None
    if root.tag != "robot":
        msg = f"malformed URDF {where}: root element is <{root.tag}>, expected <robot>"
        raise RobotError(msg)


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


def _reason(exc: Exception) -> str:
    """The line of a Pinocchio exception that says why: its hint, its message or its first
    (a C++ check's text starts with the file and function it failed in)."""
    lines = [line.strip() for line in str(exc).strip().splitlines() if line.strip()]
    for label in ("hint:", "message:"):
        said = [line.removeprefix(label).strip() for line in lines if line.startswith(label)]
        if said and said[0]:
            return said[0]
    return lines[0] if lines else type(exc).__name__


def _mimic_refusal(text: str, where: str, reason: str) -> str | None:
    """The one line for a URDF whose mimic joints Pinocchio cannot build (None if that is
    not the reason): which joint follows which, and why that cannot be built."""
    if "mimic" not in reason:
        return None
    joints = ET.fromstring(text).findall("joint")  # not the <joint>s of <transmission>s
    movable = {j.get("name") for j in joints if j.get("type") != "fixed"}
    follows = {j.get("name"): m.get("joint") for j in joints if (m := j.find("mimic")) is not None}
    whys = {
        "which is not a movable joint of the URDF": lambda p: p not in movable,
        "itself a mimic joint (Pinocchio follows independent joints only)": lambda p: p in follows,
    }
    for why, applies in whys.items():
        bad = [(name, p) for name, p in follows.items() if applies(p)]
        if bad:
            also = f" ({len(bad) - 1} more alike)" if len(bad) > 1 else ""
            name, parent = bad[0]
            return f"unsupported URDF {where}: mimic joint {name!r} follows {parent!r}, {why}{also}"
    return f"unsupported URDF {where}: Pinocchio cannot build its mimic joints ({reason})"


def _build_model(text: str, where: str, locked: tuple[str, ...]) -> pin.Model:
    """Pinocchio's model of the URDF `text`; a refusal is one line naming the parser's
    reason (what it printed, such as urdfdom's "No name given for the robot.")."""
    try:
        with _captured_stderr() as printed:  # locked joints (panda's fingers) are not mimicked
            model = pin.buildModelFromXML(text, mimic=not locked)
    except (RuntimeError, ValueError) as exc:
        said = [
            line.removeprefix("Error:").strip() for line in printed if not line.startswith("at ")
        ]
        first = _reason(exc)
        msg = (
            _mimic_refusal(text, where, first)
            or f"malformed URDF {where}: {'; '.join([*said, first])}"
        )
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
    _check_xml(text, where)
    return robot_from_model(_build_model(text, where, locked), name, urdf, text, locked)


def load_robot(robot: str | os.PathLike[str]) -> Robot:
    """Load a built-in robot by name, or any URDF by path, as a zendyn `Robot`.

    Raises `RobotError` with one line naming the problem: a missing or malformed file, an
    unknown name, or an unsupported joint (floating, planar, spherical, ...).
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


def _joint(
    model: pin.Model, data: pin.Data, k: int, path: Path
) -> tuple[bool, np.ndarray, float, float]:
    """Joint k of `model`: (prismatic, unit axis in its frame, multiplier, offset)."""
    jname, kind = model.names[k], model.joints[k].shortname().removeprefix("JointModel")
    if kind not in _REVOLUTE | _PRISMATIC | {"Mimic"}:
        msg = f"unsupported joint {jname!r} of type {kind} in {path}"
        raise RobotError(msg)
    motion = np.asarray(data.joints[k].S).reshape(6)  # [linear, angular], times the multiplier
    multiplier, offset, prismatic = 1.0, 0.0, kind in _PRISMATIC
    if kind == "Mimic":
        mimic = model.joints[k].extract()
        multiplier, offset = float(mimic.scaling), float(mimic.offset)
        if multiplier == 0.0:
            msg = f"mimic joint {jname!r} in {path} has multiplier 0: it does not move"
            raise RobotError(msg)
        prismatic = not motion[3:].any()
    axis = (motion[:3] if prismatic else motion[3:]) / multiplier
    return prismatic, axis, multiplier, offset


def robot_from_model(
    model: pin.Model,
    name: str,
    urdf: Path | None = None,
    urdf_text: str = "",
    locked: tuple[str, ...] = (),
) -> Robot:
    """A zendyn `Robot` from a Pinocchio model (e.g. one whose `armature` you have set),
    mimic joints included; `urdf_text` and `locked` record where the model came from, so
    other processes can rebuild it."""
    path = urdf or Path(f"<{name}>")
    if model.njoints < 2:
        msg = f"robot {name!r} has no movable joints"
        raise RobotError(msg)
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    joints = [_joint(model, data, k, path) for k in range(1, model.njoints)]
    independent = [k for k in range(1, model.njoints) if model.joints[k].nv == 1]
    n = model.nv
    q_lo, q_hi = np.full(n, -np.inf), np.full(n, np.inf)
    for k in independent:
        j = model.joints[k]
        if j.nq == 1:
            q_lo[j.idx_v] = model.lowerPositionLimit[j.idx_q]
            q_hi[j.idx_v] = model.upperPositionLimit[j.idx_q]
    inertias = [model.inertias[k] for k in range(1, model.njoints)]
    arrays = {
        "prismatic": np.array([j[0] for j in joints], dtype=bool),
        "placements": np.array(
            [model.jointPlacements[k].homogeneous for k in range(1, model.njoints)]
        ),
        "axes": np.array([j[1] for j in joints], dtype=float),
        "mass": np.array([i.mass for i in inertias]),
        "com": np.array([i.lever for i in inertias]),
        "inertia": np.array([i.inertia for i in inertias]),
        "coordinate": np.array([model.joints[k].idx_v for k in range(1, model.njoints)], dtype=int),
        "multiplier": np.array([j[2] for j in joints]),
        "offset": np.array([j[3] for j in joints]),
        "armature": np.array(model.armature, dtype=float),
        "lower": q_lo,
        "upper": q_hi,
    }
    for value in arrays.values():
        value.setflags(write=False)
    return Robot(
        name=name,
        urdf=path,
        joint_names=tuple(model.names[k] for k in range(1, model.njoints)),
        coordinates=tuple(
            model.names[k] for k in sorted(independent, key=lambda k: model.joints[k].idx_v)
        ),
        parents=tuple(int(model.parents[k]) for k in range(1, model.njoints)),
        model=model,
        urdf_text=urdf_text,
        locked=tuple(locked),
        **arrays,
    )
