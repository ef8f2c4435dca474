"""What one worker does under one placement: its plan, channels and link layouts. No I/O.

A worker computes the actors placed on it with one `Plan` (a group per kind and depth).
Its inputs come on channels (`Channel`): the link from each worker that feeds it (one
coalesced message per batch) and the sources, which come one of two ways (`SOURCES`):
`link`, the run's driver sends each worker one message per batch with the sources it
reads (the link from `SOURCE`), or `keys`, the public source keys q, dq, ddq and fext, for
outside clients.
It sends one coalesced message per batch to every worker that reads its values, and to
the `sink` for Q_D. A link's layout is the sorted list of the nodes it carries, each
flattened, so sender and receiver agree on it from the placement alone.

One message per link and batch needs the workers to form no cycle (A waits for B's
message, which waits for A's). Where a placement does make one (rules that pin levels or
kinds), every link inside the cycle is sent in parts, one per emerged depth (`Dest` and
`Channel` with a depth); as
every worker runs its kernels depth by depth, a part of depth d then waits only for values
of depth < d, so no wait can go round. Pipelines keep one message.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from zendyn.schema import NodeId, Plan, Schema

from ..data.trajectory import Cursor
from ..data.wire import encode
from .placement import Placement
from .state import Channel, Dest, Wiring, wire

__all__ = [
    "LOADS",
    "SINK",
    "SOURCE",
    "SOURCES",
    "SOURCE_KINDS",
    "Field",
    "Hosting",
    "Segment",
    "SourceLinks",
    "buffer_rows",
    "cycle_links",
    "host",
    "link_nodes",
    "pack_sources",
    "segments",
    "without_loads",
]

SINK = "sink"
SOURCE = "src"  # the driver, as the sender of the sources' link (`link` mode)
SOURCE_KINDS = ("q", "dq", "ddq", "fext")
SOURCES = ("link", "keys")  # how sources reach the workers (see the module docstring)
LOADS = "fext"  # the external loads: zero throughout most runs, so left off the link then


@dataclass(frozen=True)
class Field:
    """One node's place in a plan's values and in a link message."""

    node: NodeId
    slot: int
    shape: tuple[int, ...]


def owner(placement: Placement, node_id: NodeId) -> str | None:
    """The worker hosting a node, `SOURCE` for sources, None for constants."""
    if node_id.kind in SOURCE_KINDS:
        return SOURCE
    return placement.worker_of(node_id)


def link_nodes(schema: Schema, placement: Placement, src: str) -> dict[str, list[NodeId]]:
    """Destination -> sorted nodes hosted by `src` (a worker, or `SOURCE`) that it reads."""
    consumers = schema.consumers()
    out: dict[str, set[NodeId]] = {}
    if src == SOURCE:
        hosted = [NodeId(k) for k in SOURCE_KINDS if NodeId(k) in consumers]
    else:
        hosted = placement.hosted(src)
    for node_id in hosted:
        for reader in consumers[node_id]:
            dst = placement.worker_of(reader)
            if dst is not None and dst != src:
                out.setdefault(dst, set()).add(node_id)
        if node_id.kind == "QD":
            out.setdefault(SINK, set()).add(node_id)
    return {dst: sorted(ids) for dst, ids in sorted(out.items())}


def cycle_links(schema: Schema, placement: Placement) -> set[tuple[str, str]]:
    """The worker-to-worker links that lie on a cycle of the placement's worker graph."""
    edges = {
        w: {d for d in link_nodes(schema, placement, w) if d != SINK} for w in placement.workers
    }

    def reaches(a: str, b: str) -> bool:
        seen, todo = {a}, [a]
        while todo:
            for nxt in edges.get(todo.pop(), ()):
                if nxt == b:
                    return True
                if nxt not in seen:
                    seen.add(nxt)
                    todo.append(nxt)
        return False

    return {(a, b) for a, dsts in edges.items() for b in dsts if reaches(b, a)}


@dataclass(frozen=True)
class Hosting:
    worker: str
    version: int
    plan: Plan
    wiring: Wiring
    inputs: Mapping[Channel, tuple[Segment, ...]]  # channel -> what it fills
    outputs: Mapping[Dest, tuple[Segment, ...]]  # destination -> its layout
    links: Mapping[Dest, list[NodeId]]  # destination -> the nodes it carries
    constants: tuple[NodeId, ...]  # constant inputs, fetched once


def host(schema: Schema, placement: Placement, worker: str, sources: str = "link") -> Hosting:
    """The hosting of `worker` under `placement`, with its sources on the driver's link or
    on their public keys (`sources`, one of `SOURCES`)."""
    cyclic = cycle_links(schema, placement)
    plan = Plan(schema, placement.hosted(worker))
    channel_of: dict[NodeId, Channel | None] = {}
    inputs: dict[Channel, list[Field]] = {}
    for node_id in plan.external:
        who = owner(placement, node_id)
        channel = None if who is None else Channel(who)
        if who == SOURCE and sources == "keys":
            channel = Channel(node_id.kind, key=True)
        if who is not None and (who, worker) in cyclic:
            channel = Channel(who, schema.node(node_id).depth)
        channel_of[node_id] = channel
        if channel is not None:
            field = Field(node_id, plan.slots[node_id], schema.node(node_id).shape)
            inputs.setdefault(channel, []).append(field)
    links: dict[Dest, list[NodeId]] = {}
    for dst, ids in link_nodes(schema, placement, worker).items():
        for node_id in ids:
            depth = schema.node(node_id).depth if (worker, dst) in cyclic else None
            links.setdefault(Dest(dst, depth), []).append(node_id)
    outputs = {
        dst: segments(tuple(Field(i, plan.slots[i], schema.node(i).shape) for i in ids))
        for dst, ids in links.items()
    }
    wiring = wire(plan, channel_of, links)
    constants = tuple(i for i, c in channel_of.items() if c is None)
    return Hosting(
        worker,
        placement.version,
        plan,
        wiring,
        {c: segments(tuple(sorted(fs, key=lambda f: f.node))) for c, fs in inputs.items()},
        outputs,
        links,
        constants,
    )


@dataclass(frozen=True)
class Segment:
    """A run of fields of one kind in a link message: moved with one indexed copy."""

    kind: str
    slots: np.ndarray
    shape: tuple[int, ...]
    width: int = 0  # values per tick: len(slots) * prod(shape), filled in

    def __post_init__(self) -> None:
        width = len(self.slots) * int(np.prod(self.shape, dtype=np.int64))
        object.__setattr__(self, "width", width)


def segments(fields: tuple[Field, ...]) -> tuple[Segment, ...]:
    """Consecutive fields of the same kind merged (fields are sorted by node id)."""
    out: list[Segment] = []
    for f in fields:
        if out and out[-1].kind == f.node.kind:
            last = out[-1]
            out[-1] = Segment(last.kind, np.append(last.slots, f.slot), last.shape)
        else:
            out.append(Segment(f.node.kind, np.array([f.slot]), f.shape))
    return tuple(out)


def buffer_rows(plan: Plan, segs: tuple[Segment, ...]) -> np.ndarray:
    """The rows of `plan`'s buffer that a message of layout `segs` holds, in its order: a
    link is then one gather from the buffer, an arrival one scatter into it."""
    parts = [plan.rows_at(s.kind, s.slots) for s in segs]
    return np.concatenate(parts) if parts else np.empty(0, dtype=np.intp)


def pack_sources(arrays: Mapping[str, np.ndarray], ids: list[NodeId]) -> np.ndarray:
    """A source link's values, ticks first (ticks, L): the driver's per-kind arrays (q of
    (ticks, n), fext of (ticks, n, 6), ...) of the sources `ids`, each flattened, in order."""
    ticks = len(next(iter(arrays.values())))
    if not ids:  # a worker that reads only the loads, when they are left off
        return np.empty((ticks, 0))
    return np.concatenate([arrays[i.kind].reshape(ticks, -1) for i in ids], axis=1)


class SourceLinks:
    """The driver's source link messages, packed a block of the trajectory at a time: per
    worker fed, one (ticks, L) array of the sources it reads, with the loads or without as the
    block's batches are sent, so a batch's message is a header and a row slice (per batch
    of one tick, packing it anew was most of the driver's work; a live source's block is
    one batch). In a batch without loads (every fext zero, as in most
    runs) the fext fields are left off and the worker zeroes them (`without_loads`): 3n
    values a tick instead of 9n for n joints."""

    def __init__(self, run: str, cursor: Cursor) -> None:
        self.run, self.cursor = run, cursor
        self._block: tuple[np.ndarray, ...] = ()  # the cursor's block the packs are of
        # (worker, loads) -> the sources list it was packed for, and the pack: a worker's
        # list is kept with it, so the same list (one placement's) finds it without hashing
        # its node ids (four a batch was a fifth of the packing)
        self._packs: dict[tuple[str, bool], tuple[Sequence[NodeId], np.ndarray]] = {}
        self._loaded: list[int] | None = None  # per tick of the block, the ticks with loads
        # before it; None: none in the block (most runs; a live block is one tick)

    def values(self, first: int, count: int) -> dict[str, np.ndarray]:
        """Each source kind's values of the batch at `first` (the public keys' messages)."""
        return dict(zip(SOURCE_KINDS, self.cursor.slice(first, first + count), strict=True))

    def frames(
        self, first: int, count: int, feeds: Sequence[tuple[str, list[NodeId]]]
    ) -> list[tuple[str, bytes]]:
        """Per worker of `feeds`, the message of the sources it reads for the batch at `first`."""
        lo, block = self.cursor.block_of(first, first + count)
        if block is not self._block:
            self._block, self._packs = block, {}
            fext = block[SOURCE_KINDS.index(LOADS)]
            self._loaded = None
            if fext.any():
                loaded = np.cumsum(fext.reshape(len(fext), -1).any(axis=1))
                self._loaded = [0, *loaded.tolist()]
        a, b = first - lo, first - lo + count
        loads = self._loaded is not None and self._loaded[b] > self._loaded[a]
        out = []
        for w, ids in feeds:
            packed = self._packs.get((w, loads))
            if packed is None or packed[0] is not ids:
                arrays = dict(zip(SOURCE_KINDS, block, strict=True))
                sent = [i for i in ids if loads or i.kind != LOADS]
                packed = self._packs[w, loads] = (ids, pack_sources(arrays, sent))
            out.append((w, encode(self.run, first, packed[1][a:b])))
        return out


def without_loads(segs: tuple[Segment, ...]) -> tuple[Segment, ...]:
    """A source link's layout when the driver leaves the loads off (`source_frames`)."""
    return tuple(s for s in segs if s.kind != LOADS)
