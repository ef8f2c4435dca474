"""The values of a worker's open batches, and their timing: the compute a shell runs on the
core's `Fire` and `Send` instructions. No I/O.

Each open batch is one plan buffer (constants copied in once, buffers reused from a small
pool), filled by the frames that arrive and by the groups that fire; its times (arrivals,
each group's avail, start and end, each link's send) make the spans and level windows a
released batch reports.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from zendyn.schema import NodeId
from zendyn.schema.allocator import release_free_memory

from .hosting import LOADS, Hosting, pack, unpack, without_loads
from .levels import widen
from .state import Channel, Dest

__all__ = ["Batch", "Batches", "GroupInfo", "group_info"]


@dataclass(frozen=True)
class GroupInfo:
    """A group of the plan: the channels and earlier groups it waits for, its nodes, their
    emerged depths, and the links that carry any of its outputs."""

    channels: tuple[Channel, ...]
    deps: tuple[int, ...]
    ids: tuple[NodeId, ...]
    depths: tuple[int, ...]
    links: tuple[Dest, ...]


def group_info(hosting: Hosting) -> list[GroupInfo]:
    """Per group of `hosting`'s plan, what it waits for and what carries it (`GroupInfo`)."""
    wiring, plan = hosting.wiring, hosting.plan
    producer = {i: g for g, group in enumerate(plan.groups) for i in group.ids}
    out = []
    for g, group in enumerate(plan.groups):
        chans = tuple(c for at, c in enumerate(wiring.channels) if wiring.group_needs[g] >> at & 1)
        reads = {s for i in group.ids for s in plan.schema.node(i).input_ids() if s in producer}
        deps = tuple(sorted({producer[s] for s in reads} - {g}))
        depths = tuple(sorted({plan.schema.node(i).depth for i in group.ids}))
        links = tuple(
            sorted((d for d, ids in hosting.links.items() if any(producer[i] == g for i in ids)),
                   key=str)
        )  # fmt: skip
        out.append(GroupInfo(chans, deps, tuple(group.ids), depths, links))
    return out


@dataclass
class Batch:
    count: int
    values: dict[str, np.ndarray]
    arrivals: dict[Channel, float] = field(default_factory=dict)
    ends: dict[int, float] = field(default_factory=dict)
    avails: dict[int, float] = field(default_factory=dict)
    starts: dict[int, float] = field(default_factory=dict)
    sends: dict[Dest, float] = field(default_factory=dict)  # link -> handed to the transport
    loaded: bool = False  # a source frame wrote the loads


class Batches:
    """The open batches of one hosting (one placement of one worker)."""

    def __init__(
        self, hosting: Hosting, constants: Mapping[NodeId, np.ndarray], window: int,
        clock: Callable[[], float],
    ) -> None:  # fmt: skip
        self.hosting = hosting
        self.constant_values = hosting.plan.constant_arrays(constants)
        self.groups = group_info(hosting)
        self.window = window
        self.clock = clock
        self.open: dict[int, Batch] = {}
        self.pool: dict[int, list[dict[str, np.ndarray]]] = {}

    def arrive(
        self, first: int, count: int, channel: Channel, values: np.ndarray, at: float
    ) -> Batch:
        """A channel's values (ticks, L) for the batch at `first`, arrived at `at`, written
        into its buffer."""
        b = self.open.get(first)
        if b is None:
            plan = self.hosting.plan
            free = self.pool.get(count)
            buffer = free.pop() if free else plan.fill(plan.allocate(count), self.constant_values)
            b = self.open[first] = Batch(count, buffer)
        b.arrivals[channel] = at
        segs = self.hosting.inputs[channel]
        if values[0].size != sum(s.width for s in segs):  # the loads left off: they are zero
            segs = without_loads(segs)
        else:
            b.loaded |= any(s.kind == LOADS for s in segs)
        unpack(b.values, segs, values)
        return b

    def fire(self, first: int, groups: Sequence[int]) -> list[tuple[float, float, float]]:
        """Run `groups` (ready, in plan order) on the batch at `first`; per group its (avail,
        start, end): avail is when its last input was there (a channel's arrival or an
        earlier group's end). Compiled groups run back to back in one call (the cycle
        counter splits its time between them); an extension's group runs on its own."""
        b, plan = self.open[first], self.hosting.plan
        out: list[tuple[float, float, float]] = []
        compiled = [plan.groups[g].kind.lower is not None for g in groups]
        at = 0
        while at < len(groups):
            run = [groups[at]]
            while compiled[at] and at + len(run) < len(groups) and compiled[at + len(run)]:
                run.append(groups[at + len(run)])
            start = self.clock()
            if len(run) == 1:
                plan.groups[run[0]].run(b.values)
                shares = [1.0]
            else:
                shares = plan.run_groups(b.values, run)
            took = self.clock() - start
            for g, share in zip(run, shares, strict=True):
                info = self.groups[g]
                avail = max([b.arrivals[c] for c in info.channels] + [b.ends[d] for d in info.deps],
                            default=0.0)  # fmt: skip
                b.avails[g], b.starts[g] = avail, start
                start = b.ends[g] = start + took * share
                out.append((avail, b.starts[g], b.ends[g]))
            at += len(run)
        return out

    def node_value(self, first: int, node_id: NodeId) -> np.ndarray:
        """A hosted node's values for the batch at `first`, ticks first (count, *shape)."""
        values = self.open[first].values[node_id.kind][self.hosting.plan.slots[node_id]]
        return np.moveaxis(values, -1, 0)

    def link(self, first: int, dst: Dest) -> np.ndarray:
        """The message of the link to `dst` for the batch at `first` (L, ticks)."""
        b = self.open[first]
        return pack(b.values, self.hosting.outputs[dst], b.count)

    def sent(self, first: int, dst: Dest) -> float:
        """The link to `dst` went out now; the time."""
        now = self.open[first].sends[dst] = self.clock()
        return now

    def release(
        self, first: int, offset: float
    ) -> tuple[list[list[float]], dict[int, list[float]]]:
        """The batch at `first` is done: its spans, one per group (first tick, ticks, group,
        avail, start, end, published), and its level window per emerged depth, on the
        driver's clock (`offset` added); its buffer goes back to the pool."""
        b = self.open[first]
        spans: list[list[float]] = []
        depths: dict[int, list[float]] = {}
        for g, info in enumerate(self.groups):
            # published: when the last link carrying its outputs went out (or its end)
            published = max([b.ends[g]] + [b.sends[d] for d in info.links])
            times = (b.avails[g], b.starts[g], b.ends[g], published)
            spans.append([first, b.count, g, *(t + offset for t in times)])
            for d in info.depths:
                widen(depths, d, b.avails[g] + offset, published + offset)
        self.drop(first)
        return spans, depths

    def drop(self, first: int) -> None:
        """Forget the batch at `first` (released or expired); keep its buffer for another."""
        b = self.open.pop(first, None)
        if b is not None:
            for kind in self.constant_values:
                b.values.pop(kind, None)
            if b.loaded:  # a pooled buffer's loads are zero, for frames that leave them off
                b.values[LOADS][...] = 0.0
            if sum(map(len, self.pool.values())) < self.window + 1:  # a flood grows no pool
                self.pool.setdefault(b.count, []).append(b.values)

    def close(self) -> None:
        """This hosting is replaced: its buffers go back to the system."""
        had = bool(self.pool)
        self.open.clear()
        self.pool.clear()
        if had:
            release_free_memory()
