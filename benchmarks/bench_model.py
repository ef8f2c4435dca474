"""The cost model against measured runs, side by side in one run: for each placement and
batch, the predicted and measured throughput (window 8) and single-tick latency (window 1,
one batch alone), their ratios, and `auto` against the best fixed placement.

    python benchmarks/bench_model.py [--robot ur5] [--workers 3] [--batches 1,16,256,4096]
        [--profile FILE] [--json FILE]

Targets (issues "Placement that pays" and "A lean data plane"): after a fresh `zendyn
calibrate`, predicted within ±25% of measured for balanced, level, replicas and lanes:2 at
every batch `zendyn calibrate` covers (1 to 4096); `auto` within 10% of the best fixed
placement at every batch. Not a test: the machine is shared, so compare within one run.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from zendyn.actors.core.model import RunConfig, load_profile, prediction
from zendyn.actors.measure.analyze import measure_one
from zendyn.schema import build_schema, load_robot

FIXED = ("balanced", "level", "replicas", "lanes:2")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="ur5")
    parser.add_argument("--workers", type=int, default=3)
    parser.add_argument("--batches", default="1,16,256,4096")
    parser.add_argument("--window", type=int, default=8)
    parser.add_argument("--profile", type=Path)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    schema = build_schema(load_robot(args.robot))
    profile = load_profile(args.profile, say=lambda m: print(m, file=sys.stderr))
    rows = []
    print(f"{'placement':>10} {'batch':>5} {'pred t/s':>9} {'meas t/s':>9} {'ratio':>6}"
          f" {'pred ms':>8} {'meas ms':>8} {'ratio':>6}  bottleneck")  # fmt: skip
    for batch in map(int, args.batches.split(",")):
        for policy in (*FIXED, "auto"):
            config = RunConfig(policy, args.workers, batch, args.window)
            pred = prediction(schema, config, profile)
            latency = prediction(schema, RunConfig(policy, args.workers, batch, 1), profile)
            meas = measure_one(schema, config, profile=args.profile)
            row = {
                "placement": policy, "chosen": pred["policy"], "batch": batch,
                "predicted_ticks_per_s": pred["ticks_per_s"], "ticks_per_s": meas["ticks_per_s"],
                "predicted_latency_ms": latency["latency_ms"], "latency_ms": meas["latency_ms"],
                "bottleneck": pred["bottleneck"],
            }  # fmt: skip
            rows.append(row)
            ratio = row["predicted_ticks_per_s"] / row["ticks_per_s"]
            lat = row["predicted_latency_ms"] / row["latency_ms"]
            print(f"{policy:>10} {batch:>5} {row['predicted_ticks_per_s']:>9.0f}"
                  f" {row['ticks_per_s']:>9.0f} {ratio:>6.2f} {row['predicted_latency_ms']:>8.2f}"
                  f" {row['latency_ms']:>8.2f} {lat:>6.2f}  {row['bottleneck']}"
                  + (f" (auto: {pred['policy']})" if policy == "auto" else ""),
                  flush=True)  # fmt: skip
    fixed = [r for r in rows if r["placement"] != "auto"]
    within = [0.75 <= r["predicted_ticks_per_s"] / r["ticks_per_s"] <= 1.25 for r in fixed]
    lat_within = [0.75 <= r["predicted_latency_ms"] / r["latency_ms"] <= 1.25 for r in fixed]
    print(
        f"throughput within ±25%: {sum(within)}/{len(within)};"
        f" latency within ±25%: {sum(lat_within)}/{len(lat_within)}"
    )
    for batch in sorted({r["batch"] for r in rows}):
        best = max((r for r in fixed if r["batch"] == batch), key=lambda r: r["ticks_per_s"])
        auto = next(r for r in rows if r["batch"] == batch and r["placement"] == "auto")
        print(
            f"batch {batch}: auto ({auto['chosen']}) {auto['ticks_per_s']:.0f} ticks/s,"
            f" best fixed {best['placement']} {best['ticks_per_s']:.0f}:"
            f" {auto['ticks_per_s'] / best['ticks_per_s']:.2f}"
        )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
