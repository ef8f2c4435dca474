"""The values of a worker's open batches, and their timing: the compute a shell runs on the
core's `Store` and `Advance` instructions. No I/O.

Each open batch is one plan buffer (constants copied in once, buffers reused from a small
pool), filled by the frames that arrive and by the groups that fire; its raw times
(arrivals, each compiled call with its cycle counts, each link's send) go to `timings`
when it is released, which makes them spans and level windows in bulk (zendyn.actors.core.timing).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from zendyn.schema import NodeId
from zendyn.schema.compute.allocator import release_free_memory
from zendyn.schema.compute.plan import Values
from zendyn.schema.compute.reference import chunk_ticks

from .hosting import LOADS, Hosting, buffer_rows, without_loads
from .state import Channel, Dest
from .timing import Fired, Released, Timings

__all__ = ["Batch", "Batches", "GroupInfo", "group_info"]

_ONE_GROUP = np.array([0, 1], dtype=np.int64)  # an extension's group: the whole call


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


class Batch:
    """An open batch: its values, and its raw times (see `Released`): per channel its
    arrival and per link its send, each list ending in a 0.0 that padded rows read, and
    its compiled calls. Plain lists: a firing sets a few of them (numpy's per-call cost
    would be most of the bookkeeping)."""

    __slots__ = ("arrivals", "count", "fired", "loaded", "sends", "values")

    def __init__(self, count: int, values: Values, channels: int, links: int) -> None:
        self.count, self.values = count, values
        self.arrivals = [0.0] * (channels + 1)
        self.sends = [0.0] * (links + 1)
        self.fired: list[Fired] = []
        self.loaded = False  # a source frame wrote the loads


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
        channels, links = hosting.wiring.channels, list(hosting.outputs)
        self._channel_at = {c: at for at, c in enumerate(channels)}
        self._link_at = {d: at for at, d in enumerate(links)}
        self.timings = Timings(
            [[self._channel_at[c] for c in g.channels] for g in self.groups], len(channels),
            [g.deps for g in self.groups],
            [[self._link_at[d] for d in g.links] for g in self.groups], len(links),
            [g.depths for g in self.groups],
        )  # fmt: skip
        self._runs: dict[tuple[int, ...], list[tuple[tuple[int, ...], bool]]] = {}  # `_split`
        self.kernel_cpu = 0.0  # CPU seconds of this thread in the kernels (their wall time
        # is in the spans: a worker sharing a core with others waits inside them too)
        plan = hosting.plan
        self._inputs = {  # per channel: its buffer rows, width, whether it has loads, without them
            c: (buffer_rows(plan, segs), sum(s.width for s in segs),
                any(s.kind == LOADS for s in segs), buffer_rows(plan, without_loads(segs)))
            for c, segs in hosting.inputs.items()
        }  # fmt: skip
        self._outputs = {dst: buffer_rows(plan, segs) for dst, segs in hosting.outputs.items()}
        self.kept: frozenset[NodeId] = frozenset()  # observed nodes: kept in the batch's buffer
        self.chunk = chunk_ticks(hosting.plan)
        self._scratch: Values | None = None  # `chunk` ticks of values, the constants filled in
        self._rows: dict[
            tuple[tuple[int, ...], frozenset[NodeId]], tuple[np.ndarray, np.ndarray] | None
        ] = {}  # `_chunk_rows` per run of groups and observed set

    def warm(self, count: int) -> None:
        """Make the first batch of `count` ticks wait for nothing: its buffer made, pages
        touched and pooled, and the scratch of a chunked run (a cold buffer cost the first
        batch of 1024 UR5 ticks more than its kernels)."""
        if self.pool.get(count):
            return
        plan = self.hosting.plan
        values = plan.allocate(count)
        values.flat.fill(0.0)  # np.zeros maps its pages only when they are first written
        self.pool.setdefault(count, []).append(plan.fill(values, self.constant_values))
        if self.chunk is not None and count > self.chunk:
            self._chunk_buffer()

    def _buffer(self, ticks: int) -> Values:
        """A new buffer of `ticks`, the constants copied in."""
        plan = self.hosting.plan
        return plan.fill(plan.allocate(ticks), self.constant_values)

    def _chunk_buffer(self) -> Values:
        """The buffer of `chunk` ticks that a chunked run works in (made once)."""
        if self._scratch is None:
            assert self.chunk is not None
            self._scratch = self._buffer(self.chunk)
        return self._scratch

    def arrive(
        self, first: int, count: int, channel: Channel, values: np.ndarray, at: float
    ) -> Batch:
        """A channel's values (ticks, L) for the batch at `first`, arrived at `at`, written
        into its buffer."""
        b = self.open.get(first)
        if b is None:
            free = self.pool.get(count)
            buffer = free.pop() if free else self._buffer(count)
            b = self.open[first] = Batch(count, buffer, len(self._channel_at), len(self._link_at))
        b.arrivals[self._channel_at[channel]] = at
        rows, width, loads, short = self._inputs[channel]
        frame = values.reshape(count, -1)
        if frame.shape[1] != width:  # the loads left off: they are zero
            rows = short
        else:
            b.loaded |= loads
        if count == 1:  # a single tick: a scatter into one column, at under half the cost
            b.values.flat[:, 0][rows] = frame[0]
        else:
            b.values.flat[rows, :count] = frame.T
        return b

    def fire(self, first: int, groups: tuple[int, ...]) -> None:
        """Run `groups` (ready, in plan order) on the batch at `first`: compiled groups back
        to back in one call (the cycle counter splits its time between them), an extension's
        group on its own; their times are kept raw (`Fired`)."""
        b, clock = self.open[first], self.clock
        runs = self._runs.get(groups)
        if runs is None:
            runs = self._runs[groups] = self._split(groups)
        cpu = time.thread_time()
        for run, compiled in runs:
            start = clock()
            if compiled:
                stamps = self._run(b, run)
            else:
                self.hosting.plan.groups[run[0]].run(b.values)
                stamps = _ONE_GROUP
            b.fired.append(Fired(run, start, clock() - start, stamps))
        self.kernel_cpu += time.thread_time() - cpu

    def _split(self, groups: tuple[int, ...]) -> list[tuple[tuple[int, ...], bool]]:
        """`groups` in runs of compiled ones (one call each) and single extension groups."""
        runs: list[tuple[list[int], bool]] = []
        for g in groups:
            compiled = self.hosting.plan.groups[g].kind.lower is not None
            if compiled and runs and runs[-1][1]:
                runs[-1][0].append(g)
            else:
                runs.append(([g], compiled))
        return [(tuple(run), compiled) for run, compiled in runs]

    def _run(self, b: Batch, run: Sequence[int]) -> np.ndarray:
        """Compiled groups `run` on batch `b` in one call (the cycle counter at the groups'
        boundaries, as `Plan.run_groups` gives it), or, for a batch longer than the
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
        rows_in, rows_out = rows
        batch, scratch = b.values.flat, self._chunk_buffer().flat
        cycles = np.zeros(len(run), dtype=np.int64)
        for t0 in range(0, b.count, self.chunk):
            ticks = min(self.chunk, b.count - t0)
            scratch[rows_in, :ticks] = batch[rows_in, t0 : t0 + ticks]
            cycles += np.diff(plan.run_groups(Values(scratch, ticks, {}), run))
            batch[rows_out, t0 : t0 + ticks] = scratch[rows_out, :ticks]
        return np.concatenate(([0], np.cumsum(cycles)))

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
            written = len(self._row_indices(made))
            self._rows[key] = (
                (rows_in, rows_out) if 2 * (len(rows_in) + len(rows_out)) < written else None
            )
        return self._rows[key]

    def _row_indices(self, ids: Sequence[NodeId] | set[NodeId]) -> np.ndarray:
        """The buffer rows of nodes `ids`, sorted."""
        plan = self.hosting.plan
        parts = [plan.rows_at(i.kind, [plan.slots[i]]) for i in ids]
        return np.sort(np.concatenate(parts)) if parts else np.empty(0, dtype=np.intp)

    def node_value(self, first: int, node_id: NodeId) -> np.ndarray:
        """A hosted node's values for the batch at `first`, ticks first (count, *shape)."""
        values = self.open[first].values[node_id.kind][self.hosting.plan.slots[node_id]]
        return np.moveaxis(values, -1, 0)

    def link(self, first: int, dst: Dest) -> np.ndarray:
        """The message of the link to `dst` for the batch at `first` (L, ticks)."""
        b = self.open[first]
        if b.count == 1:  # as in `arrive`
            return b.values.flat[:, 0][self._outputs[dst]].reshape(-1, 1)
        return b.values.flat[self._outputs[dst], : b.count]

    def sent(self, first: int, dst: Dest) -> float:
        """The link to `dst` went out now; the time."""
        now = self.open[first].sends[self._link_at[dst]] = self.clock()
        return now

    def release(self, first: int) -> None:
        """The batch at `first` is done: its times go to `timings`, its buffer to the pool."""
        b = self.open[first]
        self.timings.add(Released(first, b.count, b.arrivals, b.sends, b.fired))
        self.drop(first)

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
