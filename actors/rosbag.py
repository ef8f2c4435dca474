"""ROS 2 bags in and out: `sensor_msgs/msg/JointState` to a trajectory, efforts to a bag.

A bag is what `ros2 bag record` writes (a folder with metadata.yaml, MCAP or SQLite
storage) or a single `.mcap` file; rosbags reads and writes them, with no ROS install.
Joints are matched by name to the robot's coordinates (a name the robot lacks is ignored,
as are its mimic joints, which follow their coordinates). q comes from `position`; dq from
`velocity`, or where a message has none the central difference of the positions over the
header stamps; ddq is the central difference of the velocities (one-sided at the ends).
Every time difference is taken from the stamps' integer nanoseconds: as float seconds
today's epoch keeps only 1e-7 s, 1e-4 of a 2 ms step.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from zendyn.schema import InputError, Robot
from zendyn.schema.notice import Say

__all__ = ["EFFORT_TOPIC", "JointStates", "is_bag", "read_joint_states", "write_efforts"]

EFFORT_TOPIC = "/zendyn/joint_effort"
PROGRESS = 100_000  # messages between two progress lines
JOINT_STATE = "sensor_msgs/msg/JointState"


def is_bag(path: Path) -> bool:
    """A rosbag2 folder (its metadata.yaml) or a single MCAP file."""
    return path.suffix == ".mcap" or (path.is_dir() and (path / "metadata.yaml").is_file())


def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


@dataclass(frozen=True)
class JointStates:
    """A bag's joint states in the robot's coordinates: one row per message, in bag order."""

    stamps: np.ndarray  # (m,) int64 nanoseconds of each message's header stamp
    q: np.ndarray  # (m, n)
    dq: np.ndarray
    ddq: np.ndarray
    rate_hz: float  # the messages' mean rate


def _rate(stamps: np.ndarray) -> float:
    span = int(stamps[-1] - stamps[0])
    return (len(stamps) - 1) * 1e9 / span if span > 0 else 1.0


def _slope(values: np.ndarray, stamps: np.ndarray) -> np.ndarray:
    """d values / dt per row: central differences inside, one-sided at the two ends, with
    the time differences in integer nanoseconds."""
    if len(values) < 2:
        return np.zeros_like(values)
    ahead = np.concatenate([np.arange(1, len(values)), [len(values) - 1]])
    behind = np.concatenate([[0], np.arange(len(values) - 1)])
    dt_ns = stamps[ahead] - stamps[behind]  # int64: exact
    return (values[ahead] - values[behind]) / (dt_ns.astype(float) * 1e-9)[:, None]


def _messages(path: Path, topic: str) -> Iterator[tuple[int, Any]]:
    """(header stamp in ns, message) of every JointState on `topic`, in bag order."""
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.rosbag2.errors import ReaderError

    try:
        with AnyReader([path], default_typestore=_typestore()) as reader:
            connections = [c for c in reader.connections if c.topic == topic]
            if not connections:
                found = ", ".join(sorted({c.topic for c in reader.connections})) or "none"
                msg = f"{path}: no topic {topic} (topics: {found})"
                raise InputError(msg)
            wrong = [c.msgtype for c in connections if c.msgtype != JOINT_STATE]
            if wrong:
                msg = f"{path}: topic {topic} carries {wrong[0]}, expected {JOINT_STATE}"
                raise InputError(msg)
            for connection, _, raw in reader.messages(connections=connections):
                m: Any = reader.deserialize(raw, connection.msgtype)
                yield m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec, m
    except (AnyReaderError, ReaderError, OSError, KeyError, ValueError) as exc:
        msg = f"cannot read bag {path}: {str(exc).splitlines()[0] if str(exc) else exc!r}"
        raise InputError(msg) from None


def read_joint_states(
    path: Path, robot: Robot, topic: str = "/joint_states", say: Say | None = None
) -> JointStates:
    """The joint states of `topic` in `path`, in the robot's coordinates; `InputError` in
    one line for a missing bag, topic or joint, a NaN, a length that disagrees, or two
    messages with one stamp. `say` hears how far the reading is, every PROGRESS messages."""
    stamps, q_rows, dq_rows, has_dq = [], [], [], []
    where: dict[str, int] | None = None
    names: list[str] = []
    for at, (stamp, m) in enumerate(_messages(path, topic)):
        if say is not None and at and at % PROGRESS == 0:
            say(f"read {at:,} messages of {path}")
        if list(m.name) != names:  # the usual bag names its joints alike in every message
            names = list(m.name)
            index = {name: i for i, name in enumerate(names)}
            missing = [c for c in robot.coordinates if c not in index]
            if missing:
                msg = f"{path}: message {at} on {topic} has no joint {missing[0]!r} of {robot.name}"
                raise InputError(msg)
            where = {c: index[c] for c in robot.coordinates}
        assert where is not None
        pos, vel = np.asarray(m.position, dtype=float), np.asarray(m.velocity, dtype=float)
        if len(pos) != len(names) or len(vel) not in (0, len(names)):
            msg = (
                f"{path}: message {at} on {topic} has {len(names)} names, {len(pos)} positions"
                f" and {len(vel)} velocities"
            )
            raise InputError(msg)
        take = list(where.values())
        stamps.append(stamp)
        q_rows.append(pos[take])
        dq_rows.append(vel[take] if len(vel) else np.zeros(robot.n))
        has_dq.append(bool(len(vel)))
    if not stamps:
        msg = f"{path}: topic {topic} has no messages"
        raise InputError(msg)
    t = np.asarray(stamps, dtype=np.int64)
    repeated = np.flatnonzero(np.diff(t) <= 0)
    if len(repeated):
        i = int(repeated[0])
        msg = f"{path}: messages {i} and {i + 1} on {topic} are not after one another in time"
        raise InputError(msg)
    q, dq = np.array(q_rows), np.array(dq_rows)
    if not (np.isfinite(q).all() and np.isfinite(dq).all()):
        bad = int(np.flatnonzero(~(np.isfinite(q).all(1) & np.isfinite(dq).all(1)))[0])
        msg = f"{path}: message {bad} on {topic} has a non-finite position or velocity"
        raise InputError(msg)
    none = ~np.asarray(has_dq)
    if none.any():
        dq[none] = _slope(q, t)[none]
    return JointStates(t, q, dq, _slope(dq, t), _rate(t))


def write_efforts(
    path: Path, robot: Robot, stamps: np.ndarray, q: np.ndarray, dq: np.ndarray,
    tau: np.ndarray, say: Say | None = None,
) -> None:  # fmt: skip
    """A single-file MCAP rosbag2 with `EFFORT_TOPIC`: per tick a JointState with the input's
    stamp, the robot's coordinates, the position and velocity used and effort = tau."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    if path.suffix != ".mcap":
        msg = f"--out {path}: a bag is written as one .mcap file"
        raise InputError(msg)
    store = _typestore()
    types = store.types
    state, header, time = (types[t] for t in (JOINT_STATE, "std_msgs/msg/Header",
                                               "builtin_interfaces/msg/Time"))  # fmt: skip
    names = list(robot.coordinates)
    empty = np.zeros(0)
    q, dq, tau = (np.ascontiguousarray(a, dtype=float) for a in (q, dq, tau))  # CDR: rows
    with tempfile.TemporaryDirectory(dir=path.parent) as folder:
        bag = Path(folder) / "bag"
        with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            connection = writer.add_connection(EFFORT_TOPIC, JOINT_STATE, typestore=store)
            for at, ns in enumerate(int(s) for s in stamps):
                if say is not None and at and at % PROGRESS == 0:
                    say(f"wrote {at:,} messages of {path}")
                stamp = time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
                message = state(header=header(stamp=stamp, frame_id=""), name=names,
                                position=q[at], velocity=dq[at] if dq.size else empty,
                                effort=tau[at])  # fmt: skip
                writer.write(connection, ns, store.serialize_cdr(message, JOINT_STATE))
        shutil.move(str(next(bag.glob("*.mcap"))), path)
