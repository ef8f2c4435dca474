"""The typed events the runtime's cores take and the instructions they give back.

A shell (over Zenoh: zendyn.actors.shells.run, zendyn.actors.shells.worker; in memory:
zendyn.actors.core.local) turns what arrives into these events and carries the instructions
out; the cores (zendyn.actors.core.driver_core, zendyn.actors.core.worker_core) decide. Every event
carries the time it happened on, so the cores need no clock. docs/architecture.md lists
them with the path a frame takes.

They are slotted dataclasses, not frozen ones (nothing changes one once made): a batch
makes several on its path, and a frozen one cost 2.0 µs to make here against 0.5 µs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .placement import Placement
from .recovery import Recovery
from .state import Channel, Instruction

__all__ = [
    "Adopt",
    "Announce",
    "Deliver",
    "DriverEvent",
    "DriverInstruction",
    "DriverSeen",
    "Fail",
    "FaultInjected",
    "FrameIn",
    "HostToken",
    "Leave",
    "MalformedIn",
    "Placed",
    "PlacementIn",
    "Publish",
    "PublishPlacement",
    "ReadyIn",
    "Recovered",
    "Redriven",
    "Rejected",
    "ResultIn",
    "SeenIn",
    "StaleIn",
    "StopIn",
    "StopSending",
    "Store",
    "Timer",
    "WorkerEvent",
    "WorkerInstruction",
    "WorkerToken",
]


# --- both ---------------------------------------------------------------------------
@dataclass(slots=True)
class Timer:
    """Time passed: `now` on the clock the events' times use."""

    now: float


@dataclass(slots=True)
class Rejected:
    """A message refused as malformed: `what` on `key`. Control messages (`control`) are
    counted by kind; frames by the core that refused them."""

    what: str
    key: str
    error: Exception | str
    control: bool = False


# --- the driver's events --------------------------------------------------------------
@dataclass(slots=True)
class WorkerToken:
    """A worker's liveliness token appeared (`alive`) or went, at `now`."""

    worker: str
    alive: bool
    now: float


@dataclass(slots=True)
class HostToken:
    """A worker announced its host (`alive`), or that token went."""

    worker: str
    host: str
    alive: bool
    now: float


@dataclass(slots=True)
class ReadyIn:
    """A worker's ready message (JSON, maybe malformed) on `key`."""

    worker: str
    key: str
    payload: bytes
    now: float


@dataclass(slots=True)
class SeenIn:
    """A worker's telemetry counters arrived at `now` (its last sign of life)."""

    worker: str
    now: float


@dataclass(slots=True)
class ResultIn:
    """A frame on the sink link of `worker` (`key`), tagged `tag`, at `now`."""

    worker: str
    key: str
    payload: bytes
    tag: bytes | None
    now: float


@dataclass(slots=True)
class FaultInjected:
    """The shell injected a fault into `worker` at `now` (a chaos kill): the fault's time."""

    worker: str
    now: float


@dataclass(slots=True)
class StopSending:
    """The user stopped the run (Ctrl-C, SIGTERM) at `now`: send no new batch; the ones in
    flight still complete, so the run ends with every tick it sent."""

    now: float


@dataclass(slots=True)
class Arrived:
    """A live source has the states of its first `ticks` ticks at `now`: those may be sent."""

    ticks: int
    now: float


DriverEvent = (
    WorkerToken | HostToken | ReadyIn | SeenIn | ResultIn | FaultInjected | StopSending | Arrived
    | Timer
)  # fmt: skip


# --- the driver's instructions --------------------------------------------------------
@dataclass(slots=True)
class PublishPlacement:
    """Publish `placement`; the workers answer with ready messages."""

    placement: Placement


@dataclass(slots=True)
class Placed:
    """Every worker of `placement` took it: results now come under it."""

    placement: Placement


@dataclass(slots=True)
class Publish:
    """Send the batch of ticks [first, first + count) to `lane` (None: to the public keys
    only); `again`: once more, after a fault or an expiry."""

    first: int
    count: int
    lane: int | None
    again: bool = False


@dataclass(slots=True)
class Deliver:
    """Q_D of ticks [first, first + len(tau)), complete: the next in tick order."""

    first: int
    tau: np.ndarray


@dataclass(slots=True)
class Redriven:
    """The batch at `first` did not complete within `after` seconds: driven again."""

    first: int
    after: float


@dataclass(slots=True)
class Recovered:
    """A re-placement after `events` (lost or joined workers) is published and taken."""

    events: tuple[Recovery, ...]
    version: int


@dataclass(slots=True)
class Fail:
    """The run cannot go on: a one-line reason."""

    message: str


DriverInstruction = (
    PublishPlacement | Placed | Publish | Deliver | Rejected | Redriven | Recovered | Fail
)


# --- a worker's events ---------------------------------------------------------------------------
@dataclass(slots=True)
class FrameIn:
    """A decoded frame for ticks [first, first + count) on `channel`, received while the
    worker held placement `version`, at time `now`."""

    channel: Channel
    first: int
    count: int
    now: float
    version: int


@dataclass(slots=True)
class StaleIn:
    """A frame tagged with another placement, dropped undecoded where it arrived."""


@dataclass(slots=True)
class MalformedIn:
    """A frame that did not decode, or fell off the run's grid, on `channel`."""

    channel: Channel
    error: Exception


@dataclass(slots=True)
class PlacementIn:
    """A placement published by the driver (its JSON), maybe not a valid one."""

    payload: bytes


@dataclass(slots=True)
class StopIn:
    """The stop signal's payload (the id of the run it stops)."""

    payload: bytes


@dataclass(slots=True)
class DriverSeen:
    """The driver's liveliness token appeared (`alive`) or went, at `now`."""

    alive: bool
    now: float


WorkerEvent = FrameIn | StaleIn | MalformedIn | PlacementIn | StopIn | DriverSeen | Timer


# --- a worker's instructions, beyond WorkerState's (Advance, Expire) ----------------
@dataclass(slots=True)
class Store:
    """The frame just handled is admitted: write its values into its batch (first of the
    instructions it calls for)."""

    batch: int
    channel: Channel


@dataclass(slots=True)
class Adopt:
    """Take `placement`: build its actors (`WorkerCore.took` when done)."""

    placement: Placement


@dataclass(slots=True)
class Announce:
    """Say again that `placement`, the one held, is taken (its ready message): it was
    published again, so the driver may not have heard the first."""

    placement: Placement


@dataclass(slots=True)
class Leave:
    """Leave the run, for `reason`."""

    reason: str


WorkerInstruction = Instruction | Store | Adopt | Announce | Rejected | Leave
