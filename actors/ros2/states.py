"""A live topic's JointStates, one at a time, as robot states: q, dq, ddq in its coordinates.

No I/O. Each message's CDR is read (`jointstate_cdr`, the last message's layout tried
first; rosbags for any other), its joints matched by name to the robot's coordinates (a
name the robot lacks is ignored), dq taken from `velocity` or, where a message has none,
the backward difference of the positions, and ddq the backward difference of the
velocities, both over the header stamps in integer nanoseconds (the first message's 0).
A message that cannot be a state is refused with the kind of fault (`FAULTS`), which the
caller counts: a live stream goes on past a bad message.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from zendyn.schema import Robot

from ..data.wire import all_finite
from . import jointstate_cdr
from .rosbag import JOINT_STATE, typestore

__all__ = ["FAULTS", "JointStateStream", "State", "StateError"]

FAULTS = {
    "type": "a message of another type or type hash on the topic",
    "cdr": "bytes that are not a JointState's CDR",
    "joints": "a JointState without one of the robot's joints",
    "lengths": "a JointState whose array lengths disagree with its names",
    "nan": "a non-finite position or velocity",
    "stamp": "a stamp not after the previous message's",
    "overrun": "a message that came while the run was a ring's worth of ticks behind",
}


@dataclass(slots=True)  # not frozen: one a message, and a frozen one costs 4x to make
class State:
    """One message as a robot state: its stamp (int64 ns) and q, dq, ddq (n,)."""

    stamp: int
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray


class StateError(Exception):
    """A message that is no state: `kind` is one of `FAULTS`, `detail` says which part."""

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{FAULTS[kind]}: {detail}")
        self.kind = kind


class JointStateStream:
    """Turns a topic's messages, in arrival order, into `State`s of `robot`."""

    def __init__(self, robot: Robot) -> None:
        self.robot = robot
        self._layout: jointstate_cdr.Layout | None = None  # the last message's, tried first
        self._names: tuple[str, ...] = ()
        self._take: dict[tuple[str, ...], np.ndarray] = {}
        self._last: State | None = None

    def _read(self, raw: bytes) -> tuple[int, tuple[str, ...], np.ndarray, np.ndarray]:
        """(stamp, names, position, velocity) of one message."""
        if self._layout is None or not self._layout.fits(raw):
            self._layout = jointstate_cdr.Layout.read(raw)
            if self._layout is not None:
                self._names = tuple(n.decode() for n in self._layout.names)
        if self._layout is not None:
            stamp, position, velocity = self._layout.one(raw)
            return stamp, self._names, position, velocity
        try:
            m = typestore().deserialize_cdr(raw, JOINT_STATE)
        except Exception as exc:  # rosbags raises many kinds for bytes of another layout
            raise StateError("cdr", f"{type(exc).__name__}: {exc}") from None
        stamp = int(m.header.stamp.sec) * 1_000_000_000 + int(m.header.stamp.nanosec)
        position = np.asarray(m.position, dtype=float)
        return stamp, tuple(m.name), position, np.asarray(m.velocity, dtype=float)

    def _order(self, names: tuple[str, ...]) -> np.ndarray:
        """Where each of the robot's coordinates is among `names`."""
        if names not in self._take:
            index = {name: i for i, name in enumerate(names)}
            missing = [c for c in self.robot.coordinates if c not in index]
            if missing:
                raise StateError("joints", f"no joint {missing[0]!r} of {self.robot.name}")
            self._take[names] = np.array([index[c] for c in self.robot.coordinates])
        return self._take[names]

    def state(self, raw: bytes) -> State:
        """The state `raw` gives after the messages before it; `StateError` if none."""
        stamp, names, position, velocity = self._read(raw)
        if len(position) != len(names) or len(velocity) not in (0, len(names)):
            detail = f"{len(names)} names, {len(position)} positions, {len(velocity)} velocities"
            raise StateError("lengths", detail)
        take = self._order(names)
        q = position[take]
        if not (all_finite(q) and all_finite(velocity)):
            raise StateError("nan", f"at stamp {stamp} ns")
        last = self._last
        if last is None:
            ddq = np.zeros(self.robot.n)
            dq = velocity[take] if len(velocity) else ddq
        elif stamp <= last.stamp:
            raise StateError("stamp", f"{stamp} ns after {last.stamp} ns")
        else:
            dt = (stamp - last.stamp) * 1e-9  # from int64 ns: exact
            dq = velocity[take] if len(velocity) else (q - last.q) / dt
            ddq = (dq - last.dq) / dt
        self._last = State(stamp, q, dq, ddq)
        return self._last
