"""The one definition of a level's latency window, shared by workers, the run's summary and
the dashboard: for each emerged depth, the latest moment its actors' inputs were all
available and the latest moment one of its actors published, taken as maxima."""

from __future__ import annotations

__all__ = ["widen"]


def widen(levels: dict[int, list[float]], depth: int, available: float, published: float) -> None:
    """Grow depth's [available, published] window to include one group (or one worker)."""
    a, p = levels.get(depth, [0.0, 0.0])
    levels[depth] = [max(a, available), max(p, published)]
