"""The worker's state machine: what to do when values arrive. It does no I/O.

A worker's inputs arrive on *channels* (`Channel`): one per source key it reads (q, dq,
ddq, fext) and one per worker that sends it a coalesced link message (or, in a cycle of
workers, one per part of that link); it sends links to destinations (`Dest`). For every
batch of ticks the state
remembers which channels have arrived and answers with instructions:
- `Fire(batch, group)`: every input of the group is there (its channels, and the groups
  before it that feed it, have delivered); run its kernel;
- `Send(batch, dst)`: everything the link to `dst` carries has been computed;
- `Release(batch)`: all channels arrived, all groups fired, all links sent: free it;
- `Duplicate(batch, channel)`: a channel already seen for that batch (or a batch released
  less than the expiry ago): ignored, which keeps actors idempotent by tick. A frame of a
  batch released longer ago is its batch driven again (the driver redrives a batch that did
  not complete in its expiry, twice the workers'): the batch opens anew, so every worker of
  its lane computes and sends it again and a worker that had expired it half-filled gets
  every input once more;
- `Expire(batch, missing)`: a batch whose inputs did not all arrive within the expiry.

State (all per batch): `pending` batch -> `_Batch` (arrived channel mask, fired groups,
sent links, first arrival time); `released`, the recent released batch ids and when.
"""

from __future__ import annotations

import functools
import operator
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple, TypeVar

from zendyn.schema import NodeId, Plan

__all__ = [
    "Channel",
    "Dest",
    "Duplicate",
    "Expire",
    "Fire",
    "Fires",
    "Instruction",
    "Release",
    "Send",
    "Wiring",
    "WorkerState",
    "merge_fires",
    "wire",
]


class Channel(NamedTuple):
    """A worker's input: the link from `sender` (a worker, or the driver), whole or its part
    of one emerged depth (`depth`, in a cycle of workers); or (`key`) the public key of the
    source kind `sender`."""

    sender: str
    depth: int | None = None
    key: bool = False

    def __str__(self) -> str:
        """Its name in telemetry (layouts, events): `w:<sender>[~<depth>]` or `src:<kind>`."""
        return f"src:{self.sender}" if self.key else f"w:{Dest(self.sender, self.depth)}"


class Dest(NamedTuple):
    """Where a worker sends a link: a worker or the sink, whole or its part of one depth."""

    receiver: str
    depth: int | None = None

    def __str__(self) -> str:
        """`<receiver>[~<depth>]`, also the last chunk of the link's key (RunKeys.link)."""
        return self.receiver if self.depth is None else f"{self.receiver}~{self.depth}"


@dataclass(frozen=True)
class Fire:
    batch: int
    group: int


@dataclass(frozen=True)
class Send:
    batch: int
    dst: Dest


@dataclass(frozen=True)
class Release:
    batch: int


@dataclass(frozen=True)
class Duplicate:
    batch: int
    channel: Channel


@dataclass(frozen=True)
class Expire:
    batch: int
    missing: tuple[Channel, ...]


Instruction = Fire | Send | Release | Duplicate | Expire
T = TypeVar("T")


@dataclass(frozen=True)
class Fires:
    """Consecutive `Fire`s of one batch, for a shell to run in one compiled call."""

    batch: int
    groups: tuple[int, ...]


def merge_fires(todo: Sequence[T]) -> list[T | Fires]:
    """`todo` with every run of consecutive `Fire`s of one batch as one `Fires` (the state
    answers an arrival with all the groups it makes ready, in plan order)."""
    out: list[T | Fires] = []
    run: list[int] = []  # the groups of the run of Fires being gathered, of batch `batch`
    batch = 0
    for ins in todo:
        if isinstance(ins, Fire) and run and ins.batch == batch:
            run.append(ins.group)
            continue
        if run:
            out.append(Fires(batch, tuple(run)))
            run = []
        if isinstance(ins, Fire):
            batch, run = ins.batch, [ins.group]
        else:
            out.append(ins)
    if run:
        out.append(Fires(batch, tuple(run)))
    return out


@dataclass(frozen=True)
class Wiring:
    """What each group and each outgoing link needs, as bit masks over the channels."""

    channels: tuple[Channel, ...]
    group_needs: tuple[int, ...]
    link_needs: Mapping[Dest, int]

    @property
    def full(self) -> int:
        return (1 << len(self.channels)) - 1

    def bit(self, channel: Channel) -> int:
        return 1 << self.channels.index(channel)


def wire(
    plan: Plan,
    channel_of: Mapping[NodeId, Channel | None],
    links: Mapping[Dest, Sequence[NodeId]],
) -> Wiring:
    """The wiring of a plan: `channel_of` maps each external input to the channel that
    delivers it (None for a constant, always there); `links` maps each destination to the
    hosted nodes it is sent."""
    channels = tuple(sorted({c for c in channel_of.values() if c is not None}, key=str))
    bits = {c: 1 << at for at, c in enumerate(channels)}
    producer: dict[NodeId, int] = {}
    needs: list[int] = []
    for at, group in enumerate(plan.groups):
        mask = 0
        for node_id in group.ids:
            for src in plan.schema.node(node_id).input_ids():
                if src in producer:
                    mask |= needs[producer[src]]
                elif (channel := channel_of.get(src)) is not None:
                    mask |= bits[channel]
        needs.append(mask)
        for node_id in group.ids:
            producer[node_id] = at
    link_needs = {
        dst: functools.reduce(operator.or_, (needs[producer[i]] for i in ids), 0)
        for dst, ids in links.items()
    }
    return Wiring(channels, tuple(needs), link_needs)


@dataclass
class _Batch:
    first_seen: float
    arrived: int = 0
    fired: set[int] = field(default_factory=set)
    sent: set[Dest] = field(default_factory=set)


class WorkerState:
    """Decisions for one wiring (one placement version)."""

    def __init__(self, wiring: Wiring, expire_after: float = 30.0, remember: int = 65536) -> None:
        self.wiring = wiring
        self.expire_after = expire_after
        self.remember = remember
        self.pending: dict[int, _Batch] = {}
        self.released: OrderedDict[int, float] = OrderedDict()  # batch -> released at

    def arrived(self, batch: int, channel: Channel, now: float) -> list[Instruction]:
        """Channel `channel` delivered its values for `batch`."""
        if batch in self.released:
            if now - self.released[batch] <= self.expire_after:
                return [Duplicate(batch, channel)]
            del self.released[batch]  # driven again: see the module docstring
        state = self.pending.setdefault(batch, _Batch(now))
        bit = self.wiring.bit(channel)
        if state.arrived & bit:
            return [Duplicate(batch, channel)]
        state.arrived |= bit
        return self._advance(batch, state, now)

    def _advance(self, batch: int, state: _Batch, now: float) -> list[Instruction]:
        out: list[Instruction] = []
        have = state.arrived
        for group, need in enumerate(self.wiring.group_needs):
            if group not in state.fired and need & ~have == 0:
                state.fired.add(group)
                out.append(Fire(batch, group))
        for dst, need in self.wiring.link_needs.items():
            if dst not in state.sent and need & ~have == 0:
                state.sent.add(dst)
                out.append(Send(batch, dst))
        if have == self.wiring.full and len(state.fired) == len(self.wiring.group_needs):
            del self.pending[batch]
            self.released[batch] = now
            while len(self.released) > self.remember:
                self.released.popitem(last=False)
            out.append(Release(batch))
        return out

    def expire(self, now: float) -> list[Instruction]:
        """Batches whose first input arrived more than `expire_after` seconds ago."""
        out: list[Instruction] = []
        for batch, state in list(self.pending.items()):
            if now - state.first_seen > self.expire_after:
                missing = tuple(
                    c for c in self.wiring.channels if not state.arrived & self.wiring.bit(c)
                )
                del self.pending[batch]
                out.append(Expire(batch, missing))
        return out
