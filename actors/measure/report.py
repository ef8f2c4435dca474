"""The summary of a finished run (`zendyn run --json`): throughput, latencies per tick and
per emerged level, message counts, malformed payloads and the results' accuracy.

Level latency: for each batch and emerged depth, the time from the moment the inputs of
that depth's actors were all available to the moment its last actor finished, both taken
on the workers' clocks (one host: one clock) and merged over workers by maximum; each
worker keeps its most recent 2048 batches for it.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from typing import Any

import numpy as np
from zendyn.schema import Evaluator, pinocchio_tau

from ..core.levels import widen
from ..core.placement import actors
from ..data.trajectory import Trajectory
from ..shells.run import Run

__all__ = ["accuracy", "malformed_payloads", "percentiles", "stale_results", "summarize"]


def percentiles(seconds: list[float]) -> dict[str, float]:
    """p50 and p99 of durations in seconds, in milliseconds (NaN for none)."""
    if not seconds:
        return {"p50": float("nan"), "p99": float("nan")}
    ms = np.asarray(seconds) * 1e3
    return {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99))}


def _merged(counts: list[dict[str, int]]) -> dict[str, int]:
    """Counts by kind, summed over the driver and the workers."""
    out: dict[str, int] = {}
    for by_kind in counts:
        for kind, n in by_kind.items():
            out[kind] = out.get(kind, 0) + n
    return dict(sorted(out.items()))


def _levels(run: Run) -> list[dict[str, Any]]:
    merged: dict[int, dict[int, list[float]]] = {}
    for stats in run.worker_stats:
        for first, _count, depths in stats["levels"]:
            per = merged.setdefault(first, {})
            for depth, (avail, end) in depths.items():
                widen(per, int(depth), avail, end)
    placed = Counter(n.depth for n in actors(run.schema))
    out = []
    for depth in sorted(placed):
        spans = [per[depth][1] - per[depth][0] for per in merged.values() if depth in per]
        p = percentiles(spans)
        out.append(
            {"level": depth, "p50_ms": p["p50"], "p99_ms": p["p99"], "actors": placed[depth]}
        )
    return out


def joined(
    results: list[tuple[int, np.ndarray]], most: int = 4096
) -> Iterator[tuple[int, np.ndarray]]:
    """Consecutive batches of `results` (first tick, Q_D) as runs of up to `most` ticks
    (where a batch ends and the next begins): checked at a large batch's speed, not one
    call per delivered batch."""
    start, size = 0, 0
    parts: list[np.ndarray] = []
    for first, tau in results:
        if parts and (first != start + size or size + len(tau) > most):
            yield start, np.concatenate(parts)
            parts, size = [], 0
        if not parts:
            start = first
        parts.append(tau)
        size += len(tau)
    if parts:
        yield start, np.concatenate(parts)


def accuracy(
    run: Run, trajectory: Trajectory, pinocchio_ticks: int | None = None
) -> dict[str, Any]:
    """Max |Q_D - reference| over the delivered ticks and max |Q_D - Pinocchio's rnea| over
    the first `pinocchio_ticks` of them (default: all), and how many those were.

    With extensions (friction, ...), their terms (from the reference) are taken off Q_D
    before the comparison with Pinocchio, which knows only the rigid-body model.
    """
    ev = Evaluator(run.schema)
    ref_diff = pin_diff = 0.0
    budget = trajectory.ticks if pinocchio_ticks is None else pinocchio_ticks
    checked = 0
    for first, tau in joined(run.results):
        q, dq, ddq, fext = trajectory.slice(first, first + len(tau))
        ref = ev(q, dq, ddq, fext)
        ref_diff = max(ref_diff, float(np.max(np.abs(ref.tau - tau))))
        if budget > 0:
            k = min(budget, len(tau))
            pin_tau = pinocchio_tau(run.schema, q[:k], dq[:k], ddq[:k], fext[:k])
            model = tau[:k] - (ref.tau - ref.tau_model)[:k]
            pin_diff = max(pin_diff, float(np.max(np.abs(pin_tau - model))))
            budget -= k
            checked += k
    return {
        "max_abs_diff_reference": ref_diff,
        "max_abs_diff_pinocchio": pin_diff,
        "pinocchio_checked_ticks": checked,
    }


def _timeline(run: Run, bin_s: float = 0.5) -> dict[str, Any]:
    """Ticks delivered per second in bins of `bin_s` from the start of streaming: where a
    fault's dip shows."""
    bins: list[float] = []
    for at, ticks in run.deliveries:
        k = int((at - run.started_at) / bin_s)
        bins += [0.0] * (k + 1 - len(bins))
        bins[k] += ticks / bin_s
    return {"bin_s": bin_s, "ticks_per_s": bins}


def malformed_payloads(run: Run, stats: list[dict[str, Any]]) -> int:
    """The malformed frames the driver and the workers (their `stats`) counted."""
    return run.malformed + sum(s["malformed"] for s in stats)


def stale_results(run: Run, stats: list[dict[str, Any]]) -> int:
    """The results of an older placement the driver and the workers (their `stats`) dropped."""
    return run.stale + sum(s.get("stale", 0) for s in stats)


def summarize(run: Run, trajectory: Trajectory, check: dict[str, Any]) -> dict[str, Any]:
    """The run's summary object (a contract: keys are only ever added)."""
    completed = run.completed
    per_tick = [lat for _, count, lat in run.latencies for _ in range(count)]
    stats = run.worker_stats
    return {
        "run": run.id,
        "robot": run.schema.robot.name,
        "dof": run.schema.n,
        "ticks": trajectory.ticks,
        "completed": completed,
        "stopped_early": run.stopped_early,  # by Ctrl-C or SIGTERM: completed < ticks
        "batch": run.options.batch,
        "window": run.options.window,
        "placement": run.options.placement,
        "placement_chosen": run.chosen,  # placement auto: the policy and its prediction
        "shared_memory": run.shares,  # large frames to workers through shared memory
        "seconds": run.stream_seconds,
        "throughput_ticks_per_s": completed / run.stream_seconds if run.stream_seconds else 0.0,
        "latency_ms": percentiles(per_tick),
        "levels": _levels(run),
        "messages": run.messages + sum(s["sent"] + s["published"] for s in stats),
        "malformed_payloads": malformed_payloads(run, stats),
        "malformed_control": _merged(
            [run.rejections.by_kind, *(s.get("malformed_control", {}) for s in stats)]
        ),
        "duplicates_suppressed": run.duplicates + sum(s["duplicates"] for s in stats),
        "expired_batches": sum(s["expired"] for s in stats),
        "stale_results": stale_results(run, stats),
        "redriven_batches": run.redriven,
        "ticks_replayed": run.ticks_replayed,
        "recoveries": [r.summary(run.started_at) for r in run.recoveries],
        "timeline": _timeline(run),
        **check,
        "workers": [
            {
                k: s[k]
                for k in (
                    "id",
                    "host",
                    "pid",
                    "actors",
                    "frames",
                    "sent",
                    "published",
                    "malformed",
                    "malformed_control",
                    "busy_s",
                    "cpu_s",
                )
            }
            for s in stats
        ],
    }
