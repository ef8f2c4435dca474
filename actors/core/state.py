"""The worker's state machine: what to do when values arrive. It does no I/O.

A worker's inputs arrive on *channels* (`Channel`): one per source key it reads (q, dq,
ddq, fext) and one per worker that sends it a coalesced link message (or, in a cycle of
workers, one per part of that link); it sends links to destinations (`Dest`). For every
batch of ticks the state remembers which channels have arrived (a bit mask: what has fired
and what was sent follow from it) and answers each arrival with one instruction:
- `Advance(batch, fires, sends, release)`: the groups whose every input is now there (their
  channels, and the groups before them that feed them), to run in plan order in one call;
  then the links whose nodes are all computed; `release` when all channels arrived, so all
  groups fired and all links went: free the batch. An arrival that makes nothing ready
  still advances (its values are stored); what an arrival makes ready depends only on the
  masks before and after it, so each transition is worked out once per wiring;
- `Duplicate(batch, channel)`: a channel already seen for that batch (or a batch released
  less than the expiry ago): ignored, which keeps actors idempotent by tick. A frame of a
  batch released longer ago is its batch driven again (the driver redrives a batch that did
  not complete in its expiry, twice the workers'): the batch opens anew, so every worker of
  its lane computes and sends it again and a worker that had expired it half-filled gets
  every input once more;
- `Expire(batch, missing)`: a batch whose inputs did not all arrive within the expiry.

State (all per batch): `pending` batch -> `_Batch` (arrived channel mask, first arrival
time); `released`, the recent released batch ids and when.
"""

from __future__ import annotations

import functools
import operator
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple

from zendyn.schema import NodeId, Plan

__all__ = [
    "Advance",
    "Channel",
    "Dest",
    "Duplicate",
    "Expire",
    "Instruction",
    "Wiring",
    "WorkerState",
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


# slotted, not frozen: made per batch (see zendyn.actors.core.events)
@dataclass(slots=True)
class Advance:
    """What one arrival makes ready in batch `batch`: `fires`, the groups to run (plan
    order, one compiled call), then `sends`, the links to put; `release`: the batch is done."""

    batch: int
    fires: tuple[int, ...] = ()
    sends: tuple[Dest, ...] = ()
    release: bool = False


@dataclass(slots=True)
class Duplicate:
    batch: int
    channel: Channel


@dataclass(slots=True)
class Expire:
    batch: int
    missing: tuple[Channel, ...]


Instruction = Advance | Duplicate | Expire


def _bits(channels: Sequence[Channel]) -> dict[Channel, int]:
    return {c: 1 << at for at, c in enumerate(channels)}


@dataclass(frozen=True)
class Wiring:
    """What each group and each outgoing link needs, as bit masks over the channels."""

    channels: tuple[Channel, ...]
    group_needs: tuple[int, ...]
    link_needs: Mapping[Dest, int]

    @property
    def full(self) -> int:
        return (1 << len(self.channels)) - 1

    @functools.cached_property
    def bits(self) -> Mapping[Channel, int]:
        """Each channel's bit in the masks."""
        return _bits(self.channels)

    def bit(self, channel: Channel) -> int:
        return self.bits[channel]


def wire(
    plan: Plan,
    channel_of: Mapping[NodeId, Channel | None],
    links: Mapping[Dest, Sequence[NodeId]],
) -> Wiring:
    """The wiring of a plan: `channel_of` maps each external input to the channel that
    delivers it (None for a constant, always there); `links` maps each destination to the
    hosted nodes it is sent."""
    channels = tuple(sorted({c for c in channel_of.values() if c is not None}, key=str))
    bits = _bits(channels)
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


class WorkerState:
    """Decisions for one wiring (one placement version)."""

    def __init__(self, wiring: Wiring, expire_after: float = 30.0, remember: int = 65536) -> None:
        self.wiring = wiring
        self.expire_after = expire_after
        self.remember = remember
        self.pending: dict[int, _Batch] = {}
        self.released: OrderedDict[int, float] = OrderedDict()  # batch -> released at
        # (mask before, mask after) -> what the arrival makes ready (see `_ready`)
        self._steps: dict[tuple[int, int], tuple[tuple[int, ...], tuple[Dest, ...], bool]] = {}

    def arrived(self, batch: int, channel: Channel, now: float) -> Advance | Duplicate:
        """Channel `channel` delivered its values for `batch`."""
        if batch in self.released:
            if now - self.released[batch] <= self.expire_after:
                return Duplicate(batch, channel)
            del self.released[batch]  # driven again: see the module docstring
        state = self.pending.get(batch)
        if state is None:
            state = self.pending[batch] = _Batch(now)
        bit, had = self.wiring.bits[channel], state.arrived
        if had & bit:
            return Duplicate(batch, channel)
        have = state.arrived = had | bit
        step = self._steps.get((had, have))
        if step is None:
            step = self._steps[(had, have)] = self._ready(had, have)
        if step[2]:
            del self.pending[batch]
            self.released[batch] = now
            if len(self.released) > self.remember:
                self.released.popitem(last=False)
        return Advance(batch, *step)

    def _ready(self, had: int, have: int) -> tuple[tuple[int, ...], tuple[Dest, ...], bool]:
        """What becomes ready when the arrived channels grow from `had` to `have`: the groups
        and links whose needs `have` covers and `had` did not, and whether `have` is all."""
        w = self.wiring

        def newly(need: int) -> bool:  # a batch with nothing arrived yet had fired nothing
            return need & ~have == 0 and (had == 0 or need & ~had != 0)

        fires = tuple(g for g, need in enumerate(w.group_needs) if newly(need))
        sends = tuple(d for d, need in w.link_needs.items() if newly(need))
        return fires, sends, have == w.full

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
