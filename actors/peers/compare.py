"""The side-by-side of `zendyn bench --peers`: one entry per engine and batch, ratios to
zendyn at batch 1 and at each engine's best batch, and the equal-work check."""

from __future__ import annotations

from typing import Any

__all__ = ["TOLERANCE", "compare", "peers_table"]

TOLERANCE = 1e-9  # max |peer - reference| / max(1, |reference|): the same work was done


def _best(entries: list[dict[str, Any]], engine: str) -> dict[str, Any]:
    return max((e for e in entries if e["engine"] == engine), key=lambda e: e["ticks_per_s"])


def _at(entries: list[dict[str, Any]], engine: str, batch: int) -> dict[str, Any]:
    return next(e for e in entries if e["engine"] == engine and e["batch"] == batch)


def same_placement(
    measured: list[dict[str, Any]], by_placement: dict[str, dict[int, float]]
) -> list[dict[str, Any]]:
    """zendyn's ticks/s over a peer mode's that places as a zendyn placement does (dora's
    `balanced` and `replicas`), batch by batch."""
    return [
        {"engine": m["engine"], "mode": m["mode"], "batch": m["batch"],
         "zendyn_ticks_per_s": by_placement[m["mode"]][m["batch"]],
         "ticks_per_s": m["ticks_per_s"],
         "ticks_per_s_ratio": by_placement[m["mode"]][m["batch"]] / m["ticks_per_s"]}
        for m in measured if m["batch"] in by_placement.get(m["mode"], {})
    ]  # fmt: skip


def compare(
    ours: list[dict[str, Any]], child: dict[str, Any],
    by_placement: dict[str, dict[int, float]] | None = None,
) -> dict[str, Any]:  # fmt: skip
    """`peers` (the faster Ray or dora mode per batch; every mode in `peer_modes`),
    `peer_ratios` (zendyn over each engine), `peer_same_placement` (zendyn over a peer's
    mode in the same placement, where `by_placement` has it) and whether every peer result
    equals the reference."""
    measured: list[dict[str, Any]] = child["rows"]
    peers = list(ours)
    for engine in dict.fromkeys(m["engine"] for m in measured):
        for batch in dict.fromkeys(m["batch"] for m in measured if m["engine"] == engine):
            modes = [m for m in measured if m["engine"] == engine and m["batch"] == batch]
            peers.append(max(modes, key=lambda m: m["ticks_per_s"]))
    first = min(e["batch"] for e in ours)
    z1, zbest = _at(peers, "zendyn", first), _best(peers, "zendyn")
    ratios = {}
    for engine in dict.fromkeys(e["engine"] for e in peers if e["engine"] != "zendyn"):
        e1, ebest = _at(peers, engine, first), _best(peers, engine)
        ratios[engine] = {
            "batch": first,
            "ticks_per_s_ratio": z1["ticks_per_s"] / e1["ticks_per_s"],
            "best_batch": {"zendyn": zbest["batch"], engine: ebest["batch"]},
            "best_ticks_per_s_ratio": zbest["ticks_per_s"] / ebest["ticks_per_s"],
            "latency_p50_ratio": e1["latency_ms"]["p50"] / z1["latency_ms"]["p50"],
        }
    worst = max((m["max_abs_diff_reference"] for m in measured), default=0.0)
    return {
        "peers": peers,
        "peer_modes": measured,
        "peer_setting": {"interfaces": child["interfaces"], "versions": child["versions"]},
        "peer_ratios": ratios,
        "peer_same_placement": same_placement(measured, by_placement or {}),
        "peers_max_abs_diff_reference": worst,
        "peers_equal_reference": worst <= TOLERANCE,
    }


def peers_table(result: dict[str, Any]) -> str:
    """The side-by-side as text: every engine and batch, then the ratios to zendyn."""
    lines = [
        f"same schema on every engine, {result['workers']} workers, window {result['window']}"
        " for ticks/s, latency per batch at window 1",
        f"{'engine':<10} {'mode':<9} {'batch':>5} {'ticks/s':>10} {'p50 ms':>9} {'p99 ms':>9}",
    ]
    for e in result["peers"]:
        lat, how = e["latency_ms"], e.get("mode", e.get("placement", ""))
        lines.append(
            f"{e['engine']:<10} {how:<9} {e['batch']:>5} {e['ticks_per_s']:>10.1f}"
            f" {lat['p50']:>9.2f} {lat['p99']:>9.2f}"
        )
    for engine, r in result["peer_ratios"].items():
        lines.append(
            f"zendyn over {engine}: ticks/s {r['ticks_per_s_ratio']:.3g}x at batch {r['batch']},"
            f" {r['best_ticks_per_s_ratio']:.3g}x at the best batches"
            f" ({r['best_batch']['zendyn']} / {r['best_batch'][engine]});"
            f" {engine}'s p50 latency {r['latency_p50_ratio']:.3g}x zendyn's"
        )
    same: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in result.get("peer_same_placement", []):
        same.setdefault((r["engine"], r["mode"]), []).append(r)
    for (engine, mode), rows in same.items():
        ratios = "/".join(f"{r['ticks_per_s_ratio']:.3g}x" for r in rows)
        batches = "/".join(str(r["batch"]) for r in rows)
        lines.append(f"zendyn {mode} over {engine} {mode}: ticks/s {ratios} at batch {batches}")
    verdict = "equal" if result["peers_equal_reference"] else "NOT equal"
    lines.append(
        f"peer results {verdict} to the reference (max scaled |diff| "
        f"{result['peers_max_abs_diff_reference']:.1e})"
    )
    return "\n".join(lines)
