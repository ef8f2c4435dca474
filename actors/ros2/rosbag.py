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

import functools
import shutil
import struct
import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from zendyn.schema import InputError, Robot
from zendyn.schema.notice import Say

from . import jointstate_cdr, mcap_scan
from .mcap_scan import Messages, compressed_one_by_one

__all__ = [
    "EFFORT_TOPIC", "JOINT_STATE", "JointStates", "is_bag", "read_joint_states", "typestore",
    "write_efforts",
]  # fmt: skip

EFFORT_TOPIC = "/zendyn/joint_effort"
PROGRESS = 100_000  # messages between two progress lines
JOINT_STATE = "sensor_msgs/msg/JointState"


def is_bag(path: Path) -> bool:
    """A rosbag2 folder (its metadata.yaml) or a single MCAP file."""
    return path.suffix == ".mcap" or (path.is_dir() and (path / "metadata.yaml").is_file())


@functools.cache
def typestore() -> Any:
    """rosbags' message types of ROS 2 Jazzy (JointState is one type in every distribution,
    with one RIHS01 hash), built once per process."""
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


def _mcap_file(path: Path) -> Path | None:
    """The one MCAP file of a bag (a .mcap, or a folder of one whose messages are not
    compressed one by one), for `mcap_scan`; None for any other bag."""
    if path.suffix == ".mcap":
        return path
    files = [f for f in path.iterdir() if f.name != "metadata.yaml"]
    metadata = (path / "metadata.yaml").read_text(errors="replace")
    if len(files) != 1 or files[0].suffix != ".mcap" or compressed_one_by_one(metadata):
        return None
    return files[0]


def _in_blocks(chunks: Iterator[Messages]) -> Iterator[Messages]:
    """The same messages, PROGRESS at a time (the last block may be shorter): rows while
    every chunk's are rows of one width, else each message's bytes."""
    pieces: list[Messages] = []
    held = 0
    for chunk in chunks:
        pieces.append(chunk)
        held += len(chunk)
        while held >= PROGRESS:
            block = _joined(pieces)
            pieces, held = [block[PROGRESS:]], held - PROGRESS
            yield block[:PROGRESS]
    if held:
        yield _joined(pieces)


def _joined(pieces: list[Messages]) -> Messages:
    """Blocks of messages as one: rows if all are rows of one width, else bytes."""
    rows = [p for p in pieces if isinstance(p, np.ndarray)]
    if len(rows) == len(pieces) and len({r.shape[1] for r in rows}) == 1:
        return np.concatenate(rows)
    return [bytes(m) for p in pieces for m in p]


def _unreadable(path: Path, exc: Exception) -> InputError:
    """The one-line error of a bag that cannot be read: the first line of the reason."""
    return InputError(f"cannot read bag {path}: {str(exc).splitlines()[0] if str(exc) else exc!r}")


def _checked(path: Path, topic: str, channels: Iterable[tuple[str, str]]) -> None:
    """`InputError` unless the bag's `channels` ((topic, type) each) have `topic`, of
    JointState only."""
    found: dict[str, set[str]] = {}
    for name, msgtype in channels:
        found.setdefault(name, set()).add(msgtype)
    if topic not in found:
        msg = f"{path}: no topic {topic} (topics: {', '.join(sorted(found)) or 'none'})"
        raise InputError(msg)
    wrong = sorted(found[topic] - {JOINT_STATE})
    if wrong:
        msg = f"{path}: topic {topic} carries {wrong[0]}, expected {JOINT_STATE}"
        raise InputError(msg)


def _blocks(path: Path, topic: str, say: Say | None) -> Iterator[Messages]:
    """The CDR bytes of every JointState on `topic`, in bag order, PROGRESS messages at a
    time (a bag of millions is never held as Python objects all at once); `say` hears how
    far the reading is after each block. An MCAP bag as rosbag2 writes it is read by
    `mcap_scan`, any other by rosbags."""
    try:
        file = _mcap_file(path)
        scanned = None if file is None else mcap_scan.scan(file)
    except (OSError, ValueError, struct.error) as exc:
        raise _unreadable(path, exc) from None
    if scanned is None:
        yield from _blocks_by_rosbags(path, topic, say)
        return
    _checked(path, topic, scanned.channels.values())
    ids = {c for c, (name, _) in scanned.channels.items() if name == topic}
    total, read = sum(scanned.counts.get(c, 0) for c in ids), 0
    try:
        for block in _in_blocks(scanned.messages(ids)):
            read += len(block)
            yield block
            if say is not None and len(block) == PROGRESS:
                say(f"reading {path}: {read:,} of {total:,} messages")
    except (OSError, ValueError, struct.error) as exc:
        raise _unreadable(path, exc) from None


def _blocks_by_rosbags(path: Path, topic: str, say: Say | None) -> Iterator[list[bytes]]:
    """`_blocks` through rosbags' reader, message by message."""
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.rosbag2.errors import ReaderError

    try:
        with AnyReader([path], default_typestore=typestore()) as reader:
            _checked(path, topic, ((c.topic, c.msgtype) for c in reader.connections))
            connections = [c for c in reader.connections if c.topic == topic]
            block: list[bytes] = []
            read = 0
            for _, _, raw in reader.messages(connections=connections):
                block.append(bytes(raw))
                if len(block) == PROGRESS:
                    read += len(block)
                    yield block
                    block = []
                    if say is not None:
                        say(f"reading {path}: {read:,} of {_count(connections):,} messages")
            if block:
                yield block
    except (AnyReaderError, ReaderError, OSError, KeyError, ValueError) as exc:
        raise _unreadable(path, exc) from None


def _count(connections: list[Any]) -> int:
    """Messages on these connections, as the bag's index counts them."""
    return sum(int(c.msgcount) for c in connections)


@dataclass
class _Batch:
    """Consecutive messages that name the same joints: their stamps, positions, velocities."""

    names: list[str]
    stamps: list[int]
    position: list[np.ndarray]
    velocity: list[np.ndarray]


def _batches(raws: Messages, store: Any) -> list[_Batch]:
    """The messages by runs of one joint list: one run, decoded as a whole, when they share
    one CDR layout (`jointstate_cdr`), else message by message (rosbags' `store`)."""
    shared = jointstate_cdr.decode(raws)
    if shared is not None:
        layout, stamps, rows = shared
        names = [n.decode() for n in layout.names]
        return [_Batch(names, stamps.tolist(), [layout.values(rows, 0)], [layout.values(rows, 1)])]
    batches: list[_Batch] = []
    for raw in raws if isinstance(raws, list) else [r.tobytes() for r in raws]:
        m = store.deserialize_cdr(raw, JOINT_STATE)
        stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
        if not batches or batches[-1].names != list(m.name):
            batches.append(_Batch(list(m.name), [], [], []))
        b = batches[-1]
        b.stamps.append(stamp)
        b.position.append(np.asarray(m.position, dtype=float)[None])
        b.velocity.append(np.asarray(m.velocity, dtype=float)[None])
    return batches


def read_joint_states(
    path: Path, robot: Robot, topic: str = "/joint_states", say: Say | None = None
) -> JointStates:
    """The joint states of `topic` in `path`, in the robot's coordinates; `InputError` in
    one line for a missing bag, topic or joint, a NaN, a length that disagrees, or two
    messages out of time order. `say` hears how far the reading is (`_blocks`)."""
    store = typestore()  # JointState is one type in every distribution (one RIHS01 hash)
    stamps, q_rows, dq_rows, has_dq = [], [], [], []
    first = 0
    batches = (b for raws in _blocks(path, topic, say) for b in _batches(raws, store))
    for b in batches:
        index = {name: i for i, name in enumerate(b.names)}
        missing = [c for c in robot.coordinates if c not in index]
        if missing:
            msg = f"{path}: message {first} on {topic} has no joint {missing[0]!r} of {robot.name}"
            raise InputError(msg)
        take = [index[c] for c in robot.coordinates]
        for at, (pos, vel) in enumerate(zip(b.position, b.velocity, strict=True)):
            if pos.shape[1] != len(b.names) or vel.shape[1] not in (0, len(b.names)):
                msg = (
                    f"{path}: message {first + at} on {topic} has {len(b.names)} names,"
                    f" {pos.shape[1]} positions and {vel.shape[1]} velocities"
                )
                raise InputError(msg)
            q_rows.append(pos[:, take])
            dq_rows.append(vel[:, take] if vel.shape[1] else np.zeros((len(pos), robot.n)))
            has_dq.append(np.full(len(pos), bool(vel.shape[1])))
        stamps += b.stamps
        first += len(b.stamps)
    if not stamps:
        msg = f"{path}: topic {topic} has no messages"
        raise InputError(msg)
    t = np.asarray(stamps, dtype=np.int64)
    repeated = np.flatnonzero(np.diff(t) <= 0)
    if len(repeated):
        i = int(repeated[0])
        msg = f"{path}: messages {i} and {i + 1} on {topic} are not after one another in time"
        raise InputError(msg)
    q, dq = np.concatenate(q_rows), np.concatenate(dq_rows)
    finite = np.isfinite(q).all(1) & np.isfinite(dq).all(1)
    if not finite.all():
        bad = int(np.flatnonzero(~finite)[0])
        msg = f"{path}: message {bad} on {topic} has a non-finite position or velocity"
        raise InputError(msg)
    none = ~np.concatenate(has_dq)
    if none.any():
        dq[none] = _slope(q, t)[none]
    return JointStates(t, q, dq, _slope(dq, t), _rate(t))


def write_efforts(
    path: Path, robot: Robot, stamps: np.ndarray, q: np.ndarray, dq: np.ndarray,
    tau: np.ndarray, say: Say | None = None,
) -> None:  # fmt: skip
    """A single-file MCAP rosbag2 with `EFFORT_TOPIC`: per tick a JointState with the input's
    stamp, the robot's coordinates, the position and velocity used and effort = tau; `say`
    hears how far the writing is every PROGRESS messages."""
    from .mcap_rows import rows_writer, write_rows

    if path.suffix != ".mcap":
        msg = f"--out {path}: a bag is written as one .mcap file"
        raise InputError(msg)
    names = tuple(c.encode() for c in robot.coordinates)
    layout = jointstate_cdr.Layout.of(b"", names, (robot.n, robot.n, robot.n))
    stamps = np.asarray(stamps, dtype=np.int64)
    rows = jointstate_cdr.encode(layout, stamps, (q, dq, tau))
    with tempfile.TemporaryDirectory(dir=path.parent) as folder:
        with rows_writer(Path(folder) / "bag") as writer:
            connection = writer.add_connection(EFFORT_TOPIC, JOINT_STATE, typestore=typestore())
            for at in range(0, len(rows), PROGRESS):
                done = min(at + PROGRESS, len(rows))
                write_rows(writer, connection, stamps[at:done], rows[at:done])
                if say is not None and done - at == PROGRESS:
                    say(f"writing {path}: {done:,} of {len(rows):,} messages")
        shutil.move(str(next((Path(folder) / "bag").glob("*.mcap"))), path)
