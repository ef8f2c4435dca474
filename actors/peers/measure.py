"""One measuring protocol for every engine: stream batches, keep a window in flight.

An engine submits a batch of ticks and later returns its drive torques; `measure` streams
a trajectory through it for a bounded time, checks every batch against the reference
evaluator, and gives ticks/s (window W) and per-batch latency (window 1).
"""

from __future__ import annotations

import time
from collections import deque
from typing import Any, Protocol

import numpy as np
from zendyn.schema import Evaluator, Schema

from ..data.trajectory import make_trajectory
from ..measure.report import percentiles

__all__ = ["CYCLE", "Engine", "measure"]

CYCLE = 16  # batches in the trajectory an engine streams (round and round)


class Engine(Protocol):
    """What `measure` drives: an asynchronous evaluator of tick batches."""

    def submit(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, fext: np.ndarray) -> Any:
        """Start one batch; a handle for `result`."""
        ...

    def result(self, handle: Any) -> np.ndarray:
        """Wait for a submitted batch: its drive torques (B, n)."""
        ...


def _stream(
    engine: Engine, batches: list[tuple[np.ndarray, ...]], refs: list[np.ndarray],
    window: int, seconds: float, least: int,
) -> tuple[int, float, list[float], float]:  # fmt: skip
    """Batches done, elapsed seconds, their latencies and the largest scaled deviation."""
    inflight: deque[tuple[int, float, Any]] = deque()
    done, worst, latencies = 0, 0.0, []
    sent, t0 = 0, time.perf_counter()
    while True:
        now = time.perf_counter()
        more = now - t0 < seconds or sent < least
        while more and len(inflight) < window:
            at = sent % len(batches)
            inflight.append((at, time.perf_counter(), engine.submit(*batches[at])))
            sent += 1
            more = time.perf_counter() - t0 < seconds or sent < least
        if not inflight:
            break
        at, started, handle = inflight.popleft()
        tau = engine.result(handle)
        latencies.append(time.perf_counter() - started)
        ref = refs[at]
        worst = max(worst, float(np.max(np.abs(tau - ref) / np.maximum(1.0, np.abs(ref)))))
        done += 1
    return done, time.perf_counter() - t0, latencies, worst


def measure(
    engine: Engine, schema: Schema, batch: int, window: int, seconds: float
) -> dict[str, Any]:
    """Ticks/s with `window` batches in flight for about `seconds`, then the latency of
    single batches (window 1) for about half that; at least 3 and 5 batches."""
    traj = make_trajectory(schema.robot, "sinusoid", batch * CYCLE)
    batches = [traj.slice(k * batch, (k + 1) * batch) for k in range(CYCLE)]
    evaluator = Evaluator(schema)
    refs = [evaluator(*b).tau.copy() for b in batches]
    _stream(engine, batches, refs, 1, 0.0, 1)  # warm-up: first calls build caches
    done, elapsed, _, worst = _stream(engine, batches, refs, window, seconds, 3)
    _, _, latencies, worst_single = _stream(engine, batches, refs, 1, seconds / 2, 5)
    return {
        "batch": batch,
        "window": window,
        "ticks_per_s": done * batch / elapsed,
        "latency_ms": percentiles(latencies),
        "latency_samples": len(latencies),
        "max_abs_diff_reference": max(worst, worst_single),
    }
