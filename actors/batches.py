"""The values of a worker's open batches, and their timing: the compute a shell runs on the
core's `Fire` and `Send` instructions. No I/O.

Each open batch is one plan buffer (constants copied in once, buffers reused from a small
pool), filled by the frames that arrive and by the groups that fire; its times (arrivals,
each group's avail, start and end, each link's send) make the spans and level windows a
released batch reports.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from operator import itemgetter

import numpy as np
from zendyn.schema import NodeId
from zendyn.schema.allocator import release_free_memory
from zendyn.schema.plan import Values
from zendyn.schema.reference import chunk_ticks

from .hosting import LOADS, Hosting, pack, unpack, without_loads
from .levels import DepthWindows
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


def _padded_rows(rows: Sequence[Sequence[int]], pad: int, width: int = 1) -> np.ndarray:
    """`rows` of indices as one (len(rows), widest or `width`) array, short rows filled with
    `pad` (an index whose time is 0.0: a group with no channel, dependency or link)."""
    out = np.full((len(rows), max(width, *map(len, rows), 0)), pad, dtype=np.intp)
    for at, row in enumerate(rows):
        out[at, : len(row)] = row
    return out


@dataclass
class Batch:
    """An open batch: its values, and its times, each list ending in a 0.0 that padded
    index rows read: per channel its arrival; per group its avail, start and end; per link
    when it was handed to the transport. Plain lists: a firing sets a few of them (numpy's
    per-call cost is tens of µs here), a release reads them all as arrays."""

    count: int
    values: Values
    arrivals: list[float]  # channels + 1
    avails: list[float]  # groups + 1, and so starts and ends
    starts: list[float]
    ends: list[float]
    sends: list[float]  # links + 1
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
        self.pool: dict[int, list[Values]] = {}
        # per group, the channels, earlier groups and links whose times bound its own (rows
        # padded with the index of a 0.0): a firing reads the first two in Python, as one
        # tuple each (`itemgetter` of at least two indices), a release the links as arrays
        channels, links = hosting.wiring.channels, list(hosting.outputs)
        self._channel_at = {c: at for at, c in enumerate(channels)}
        self._link_at = {d: at for at, d in enumerate(links)}
        self._inputs_of = [
            (itemgetter(*chans), itemgetter(*deps))
            for chans, deps in zip(
                _padded_rows([[self._channel_at[c] for c in g.channels] for g in self.groups],
                             len(channels), width=2).tolist(),
                _padded_rows([g.deps for g in self.groups], len(self.groups), width=2).tolist(),
                strict=True,
            )
        ]  # fmt: skip
        self._links = _padded_rows(
            [[self._link_at[d] for d in g.links] for g in self.groups], len(links)
        )
        self._windows = DepthWindows([g.depths for g in self.groups])
        self.kept: frozenset[NodeId] = frozenset()  # observed nodes: kept in the batch's buffer
        self.chunk = chunk_ticks(hosting.plan)
        self._scratch: Values | None = None  # `chunk` ticks of values, the constants filled in
        self._rows: dict[
            tuple[tuple[int, ...], frozenset[NodeId]], tuple[np.ndarray, np.ndarray] | None
        ] = {}  # `_chunk_rows` per run of groups and observed set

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
            g = len(self.groups) + 1
            b = self.open[first] = Batch(
                count, buffer, [0.0] * (len(self._channel_at) + 1), [0.0] * g, [0.0] * g,
                [0.0] * g, [0.0] * (len(self._link_at) + 1),
            )  # fmt: skip
        b.arrivals[self._channel_at[channel]] = at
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
        arrivals, avails, starts, ends = b.arrivals, b.avails, b.starts, b.ends
        compiled = [plan.groups[g].kind.lower is not None for g in groups]
        at = 0
        while at < len(groups):
            run = [groups[at]]
            while compiled[at] and at + len(run) < len(groups) and compiled[at + len(run)]:
                run.append(groups[at + len(run)])
            start = self.clock()
            if compiled[at]:
                shares = self._run(b, run)
            else:
                plan.groups[run[0]].run(b.values)
                shares = [1.0]
            took = self.clock() - start
            for g, share in zip(run, shares, strict=True):
                channels_of, deps_of = self._inputs_of[g]
                avails[g] = max(max(channels_of(arrivals)), max(deps_of(ends)))
                starts[g] = start
                start = ends[g] = start + took * share
            at += len(run)
        return [(avails[g], starts[g], ends[g]) for g in groups]

    def _run(self, b: Batch, run: list[int]) -> list[float]:
        """Compiled groups `run` on batch `b` in one call, or, for a batch longer than the
        plan's chunk, one call per chunk of ticks in a buffer that stays in cache (as the
        reference evaluator does; a worker's batches are in buffers of their own, cold by the
        time they fire): the rows the run reads are copied in, and the rows that leave the
        worker or that later groups and observers read are copied back. Only where those
        copies are under half the rows the run writes (most of them then never leave the
        cache); a run that reads or passes on most of what it touches stays in one call."""
        plan = self.hosting.plan
        rows = None if self.chunk is None or b.count <= self.chunk else self._chunk_rows(tuple(run))
        if rows is None:
            return plan.run_groups(b.values, run)
        if self._scratch is None:
            self._scratch = plan.fill(plan.allocate(self.chunk), self.constant_values)
        rows_in, rows_out = rows
        batch, scratch = b.values.flat, self._scratch.flat
        shares = np.zeros(len(run))
        for t0 in range(0, b.count, self.chunk):
            ticks = min(self.chunk, b.count - t0)
            scratch[rows_in, :ticks] = batch[rows_in, t0 : t0 + ticks]
            shares += ticks * np.asarray(plan.run_groups(Values(scratch, ticks, {}), run))
            batch[rows_out, t0 : t0 + ticks] = scratch[rows_out, :ticks]
        return (shares / b.count).tolist()

    def _chunk_rows(self, run: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray] | None:
        """The buffer rows a run of groups reads from outside it (constants aside: the
        chunk's buffer has them) and the rows of its outputs that anything else reads; None
        where they are half the rows the run writes or more (see `_run`)."""
        key = (run, self.kept)
        if key not in self._rows:
            plan, schema = self.hosting.plan, self.hosting.plan.schema
            made = {i for g in run for i in plan.groups[g].ids}
            later = {
                s for g, group in enumerate(plan.groups) if g not in run
                for i in group.ids for s in schema.node(i).input_ids()
            } | {i for ids in self.hosting.links.values() for i in ids} | self.kept  # fmt: skip
            reads = {s for i in made for s in schema.node(i).input_ids()} - made
            given = [i for i in reads if not schema.node(i).kind.constant]
            rows_in, rows_out = self._row_indices(given), self._row_indices(made & later)
            written = sum(size for _, size in self._spans(made))
            self._rows[key] = (
                (rows_in, rows_out) if 2 * (len(rows_in) + len(rows_out)) < written else None
            )
        return self._rows[key]

    def _spans(self, ids: Sequence[NodeId] | set[NodeId]) -> list[tuple[int, int]]:
        """(first buffer row, rows) of each node of `ids`."""
        plan = self.hosting.plan
        return [(plan.row(i), int(np.prod(plan.shapes[i.kind], dtype=np.int64))) for i in ids]

    def _row_indices(self, ids: Sequence[NodeId] | set[NodeId]) -> np.ndarray:
        spans = self._spans(ids)
        return np.array(
            sorted(r for at, size in spans for r in range(at, at + size)), dtype=np.intp
        )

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
        now = self.open[first].sends[self._link_at[dst]] = self.clock()
        return now

    def release(self, first: int, offset: float) -> tuple[np.ndarray, dict[int, list[float]]]:
        """The batch at `first` is done: its spans, one row per group (first tick, ticks,
        group, avail, start, end, published), and its level window per emerged depth, on
        the driver's clock (`offset` added); its buffer goes back to the pool."""
        b, n = self.open[first], len(self.groups)
        fired = np.array((b.avails, b.starts, b.ends))[:, :n]
        # published: when the last link carrying a group's outputs went out (or its end)
        published = np.maximum(fired[2], np.array(b.sends)[self._links].max(axis=1))
        times = np.vstack((fired, published)) + offset
        spans = np.vstack((np.full(n, first), np.full(n, b.count), np.arange(n), times)).T
        depths = self._windows(times[0], times[3])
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
        self._scratch = None
        if had:
            release_free_memory()
