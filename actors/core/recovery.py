"""What a run remembers of its faults: recoveries for the summary, and `--chaos` faults.

The driver is the coordinator of recovery: it already holds the source, the sink and the
placement versions, and a run cannot outlive it, so no election is needed. When a worker's
liveliness token goes (a closed connection at once; a hung worker when its lease runs out)
or a new worker announces itself, the driver publishes a new placement over the live
workers (deterministic, as always), waits until each took it, and drives again every batch
in flight that had not completed. Link messages carry their placement version, so values
of an older placement (a late or resumed worker) are dropped, never mixed in.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field
from typing import Any

__all__ = ["Chaos", "Recovery", "ticks_spans"]


@dataclass
class Recovery:
    """One re-placement: a worker lost (or joined), how fast it was seen and mended."""

    worker: str
    event: str  # "lost", "reconnected" (lost and back before its actors moved), "joined"
    detected_at: float  # driver's clock, s
    fault_at: float | None  # when the fault happened, if known (chaos, last telemetry)
    actors_moved: int = 0
    ticks_replayed: int = 0
    recovered_at: float | None = None  # the first delivery after the re-placement

    def summary(self, started_at: float) -> dict[str, Any]:
        """The summary's entry; `at_s`: detection, in seconds after streaming began."""

        def ms(a: float | None, b: float | None) -> float | None:
            return None if a is None or b is None else round(1e3 * (b - a), 3)

        return {
            "worker": self.worker,
            "event": self.event,
            "at_s": round(self.detected_at - started_at, 3),
            "detected_after_ms": ms(self.fault_at, self.detected_at),
            "actors_moved": self.actors_moved,
            "ticks_replayed": self.ticks_replayed,
            "recovered_after_ms": ms(self.detected_at, self.recovered_at),
        }


@dataclass
class Chaos:
    """`count` faults at random batches, each killing a random local worker with SIGKILL
    (both drawn from `rng`, seeded); the run starts a replacement, as a supervisor would."""

    count: int
    batches: int
    seed: int = 0
    due_at: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        rng = random.Random(self.seed)
        lo, hi = max(1, self.batches // 10), max(2, self.batches - self.batches // 10)
        self.due_at = sorted(rng.randrange(lo, hi) for _ in range(self.count))
        self.rng = rng

    def due(self, delivered: int) -> bool:
        """True once for each scheduled fault whose batch has been delivered."""
        if self.due_at and delivered >= self.due_at[0]:
            self.due_at.pop(0)
            return True
        return False


def ticks_spans(batches: list[tuple[int, int]], most: int = 10) -> str:
    """`0-15, 32-47 ...`: the tick ranges of batches (first, count), for messages about
    incomplete ticks."""
    spans = ", ".join(f"{first}-{first + count - 1}" for first, count in batches[:most])
    return spans + (" ..." if len(batches) > most else "")
