"""A scenario's expectations checked against what its run measured, and the verdict table."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from .scenario import Expect

__all__ = ["check", "table"]


def _row(name: str, budget: Any, measured: Any, passed: bool) -> dict[str, Any]:
    return {"name": name, "budget": budget, "measured": measured, "passed": bool(passed)}


def _at_most(name: str, budget: float | None, measured: float | None) -> list[dict[str, Any]]:
    if budget is None:
        return []
    return [_row(name, budget, measured, measured is not None and measured <= budget)]


def _at_least(name: str, budget: float | None, measured: float | None) -> list[dict[str, Any]]:
    if budget is None:
        return []
    return [_row(name, budget, measured, measured is not None and measured >= budget)]


def check(
    expect: Expect, summary: dict[str, Any] | None, error: str | None, exactly_once: bool,
    rogues: Sequence[dict[str, Any]], fuzzed: Sequence[Mapping[str, int]] = (),
) -> list[dict[str, Any]]:  # fmt: skip
    """One row per expectation: name, budget, measured, passed. `summary` is None when the
    run failed (then `error` says why); `exactly_once`: the delivered ticks are 0..T-1;
    `fuzzed`: what each fuzz fault's messages must have added to the counters."""
    if expect.fails:
        failed = error is not None and "ticks not completed" in error
        return [_row("fails", True, error or "completed", failed)]
    rows = [_row("completes", True, error or "completed", error is None)]
    if summary is None:
        return rows
    if expect.all_ticks:
        measured = f"{summary['completed']}/{summary['ticks']}"
        rows.append(_row("all_ticks", True, measured, exactly_once))
    events = summary["recoveries"]
    lost = [r for r in events if r["event"] == "lost"]
    gone = [r for r in events if r["event"] in ("lost", "reconnected")]  # both were missed
    recovered = [r["recovered_after_ms"] for r in events]
    detected = [r["detected_after_ms"] for r in gone if r["detected_after_ms"] is not None]
    latency = summary["latency_ms"]
    rows += _at_most("max_abs_diff_pinocchio", expect.max_abs_diff_pinocchio,
                     summary["max_abs_diff_pinocchio"])  # fmt: skip
    rows += _at_most("max_recovery_ms", expect.max_recovery_ms,
                     max(recovered) if recovered and None not in recovered else None)  # fmt: skip
    rows += _at_most("max_detection_ms", expect.max_detection_ms, max(detected, default=None))
    rows += _at_least("min_recoveries", expect.min_recoveries, len(gone))
    rows += _at_most("max_workers_lost", expect.max_workers_lost, len(lost))
    joined = [r for r in events if r["event"] == "joined"]
    rows += _at_least("min_rejoins", expect.min_rejoins, len(joined))
    placed = sum(w["actors"] > 0 for w in summary["workers"])
    rows += _at_least("min_workers_placed", expect.min_workers_placed, placed)
    rows += _at_least("min_throughput_ticks_per_s", expect.min_throughput_ticks_per_s,
                      summary["throughput_ticks_per_s"])  # fmt: skip
    rows += _at_most("max_latency_p50_ms", expect.max_latency_p50_ms, latency["p50"])
    rows += _at_most("max_latency_p99_ms", expect.max_latency_p99_ms, latency["p99"])
    levels = {str(lv["level"]): lv["p99_ms"] for lv in summary["levels"]}
    for level, budget in sorted(expect.level_p99_ms.items()):
        rows += _at_most(f"level_p99_ms.{level}", budget, levels.get(level))
    rows += _at_least("min_malformed_payloads", expect.min_malformed_payloads,
                      summary["malformed_payloads"])  # fmt: skip
    if expect.rogue_refused is not None:
        delivered = sum(r["delivered"] for r in rogues)
        measured = f"{len(rogues)} rogue(s), {delivered} message(s) delivered"
        refused = bool(rogues) and delivered == 0
        rows.append(_row("rogue_refused", expect.rogue_refused, measured,
                         refused == expect.rogue_refused))  # fmt: skip
    if expect.fuzz_accounted is not None:
        rows.append(_fuzz_row(expect.fuzz_accounted, summary, fuzzed))
    return rows


def _fuzz_row(
    budget: bool, summary: dict[str, Any], fuzzed: Sequence[Mapping[str, int]]
) -> dict[str, Any]:
    """Whether the run counted exactly the fuzz faults' messages: malformed payloads (the
    driver's and the workers'), stale results, the driver's malformed ready messages, and
    every worker's malformed placements and stops."""
    want = {
        k: sum(f[k] for f in fuzzed)
        for k in ("malformed_payloads", "stale_results", "malformed_ready")
    }
    each = sum(f["malformed_control_per_worker"] for f in fuzzed)
    got = {
        "malformed_payloads": summary["malformed_payloads"],
        "stale_results": summary["stale_results"],
        "malformed_ready": summary["malformed_control"].get("ready", 0),
    }
    per_worker = [w["malformed_control"] for w in summary["workers"]]
    counted = sorted({c.get("placement", 0) + c.get("stop", 0) for c in per_worker})
    payloads = [w["malformed"] for w in summary["workers"]]  # the rest are the driver's
    measured = (f"{got} (workers' payloads {payloads}), per worker placement+stop {counted} "
                f"(sent: {want}, {each} each)")  # fmt: skip
    accounted = bool(fuzzed) and got == want and counted == [each]
    return _row("fuzz_accounted", budget, measured, accounted == budget)


def _text(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.3g}"
    return str(value)


def table(name: str, rows: Sequence[dict[str, Any]]) -> str:
    """The verdict of one scenario as a text table."""
    verdict = "PASS" if all(r["passed"] for r in rows) else "FAIL"
    width = max([len(r["name"]) for r in rows] + [11])
    lines = [f"scenario {name}: {verdict}",
             f"  {'expectation':<{width}}  {'budget':>10}  {'measured':<28}  result"]  # fmt: skip
    for r in rows:
        result = "pass" if r["passed"] else "FAIL"
        measured = _text(r["measured"])[:60]
        lines.append(f"  {r['name']:<{width}}  {_text(r['budget']):>10}  {measured:<28}  {result}")
    return "\n".join(lines)
