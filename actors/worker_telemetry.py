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

from .batches import GroupInfo
from .control import Counters, Layout, Rejections
from .hosting import Hosting
from .keys import RunKeys
from .wire import encode
from .worker_core import Counts, WorkerCore

__all__ = ["FLUSH_EVERY_S", "WorkerTelemetry", "layout"]

FLUSH_EVERY_S = 0.1  # how often spans and counters go out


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
    sent: int = 0
    published: int = 0
    busy: dict[str, float] = field(default_factory=dict)  # seconds per phase (wall)
    # per batch and emerged depth, (avail, end): the summary's level latencies, from the
    # most recent batches only, so a long run's memory stays flat
    levels: deque[list[Any]] = field(default_factory=lambda: deque(maxlen=2048))
    events: deque[list[Any]] = field(default_factory=lambda: deque(maxlen=200_000))
    spans: list[np.ndarray] = field(default_factory=list)  # per batch since the last flush
    publisher: zenoh.Publisher | None = None  # @telemetry/<worker>
    last_flush: float = field(default_factory=time.monotonic)

    def spent(self, phase: str, since: float) -> None:
        """`phase` took from `since` (perf_counter) until now."""
        self.add(phase, time.perf_counter() - since)

    def add(self, phase: str, seconds: float) -> None:
        """`phase` took `seconds` more."""
        self.busy[phase] = self.busy.get(phase, 0.0) + seconds

    def due(self) -> bool:
        return bool(self.spans) and time.monotonic() - self.last_flush > FLUSH_EVERY_S

    def flush(self, session: zenoh.Session, keys: RunKeys, worker: str, counts: Counts) -> None:
        """Publish the spans gathered since the last flush: one message, best effort (a
        congested link drops telemetry before it slows the data), and the counters."""
        self.last_flush = time.monotonic()
        rows, self.spans = np.concatenate(self.spans), []
        if self.publisher is not None:
            self.publisher.put(encode(keys.run, 0, rows))
        c = counts
        counters = Counters(time.time(), c.frames, self.sent, self.published, c.malformed,
                            self.fired)  # fmt: skip
        session.put(keys.telemetry(worker, "counters"), msgspec.json.encode(counters))

    def stats(
        self, worker: str, host: str, core: WorkerCore, rejections: Rejections,
        clock_offset: float, groups: list[GroupInfo] | None,
    ) -> dict[str, Any]:  # fmt: skip
        """The worker's stats (@stats/<worker>); with `groups`, its recorded events too."""
        c, hosting = core.counts, core.hosting
        out: dict[str, Any] = {
            "id": worker, "host": host, "pid": os.getpid(),
            "actors": 0 if hosting is None else len(hosting.plan.computed),
            "version": None if hosting is None else hosting.version,
            "frames": c.frames, "malformed": c.malformed, "duplicates": c.duplicates,
            "expired": c.expired, "fired": self.fired, "sent": self.sent,
            "published": self.published, "stale": c.stale,
            "malformed_control": dict(rejections.by_kind), "busy_s": dict(self.busy),
            "clock_offset_s": clock_offset, "cpu_s": time.process_time(),
            "levels": list(self.levels),
        }  # fmt: skip
        if groups is not None:
            out["events"] = list(self.events)
            out["groups"] = [[str(i) for i in g.ids] for g in groups]
        return out
