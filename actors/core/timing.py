"""The times of a worker's released batches, kept raw while it fires and turned into spans,
level windows and busy time in bulk. No I/O.

A firing records only its run of groups, the clock before and after the compiled call and
the cycle counter at each group's boundary; an arrival and a send one time each. Per group
avail, start, end and published, the level window of each emerged depth and each group's
kernel time are array operations over every batch released since the last `take`, once a
telemetry interval, instead of Python work per group and batch on the data path.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .levels import DepthWindows

__all__ = ["Fired", "Released", "Taken", "Timings", "Windows", "padded_rows"]


def padded_rows(rows: Sequence[Sequence[int]], pad: int, width: int = 1) -> np.ndarray:
    """`rows` of indices as one (len(rows), widest or `width`) array, short rows filled with
    `pad` (the index of a 0.0: a group with no channel, dependency or link)."""
    out = np.full((len(rows), max(width, *map(len, rows), 0)), pad, dtype=np.intp)
    for at, row in enumerate(rows):
        out[at, : len(row)] = row
    return out


# slotted, not frozen: made per batch (see zendyn.actors.core.events)
@dataclass(slots=True)
class Fired:
    """One compiled call (or one extension group): its groups, the clock at its start, how
    long it took, and the cycle counter before the first group and after each."""

    groups: tuple[int, ...]
    start: float
    took: float
    stamps: np.ndarray  # int64, len(groups) + 1


@dataclass(slots=True)
class Released:
    """A released batch's raw times: per channel its arrival, per link when it went out
    (each list ending in the 0.0 that padded rows read), and its firings."""

    first: int
    count: int
    arrivals: list[float]
    sends: list[float]
    fired: list[Fired]


@dataclass(frozen=True)
class Windows:
    """The level windows of some released batches: per batch its first tick and ticks, and
    per emerged depth (`depths`) when its inputs were all there and its outputs went out."""

    firsts: list[int]
    counts: list[int]
    depths: list[int]
    available: np.ndarray  # (batches, depths)
    published: np.ndarray

    def rows(self) -> list[list[Any]]:
        """Per batch: [first, ticks, {depth: [available, published]}] (a worker's stats)."""
        return [
            [first, count, {d: [x, y] for d, x, y in zip(self.depths, xs, ys, strict=True)}]
            for first, count, xs, ys in zip(
                self.firsts, self.counts, self.available.tolist(), self.published.tolist(),
                strict=True,
            )
        ]  # fmt: skip


@dataclass(frozen=True)
class Taken:
    """What `Timings.take` made of the batches released since the last take."""

    spans: np.ndarray  # (batches * groups, 7): first, ticks, group, avail, start, end, published
    windows: Windows
    busy: np.ndarray  # per group, the seconds its kernels took in these batches


class Timings:
    """The released batches of one hosting, waiting to be turned into spans (see the module
    docstring): `channels`, `deps` and `links` are per group the indices of the arrivals,
    earlier groups and links that bound its times; `depths` its nodes' emerged depths."""

    def __init__(
        self, channels: Sequence[Sequence[int]], n_channels: int, deps: Sequence[Sequence[int]],
        links: Sequence[Sequence[int]], n_links: int, depths: Sequence[Sequence[int]],
        keep: int = 8192,
    ) -> None:  # fmt: skip
        self.groups = len(depths)
        self._channels = padded_rows(channels, n_channels)
        self._deps = padded_rows(deps, self.groups)
        self._links = padded_rows(links, n_links)
        self._windows = DepthWindows(depths)
        # released, not yet taken; a shell that never takes keeps the newest `keep`
        self.released: deque[Released] = deque(maxlen=keep)

    def add(self, batch: Released) -> None:
        self.released.append(batch)

    def take(self, offset: float = 0.0) -> Taken:
        """Spans and level windows of the batches released since the last take, on the
        driver's clock (`offset` added), and each group's kernel time in them."""
        return self.spans(self.swap(), offset)

    def swap(self) -> list[Released]:
        """The batches released since the last take, taken (a moment's work: the shell
        holds its lock for this, and makes `spans` of them outside it)."""
        batches, self.released = list(self.released), deque(maxlen=self.released.maxlen)
        return batches

    def busy(self, batches: list[Released]) -> np.ndarray:
        """Per group, the seconds its kernels took in `batches`: `spans`' busy without the
        spans and windows (about a third of the work), for a worker whose spans nobody reads."""
        busy = np.zeros(self.groups)
        for groups, fired in _by_run(batches).items():
            clock, shares = _split(groups, fired)
            busy[list(groups)] += clock[:, 1] @ shares
        return busy

    def spans(self, batches: list[Released], offset: float = 0.0) -> Taken:
        """`take` of `batches` (`swap`'s): touches no state of this object's but its layout."""
        k, g = len(batches), self.groups
        if not k:
            nothing = np.zeros((0, len(self._windows.depths)))
            windows = Windows([], [], self._windows.depths, nothing, nothing)
            return Taken(np.empty((0, 7)), windows, np.zeros(g))
        starts, ends = np.zeros((k, g + 1)), np.zeros((k, g + 1))  # column g: the pad's 0.0
        busy = np.zeros(g)
        for groups, fired in _by_run(batches).items():
            rows = np.array([at for at, _ in fired])
            clock, shares = _split(groups, fired)
            busy[list(groups)] += clock[:, 1] @ shares
            end = clock[:, :1] + clock[:, 1:] * np.cumsum(shares, axis=1)
            cols = np.array(groups)
            ends[rows[:, None], cols] = end
            # a group starts where the one before it ended, the first at the call's start
            starts[rows[:, None], cols] = np.hstack((clock[:, :1], end[:, :-1]))
        arrivals = np.array([b.arrivals for b in batches])
        sends = np.array([b.sends for b in batches])
        avail = np.maximum(arrivals[:, self._channels].max(-1), ends[:, self._deps].max(-1))
        start, end = starts[:, :g], ends[:, :g]
        published = np.maximum(end, sends[:, self._links].max(-1))
        times = np.stack((avail, start, end, published)) + offset  # (4, k, g)
        firsts = np.array([b.first for b in batches], dtype=float)
        counts = np.array([b.count for b in batches], dtype=float)
        head = np.stack(
            (np.repeat(firsts, g), np.repeat(counts, g), np.tile(np.arange(g, dtype=float), k))
        )
        spans = np.vstack((head, times.reshape(4, k * g))).T
        available, published = self._windows.many(times[0], times[3])
        windows = Windows(
            [b.first for b in batches], [b.count for b in batches], self._windows.depths,
            available, published,
        )  # fmt: skip
        return Taken(spans, windows, busy)


def _by_run(batches: list[Released]) -> dict[tuple[int, ...], list[tuple[int, Fired]]]:
    """The firings of `batches` by their run of groups, each with its batch's index."""
    by_run: dict[tuple[int, ...], list[tuple[int, Fired]]] = {}
    for at, b in enumerate(batches):
        for f in b.fired:
            by_run.setdefault(f.groups, []).append((at, f))
    return by_run


def _split(
    groups: tuple[int, ...], fired: list[tuple[int, Fired]]
) -> tuple[np.ndarray, np.ndarray]:
    """Per firing of `groups`, its (start, took) and each group's share of it, from the
    cycle counter (equal shares where it did not count)."""
    clock = np.array([(f.start, f.took) for _, f in fired])
    cycles = np.diff(np.array([f.stamps for _, f in fired], dtype=float), axis=1)
    total = cycles.sum(axis=1, keepdims=True)
    shares = np.divide(cycles, total, out=np.full_like(cycles, 1 / len(groups)), where=total > 0)
    return clock, shares
