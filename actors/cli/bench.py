"""`zendyn bench`: zendyn beside the reference evaluator, Pinocchio and the peers, as a
table or JSON."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from zendyn.actors.cli.schema import add_robot_options, schema_from_args
from zendyn.actors.cli.words import examples
from zendyn.actors.core.model import load_profile
from zendyn.actors.core.placement import place
from zendyn.actors.data.output import emit
from zendyn.actors.measure.bench import (
    ACCURACY,
    BATCHES,
    PEER_BATCHES,
    PLACEMENTS,
    TELEMETRY_PAIRS,
    bench,
)
from zendyn.actors.peers import PEERS, check_engines
from zendyn.actors.peers.compare import peers_table
from zendyn.schema import ZendynError


def cpu_line(cpu: dict[str, Any]) -> str:
    """A row's CPU per batch: the driver's parts (the runtime's Python + Zenoh's threads),
    and its workers' (their mean: kernels + the rest of the runtime's Python + Zenoh's)."""
    workers, driver = list(cpu["workers"].values()), cpu["driver"]

    def mean(part: str) -> float:
        return sum(w[part] for w in workers) / max(1, len(workers))

    return (
        f"{driver['rest']:.0f} + {driver.get('zenoh', 0.0):.0f}, {mean('kernels'):.0f}"
        f" + {mean('rest'):.0f} + {mean('zenoh'):.0f}"
    )


def round_trip_line(row: dict[str, Any]) -> str:
    """A raw Zenoh round trip's rate and each side's CPU (Zenoh's threads + callbacks)."""
    cpu = row["cpu_us_per_round_trip"]
    sides = ", ".join(f"{side} {c['zenoh']:.0f} + {c['callbacks']:.0f}" for side, c in cpu.items())
    return (
        f"raw Zenoh round trips of {row['bytes']} B, {row['window']} in flight:"
        f" {row['round_trips_per_s']:.0f}/s; CPU us per round trip (Zenoh + callbacks) {sides}"
    )


def table(result: dict[str, Any]) -> str:
    """The results as text, one row per batch size."""
    cpus = result["machine"]["cpus"]
    lines = [
        f"zendyn bench: {result['robot']}, {result['workers']} workers, {cpus} CPUs;"
        f" placement {result['placement']}, the best of"
        f" {', '.join(p['placement'] for p in result['placements'])}",
        f"{'batch':>6} {'reference t/s':>14} {'zendyn t/s':>11} {'ratio':>6} {'zendyn msg/s':>13}"
        f" {'predicted t/s':>14}  CPU us/batch: driver rest + Zenoh, worker kernels + rest + Zenoh",
    ]
    for r in result["by_batch"]:
        lines.append(
            f"{r['batch']:>6} {r['reference_ticks_per_s']:>14.0f} {r['zendyn_ticks_per_s']:>11.0f}"
            f" {r['ratio_vs_reference']:>6.2f} {r['zendyn_msgs_per_s']:>13.0f}"
            f" {r['predicted_ticks_per_s']:>14.0f}  {cpu_line(r['cpu_us_per_batch'])}"
        )
    lat, tel, hosted = result["latency_ms"], result["telemetry"], result["latency_in_process_ms"]
    lines += [
        f"best ratio {result['ratio_vs_reference']:.2f} at batch {result['best_batch']}",
        f"single-tick latency (window 1, batch 1): p50 {lat['p50']:.2f} ms,"
        f" p99 {lat['p99']:.2f} ms; with the workers in the driver's process (--in-process)"
        f" p50 {hosted['p50']:.2f} ms, p99 {hosted['p99']:.2f} ms",
        f"raw Zenoh 64 B puts between two processes: {result['zenoh_msgs_per_s']:.0f} msg/s",
        *(round_trip_line(r) for r in result["zenoh_round_trips"]),
        f"Pinocchio (rnea, crba, Coriolis matrix, gravity) at batch {result['best_batch']}:"
        f" {result['pinocchio_ticks_per_s']:.0f} ticks/s (rnea alone"
        f" {result['pinocchio_rnea_ticks_per_s']:.0f}); the reference evaluator at"
        f" {result['reference_vs_pinocchio']:.2f}x Pinocchio",
        f"every runtime result against the reference: max |diff|"
        f" {result['max_abs_diff_reference']:.1e}",
    ]
    lines += [
        f"telemetry at batch {t['batch']}: {t['ticks_per_s_with']:.0f} ticks/s with,"
        f" {t['ticks_per_s_without']:.0f} without, medians of {len(t['pairs'])} each"
        f" ({100 * t['overhead']:.1f}% cost; by pair"
        f" {', '.join(f'{100 * c:.1f}' for c in t['pairs'])}%)"
        for t in tel["by_batch"]
    ]
    model = result["model"]
    if model["rows"]:
        low, high = model["predicted_over_measured"]
        lines.append(
            f"the cost model: {model['within']} of {model['rows']} rows predicted within"
            f" ±{100 * model['tolerance']:.0f}% (predicted over measured {low:.2f}–{high:.2f})"
            + (f"; each row the median of {result['repeats']} runs" if result["repeats"] > 1
               else "")
        )  # fmt: skip
    for p in result["placements"]:
        ratios = ", ".join(f"{r['ratio_vs_reference']:.2f}" for r in p["by_batch"])
        chose = [r["policy"] for r in p["by_batch"]]
        chosen = "" if chose == [p["placement"]] * len(chose) else f" (chose {', '.join(chose)})"
        lines.append(
            f"placement {p['placement']}: ratio by batch {ratios}{chosen};"
            f" best {p['ratio_vs_reference']:.2f} at batch {p['best_batch']};"
            f" latency p50 {p['latency_ms']['p50']:.2f} ms,"
            f" p99 {p['latency_ms']['p99']:.2f} ms"
        )
    return "\n".join(lines)


def register(commands: argparse._SubParsersAction) -> None:
    """Add `bench` to the CLI."""
    p = commands.add_parser(
        "bench", help="the actor runtime beside the reference, raw Zenoh and Pinocchio",
        **examples(
            "zendyn bench",
            "zendyn bench --batches 1,64 --placement replicas --json bench.json",
            "zendyn bench --robot ur5 --workers 3 --peers dask,ray --json bench.json",
        ),
    )  # fmt: skip
    add_robot_options(p)
    p.add_argument("--workers", type=int, default=3)
    p.add_argument(
        "--batches",
        help=f"batch sizes to measure (default {','.join(map(str, BATCHES))}; with --peers"
        f" {','.join(map(str, PEER_BATCHES))})",
    )
    p.add_argument("--seconds", type=float, default=2.0, help="time per measurement (about)")
    p.add_argument("--window", type=int, default=8, help="batches in flight for ticks/s")
    p.add_argument(
        "--placement", default=",".join(PLACEMENTS), metavar="P[,P...]",
        help="placement policies to measure side by side; the top-level figures are the "
        "best one's (default balanced,replicas,auto)",
    )  # fmt: skip
    p.add_argument(
        "--peers", default="", metavar="ENGINES",
        help=f"also run the schema on {','.join(PEERS)} (pip install zendyn[peers]), inside "
        "a loopback-only network namespace",
    )  # fmt: skip
    p.add_argument(
        "--profile", type=Path, metavar="FILE",
        help="the model's calibration for the predicted figures (default: `zendyn calibrate`'s)",
    )  # fmt: skip
    p.add_argument(
        "--telemetry-pairs", type=int, default=TELEMETRY_PAIRS, metavar="N",
        help=f"runs with telemetry and as many without, alternated, for its cost at each"
        f" batch (default {TELEMETRY_PAIRS})",
    )  # fmt: skip
    p.add_argument(
        "--repeats", type=int, default=1, metavar="N",
        help="measure each placement at each batch N times, in rounds, and keep the run of"
        " the median ratio (a busy machine's figures scatter by a fifth; default 1)",
    )  # fmt: skip
    p.add_argument("--json", help="write the results as JSON to FILE, or - for stdout")

    def run(args: argparse.Namespace) -> int:
        peers = tuple(e for e in args.peers.split(",") if e)
        batches = (
            tuple(int(b) for b in args.batches.split(","))
            if args.batches
            else (PEER_BATCHES if peers else BATCHES)
        )
        check_engines(list(peers))
        top = max(PEER_BATCHES)
        if peers and (1 not in batches or max(batches) > top):
            msg = f"--batches {args.batches}: with --peers, batch 1 and none above {top}"
            raise ZendynError(msg)
        schema = schema_from_args(args)
        placements = tuple(p for p in args.placement.split(",") if p) or PLACEMENTS
        for policy in placements:  # a wrong name fails now, not after minutes of measuring
            if policy != "auto":
                place(schema, ["w0"], policy)
        for option, value in (("--telemetry-pairs", args.telemetry_pairs),
                              ("--repeats", args.repeats)):  # fmt: skip
            if value < 1:
                msg = f"{option} {value}: at least 1"
                raise ZendynError(msg)
        profile = load_profile(args.profile, say=lambda m: print(m, file=sys.stderr))
        result = bench(
            schema,
            args.workers,
            batches,
            args.seconds,
            peers,
            args.window,
            placements,
            profile,
            args.telemetry_pairs,
            args.repeats,
        )
        text = table(result) + ("\n" + peers_table(result) if peers else "")
        emit(result, args.json, text)
        if result["max_abs_diff_reference"] > ACCURACY:
            msg = (
                f"runtime results differ from the reference by"
                f" {result['max_abs_diff_reference']:.1e} (more than {ACCURACY:g})"
            )
            raise ZendynError(msg)
        if peers and not result["peers_equal_reference"]:
            worst = result["peers_max_abs_diff_reference"]
            msg = f"peer results differ from the reference by {worst:.1e} (scaled): unequal work"
            raise ZendynError(msg)
        return 0

    p.set_defaults(func=run)
