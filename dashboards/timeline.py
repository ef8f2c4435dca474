"""The firing timeline of one batch, drawn with Rerun's 2D primitives (Rerun has no Gantt
view): a row per worker, a bar per group firing from its start to its end, a thin mark
from the moment its inputs were all there, an arrow per link between workers (from the
sending group's publication to the receiving group's start), the critical path outlined.

Time runs along x from the batch's first firing to its last publication, scaled so that
every batch spans `WIDTH` scene units (a batch of 2 ms and one of 40 ms are both readable);
the axis is labelled in ms. A wait that began before the first firing (the batch queued
behind the ones ahead of it in the window) is cut at x = 0; the summary says how long.
Bars are filled with a thick line (Boxes2D draws outlines only). No Zenoh and no Rerun
stream here: `Recorder` feeds it firings and logs what it returns.
"""

from __future__ import annotations

import bisect
import functools
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import rerun as rr

from .graph import LEVEL_COLOURS

__all__ = ["ROW", "WIDTH", "Firing", "critical_path", "timeline_entities", "visual_bounds"]

WIDTH = 1000.0  # scene units from a batch's first available input to its last publication
ROW = 100.0  # scene units between two workers' rows
BAR = 56.0  # a firing's bar height
WAIT = 10.0  # the waiting mark's height
MIN_BAR = 2.0  # the narrowest bar drawn, so that a 2 µs firing stays visible
LABEL_SPACE = 0.16 * WIDTH  # a label's room: a bar starting closer to a labelled one gets none
CRITICAL = (220, 30, 30)


@dataclass(frozen=True)
class Firing:
    """One group's firing for one batch: on which worker, what it computed, and when (s,
    on the driver's clock) its inputs were all available, it started, ended and published."""

    worker: str
    group: int
    kind: str
    depths: tuple[int, ...]
    count: int
    level: str
    available: float
    start: float
    end: float
    published: float

    @property
    def label(self) -> str:
        depth = "-".join(map(str, self.depths))
        return f"{self.kind} ×{self.count} · depth {depth}"


def critical_path(firings: Sequence[Firing]) -> list[Firing]:
    """The chain of firings that decided the batch's latency, last one first: from the one
    published last, back through the latest-published firing that was out before each
    one's inputs were all there."""
    order = sorted(firings, key=lambda f: f.published)
    published = [f.published for f in order]
    chain: list[Firing] = []
    used: set[int] = set()
    at = len(order) - 1
    while at >= 0 and len(chain) < 64:
        chain.append(order[at])
        used.add(at)
        at = bisect.bisect_right(published, order[at].available + 1e-9) - 1
        while at >= 0 and at in used:
            at -= 1
    return chain


def links(
    firings: Sequence[Firing], feeds: Mapping[tuple[str, int], Iterable[tuple[str, int]]]
) -> list[tuple[Firing, Firing]]:
    """(sender, receiver) per receiving firing and sending worker: of the groups on another
    worker that feed a firing, the one published last (the link it waited for)."""
    by_group = {(f.worker, f.group): f for f in firings}
    out = []
    for receiver in firings:
        latest: dict[str, Firing] = {}
        for source in feeds.get((receiver.worker, receiver.group), ()):
            sender = by_group.get(source)
            best = None if sender is None else latest.get(sender.worker)
            if sender is not None and (best is None or sender.published > best.published):
                latest[sender.worker] = sender
        out += [(sender, receiver) for sender in latest.values()]
    return out


def _labels(firings: Sequence[Firing], x: Callable[[float], float]) -> list[str]:
    """Each bar's label, longest firings first, or "" where the label would overprint one
    already placed on its row (hovering a bar shows every bar's)."""
    placed: dict[str, list[float]] = {}
    labels = [""] * len(firings)
    for at in sorted(range(len(firings)), key=lambda i: firings[i].start - firings[i].end):
        f = firings[at]
        taken = placed.setdefault(f.worker, [])
        if all(abs(x(f.start) - other) >= LABEL_SPACE for other in taken):
            labels[at] = f.label
            taken.append(x(f.start))
    return labels


def _fill(x0: float, x1: float, y: float) -> list[tuple[float, float]]:
    """A segment whose line, with round caps of the bar's half-height (wide bars) or
    half-width (narrow ones), covers exactly the bar from x0 to x1 around row y."""
    width = max(x1 - x0, MIN_BAR)
    if width >= BAR:
        return [(x0 + BAR / 2, y), (x0 + width - BAR / 2, y)]
    return [(x0 + width / 2, y - BAR / 2 + width / 2), (x0 + width / 2, y + BAR / 2 - width / 2)]


def _rgba(colours: Iterable[tuple[int, ...]]) -> np.ndarray:
    """Colours (RGB, or RGBA) packed as Rerun stores them, 0xRRGGBBAA: its fast path (a
    list of tuples was converted colour by colour, a sixth of a timeline's logging)."""
    return np.array([_packed(c) for c in colours], dtype=np.uint32)


@functools.cache
def _packed(colour: tuple[int, ...]) -> int:
    r, g, b, a = (*colour, 255) if len(colour) == 3 else colour
    return (r << 24) | (g << 16) | (b << 8) | a


def _step(total_ms: float) -> float:
    """A round grid step (1, 2 or 5 times a power of ten) giving 4 to 10 lines."""
    raw = max(total_ms, 1e-6) / 6
    power = 10 ** math.floor(math.log10(raw))
    return next(m * power for m in (1, 2, 5, 10) if m * power >= raw)


def visual_bounds(workers: int) -> tuple[tuple[float, float], tuple[float, float]]:
    """The scene's x and y range for `workers` rows, with room for the labels."""
    return (-0.12 * WIDTH, 1.04 * WIDTH), (-0.9 * ROW, (workers - 0.4) * ROW)


def timeline_entities(
    first: int,
    ticks: int,
    firings: Sequence[Firing],
    workers: Sequence[str],
    feeds: Mapping[tuple[str, int], Iterable[tuple[str, int]]],
) -> dict[str, tuple[rr.AsComponents, ...]]:
    """Entity path -> what to log there, for every part of one batch's timeline."""
    t0 = min(f.start for f in firings)
    total = max(f.published for f in firings) - t0
    scale = WIDTH / max(total, 1e-9)
    row = {w: i * ROW for i, w in enumerate(workers)}

    def x(t: float) -> float:
        return (t - t0) * scale

    def ms(t: float) -> float:
        return (t - t0) * 1e3

    colours = _rgba(LEVEL_COLOURS[f.level] for f in firings)
    bars = rr.Boxes2D(
        mins=[(x(f.start), row[f.worker] - BAR / 2) for f in firings],
        sizes=[(max(x(f.end) - x(f.start), MIN_BAR), BAR) for f in firings],
        colors=colours,
        labels=_labels(firings, x),
        show_labels=True,
        radii=-1.0,
        draw_order=20.0,
    )
    spans = rr.AnyValues(
        worker=[f.worker for f in firings],
        group=[f.group for f in firings],
        kind=[f.kind for f in firings],
        depth=[f.depths[0] for f in firings],
        count=[f.count for f in firings],
        available_ms=[ms(f.available) if f.available > 0 else 0.0 for f in firings],
        start_ms=[ms(f.start) for f in firings],
        end_ms=[ms(f.end) for f in firings],
        published_ms=[ms(f.published) for f in firings],
    )
    waiting = [f for f in firings if 0 < f.available < f.start]
    waits = rr.Boxes2D(
        mins=[(x(max(f.available, t0)), row[f.worker] - WAIT / 2) for f in waiting],
        sizes=[(x(f.start) - x(max(f.available, t0)), WAIT) for f in waiting],
        colors=_rgba(LEVEL_COLOURS[f.level] for f in waiting),
        radii=-0.5,
        draw_order=10.0,
    )
    fill = rr.LineStrips2D(  # strips as one (strips, 2, 2) array: rerun's fast path
        np.array([_fill(x(f.start), x(f.end), row[f.worker]) for f in firings]),
        radii=[min(max(x(f.end) - x(f.start), MIN_BAR), BAR) / 2 for f in firings],
        colors=_rgba((*LEVEL_COLOURS[f.level], 150) for f in firings),
        draw_order=15.0,
    )
    pairs = links(firings, feeds)
    arrows = rr.Arrows2D(
        origins=[(x(s.published), row[s.worker]) for s, _ in pairs],
        vectors=[(x(r.start) - x(s.published), row[r.worker] - row[s.worker]) for s, r in pairs],
        colors=_rgba([(90, 90, 90)] * len(pairs)),
        radii=-0.75,
        draw_order=30.0,
    )
    chain = critical_path(firings)
    critical = rr.Boxes2D(
        mins=[(x(f.start), row[f.worker] - BAR / 2 - 4) for f in chain],
        sizes=[(max(x(f.end) - x(f.start), MIN_BAR), BAR + 8) for f in chain],
        colors=_rgba([CRITICAL] * len(chain)),
        radii=-2.0,
        draw_order=40.0,
    )
    step = _step(total * 1e3)
    marks = np.arange(0.0, total * 1e3 * (1 + 1e-9), step)  # none beyond the batch
    top, bottom = -0.7 * ROW, (len(workers) - 0.5) * ROW
    grid = rr.LineStrips2D(
        np.array([[(m / 1e3 * scale, top), (m / 1e3 * scale, bottom)] for m in marks]),
        colors=_rgba([(200, 200, 200)]),
        radii=-0.5,
        draw_order=0.0,
    )
    axis = rr.Points2D(
        [(m / 1e3 * scale, top) for m in marks],
        labels=[f"{m:g} ms" for m in marks],
        show_labels=True,
        radii=-2.0,
        colors=_rgba([(120, 120, 120)]),
    )
    names = rr.Points2D(
        [(-0.08 * WIDTH, row[w]) for w in workers],
        labels=list(workers),
        show_labels=True,
        radii=-3.0,
        colors=_rgba([(60, 60, 60)]),
    )
    path = " ← ".join(f"{f.label} on {f.worker}" for f in chain[:6])
    more = f" ← … ({len(chain) - 6} more)" if len(chain) > 6 else ""
    queued = t0 - min((f.available for f in firings if f.available > 0), default=t0)
    summary = (
        f"Batch at tick {first} ({ticks} ticks): {len(firings)} firings on "
        f"{len({f.worker for f in firings})} workers, {total * 1e3:.3f} ms from the first "
        f"firing to the last publication, after {max(queued, 0.0) * 1e3:.3f} ms queued. "
        f"Critical path (red), last step first: {path}{more}."
    )
    return {
        "timeline/firings": (bars, spans),
        "timeline/firings/fill": (fill,),
        "timeline/waiting": (waits,),
        "timeline/links": (arrows,),
        "timeline/critical_path": (critical,),
        "timeline/grid": (grid,),
        "timeline/axis": (axis,),
        "timeline/workers": (names,),
        "timeline/summary": (rr.TextDocument(summary, media_type="text/markdown"),),
    }
