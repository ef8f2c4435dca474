"""What a worker measures of itself, apart from its decisions: busy time per phase, the
spans of its groups' firings and the level windows of its batches (the dashboard's and the
summary's data), its layout of groups, and its stats; published over Zenoh."""

from __future__ import annotations

import os
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import msgspec
import numpy as np
import zenoh

from ..core.batches import GroupInfo
from ..core.control import Counters, Layout, Rejections
from ..core.hosting import Hosting
from ..core.timing import Released, Timings
from ..core.worker_core import Counts, WorkerCore
from ..data.bus import matched
from ..data.keys import RunKeys
from ..data.wire import encode
from .cpu import thread_times

__all__ = ["FLUSH_EVERY_S", "WorkerTelemetry", "layout"]

FLUSH_EVERY_S = 0.1  # how often spans and counters go out
LEVELS = 2048  # the batches whose level windows a worker's stats report (its newest)


def layout(worker: str, version: int, hosting: Hosting, groups: list[GroupInfo]) -> bytes:
    """A worker's groups under a placement (@telemetry/<worker>/layout), JSON."""
    return msgspec.json.encode(
        Layout(
            worker=worker, version=version, groups=[[str(i) for i in g.ids] for g in groups],
            kinds=[g.kind.name for g in hosting.plan.groups],
            depths=[list(g.depths) for g in groups], deps=[list(g.deps) for g in groups],
            channels=[[str(c) for c in g.channels] for g in groups],
        )
    )  # fmt: skip


@dataclass
class WorkerTelemetry:
    """What the shell measures (the core counts its verdicts in `WorkerCore.counts`)."""

    fired: int = 0
    batches: int = 0  # released
    kernel_cpu_s: float = 0.0  # of the hostings before the current one
    sent: int = 0
    published: int = 0
    busy: dict[str, float] = field(default_factory=dict)  # seconds per phase (wall)
    # the newest LEVELS released batches, raw, with their layout and clock offset: their
    # level windows (the summary's level latencies) are made when the stats are asked
    kept: deque[tuple[Timings, list[Released], float]] = field(default_factory=deque)
    events: deque[list[Any]] = field(default_factory=lambda: deque(maxlen=200_000))
    spans: list[np.ndarray] = field(default_factory=list)  # taken since the last flush
    released: int = 0  # batches released since the last flush
    publisher: zenoh.Publisher | None = None  # @telemetry/<worker>

    def spent(self, phase: str, since: float) -> None:
        """`phase` took from `since` (perf_counter) until now."""
        self.add(phase, time.perf_counter() - since)

    def add(self, phase: str, seconds: float) -> None:
        """`phase` took `seconds` more."""
        self.busy[phase] = self.busy.get(phase, 0.0) + seconds

    def take(
        self, timings: Timings, batches: list[Released], phases: list[str], offset: float,
        telemetry: bool, record_events: bool,
    ) -> None:  # fmt: skip
        """Account for `batches` (released since the last take, `Timings.swap`'s): each
        group's kernel time under its phase (`phases`, per group), the batches kept for the
        stats' level windows, and their spans on the driver's clock (`offset`) only where
        they are read: published (`telemetry`, and something subscribes) or recorded
        (`record_events`, a fire event per group and batch). Making spans nobody read was
        most of a worker's main thread at batch 1 (6.3 µs a batch, against 1.9 for the
        kernel times alone, in a UR5 stream of 100,000 batches)."""
        if not batches:
            return
        self.batches += len(batches)
        self.released += len(batches)
        self.kept.append((timings, batches, offset))
        while sum(len(b) for _, b, _ in self.kept) - len(self.kept[0][1]) >= LEVELS:
            self.kept.popleft()
        read = telemetry and self.publisher is not None and matched(self.publisher)
        if read or record_events:
            taken = timings.spans(batches, offset)
            busy = taken.busy
            if read:
                self.spans.append(taken.spans)
            if record_events:
                self.events.extend(
                    [int(first), "fire", int(g), avail, start, end]
                    for first, _, g, avail, start, end, _ in taken.spans.tolist()
                )
        else:
            busy = timings.busy(batches)
        for phase, seconds in zip(phases, busy.tolist(), strict=True):
            self.add(phase, seconds)

    def flush(
        self, session: zenoh.Session, keys: RunKeys, worker: str, counts: Counts, spans: bool
    ) -> None:
        """Publish the spans taken since the last flush in one message, best effort (a
        congested link drops telemetry before it slows the data) and only while something
        subscribes to them (a dashboard, a recording: `take` makes them only then), and the
        counters; nothing if no batch was released since, or without `spans` (telemetry
        off)."""
        if not self.released:
            return
        taken, self.spans, self.released = self.spans, [], 0
        if not spans:  # telemetry off: nothing goes out
            return
        if taken and self.publisher is not None:  # taken while something subscribes
            self.publisher.put(encode(keys.run, 0, np.concatenate(taken)))
        c = counts
        counters = Counters(time.time(), c.frames, self.sent, self.published, c.malformed,
                            self.fired)  # fmt: skip
        session.put(keys.telemetry(worker, "counters"), msgspec.json.encode(counters))

    def stats(
        self, worker: str, host: str, core: WorkerCore, rejections: Rejections,
        clock_offset: float, groups: list[GroupInfo] | None, kernel_cpu_s: float = 0.0,
    ) -> dict[str, Any]:  # fmt: skip
        """The worker's stats (@stats/<worker>); with `groups`, its recorded events too."""
        c, hosting = core.counts, core.hosting
        out: dict[str, Any] = {
            "id": worker, "host": host, "pid": os.getpid(),
            "actors": 0 if hosting is None else len(hosting.plan.computed),
            "version": None if hosting is None else hosting.version,
            "frames": c.frames, "malformed": c.malformed, "duplicates": c.duplicates,
            "expired": c.expired, "fired": self.fired, "batches": self.batches, "sent": self.sent,
            "published": self.published, "stale": c.stale,
            "malformed_control": dict(rejections.by_kind), "busy_s": dict(self.busy),
            "clock_offset_s": clock_offset, "cpu_s": time.process_time(),
            "cpu_threads": thread_times(), "kernel_cpu_s": self.kernel_cpu_s + kernel_cpu_s,
            "levels": [
                row for t, b, offset in self.kept for row in t.spans(b, offset).windows.rows()
            ][-LEVELS:],
        }  # fmt: skip
        if groups is not None:
            out["events"] = list(self.events)
            out["groups"] = [[str(i) for i in g.ids] for g in groups]
        return out
