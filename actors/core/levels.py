"""The one definition of a level's latency window, shared by workers, the run's summary and
the dashboard: for each emerged depth, the latest moment its actors' inputs were all
available and the latest moment one of its actors published, taken as maxima."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["DepthWindows", "widen"]


def widen(levels: dict[int, list[float]], depth: int, available: float, published: float) -> None:
    """Grow depth's [available, published] window to include one group (or one worker)."""
    a, p = levels.get(depth, [0.0, 0.0])
    levels[depth] = [max(a, available), max(p, published)]


class DepthWindows:
    """The windows of many groups at once (a worker's batch): `widen` over every group of
    each depth, as two array reductions instead of a Python call per group."""

    def __init__(self, depths: Sequence[Sequence[int]]) -> None:
        """`depths`: per group, the emerged depths of its nodes."""
        by_depth = sorted((d, g) for g, ds in enumerate(depths) for d in ds)
        self.depths = sorted({d for d, _ in by_depth})
        self._order = np.array([g for _, g in by_depth], dtype=np.intp)
        self._starts = np.searchsorted([d for d, _ in by_depth], self.depths)

    def __call__(self, available: np.ndarray, published: np.ndarray) -> dict[int, list[float]]:
        """Per depth, [available, published]: the maxima over its groups (times >= 0)."""
        a, p = self.many(available[None], published[None])
        return {
            d: [x, y] for d, x, y in zip(self.depths, a[0].tolist(), p[0].tolist(), strict=True)
        }

    def many(self, available: np.ndarray, published: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The windows of several batches at once: (batches, groups) times in, (batches,
        depths) arrays of the windows' ends out, in the order of `depths`."""
        if not self.depths:
            empty = np.zeros((len(available), 0))
            return empty, empty
        a = np.maximum.reduceat(available[:, self._order], self._starts, axis=1)
        p = np.maximum.reduceat(published[:, self._order], self._starts, axis=1)
        return a, p
