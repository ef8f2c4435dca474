"""Where spreading one tick over workers pays: node parallelism against one process.

    python benchmarks/bench_spread.py [--dofs 6,12,18,24] [--profile FILE] [--json FILE]

UR5 and random revolute chains of each size: the single-tick latency (batch 1, window 1)
and ticks/s at batch 256 (window 4) of `balanced` and `level` over 2 local workers, beside
1 worker and the reference evaluator in this process (its time per call), all in one run;
each measured speed-up (1 worker's figure over 2 workers') beside the cost model's (the
profile given, or the shipped one) and the paper's (T1/Tp of the schema's DAG list-scheduled
on 2 processors, zendyn.schema.analysis.parallelism), and the model's latency on 16 cores.
Every runtime result is checked against the reference (`max_abs_diff_reference`).
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import msgspec
from zendyn.actors.core.model import RunConfig, load_profile, prediction
from zendyn.actors.data.trajectory import make_trajectory
from zendyn.actors.measure.bench import WARM_UP_BATCHES, _runtime
from zendyn.schema import Evaluator, Schema, build_schema, load_robot
from zendyn.schema.analysis.parallelism import list_schedule, schema_dag
from zendyn.schema.model.chains import random_urdf, write_urdf

PLACEMENTS = ("balanced", "level")
BATCH = 256


def _reference(schema: Schema, batch: int, repeat: int) -> float:
    """Seconds per call of the reference evaluator on `batch` ticks (median)."""
    ev = Evaluator(schema)
    state = make_trajectory(schema.robot, "random", batch).slice(0, batch)
    ev(*state)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        ev(*state)
        times.append(time.perf_counter() - t0)
    return sorted(times)[len(times) // 2]


def _robot(label: str, schema: Schema, profile: Any, seconds: float) -> dict[str, Any]:
    """One robot's rows: the reference, 1 worker, and each placement on 2 workers."""
    one_tick = _reference(schema, 1, 50)
    per_batch = _reference(schema, BATCH, 5)
    ticks = max(BATCH * 4, int(seconds * BATCH / per_batch))
    latency_ticks = max(30, min(300, int(seconds / one_tick)))
    checked = []

    def measured(workers: int, placement: str) -> dict[str, Any]:
        single = _runtime(schema, workers, 1, 1, latency_ticks + WARM_UP_BATCHES,
                          placement=placement, warm_up=WARM_UP_BATCHES)  # fmt: skip
        loaded = _runtime(schema, workers, BATCH, 4, ticks, placement=placement)
        checked.extend((single, loaded))
        return {"latency_ms": single["latency_ms"], "ticks_per_s": loaded["ticks_per_s"]}

    def modelled(workers: int, placement: str, cores: int | None = None) -> dict[str, float]:
        costs = profile if cores is None else msgspec.structs.replace(profile, cores=cores)
        lat = prediction(schema, RunConfig(placement, workers, 1, 1), costs)["latency_ms"]
        tps = prediction(schema, RunConfig(placement, workers, BATCH, 4), costs)["ticks_per_s"]
        return {"latency_ms": lat, "ticks_per_s": tps}

    alone = measured(1, "balanced")
    model_alone = modelled(1, "balanced")
    paper = list_schedule(schema_dag(schema), 2)["speedup"]
    rows = []
    for placement in PLACEMENTS:
        two, model_two = measured(2, placement), modelled(2, placement)
        rows.append({
            "placement": placement, "workers": 2, **two,
            "latency_speedup": alone["latency_ms"]["p50"] / two["latency_ms"]["p50"],
            "throughput_speedup": two["ticks_per_s"] / alone["ticks_per_s"],
            "beats_one_process_at_batch_1": two["latency_ms"]["p50"] < 1e3 * one_tick,
            "model": model_two,
            "model_latency_speedup": model_alone["latency_ms"] / model_two["latency_ms"],
            "model_throughput_speedup": model_two["ticks_per_s"] / model_alone["ticks_per_s"],
            "model_16_cores_latency_ms": modelled(16, placement, cores=16)["latency_ms"],
            "paper_speedup": paper,
        })  # fmt: skip
    return {
        "robot": label, "n": schema.n,
        "reference": {"latency_ms": 1e3 * one_tick, "ticks_per_s": BATCH / per_batch},
        "one_worker": {**alone, "model": model_alone}, "two_workers": rows,
        "max_abs_diff_reference": max(r["max_abs_diff_reference"] for r in checked),
    }  # fmt: skip


def _print(result: dict[str, Any]) -> None:
    print(f"{'robot':<9}{'n':>3} {'placement':<9} {'ref ms':>7} {'1w ms':>7} {'2w ms':>7}"
          f" {'x lat':>6} {'model':>6} {'paper':>6} {'ref t/s':>8} {'1w t/s':>8} {'2w t/s':>8}"
          f" {'x thr':>6} {'model':>6} {'16c ms':>7}")  # fmt: skip
    for r in result["robots"]:
        for row in r["two_workers"]:
            ref, one = r["reference"], r["one_worker"]
            print(
                f"{r['robot']:<9}{r['n']:>3} {row['placement']:<9}"
                f" {ref['latency_ms']:>7.3f} {one['latency_ms']['p50']:>7.3f}"
                f" {row['latency_ms']['p50']:>7.3f} {row['latency_speedup']:>6.2f}"
                f" {row['model_latency_speedup']:>6.2f} {row['paper_speedup']:>6.2f}"
                f" {ref['ticks_per_s']:>8.0f} {one['ticks_per_s']:>8.0f}"
                f" {row['ticks_per_s']:>8.0f} {row['throughput_speedup']:>6.2f}"
                f" {row['model_throughput_speedup']:>6.2f} {row['model_16_cores_latency_ms']:>7.3f}"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dofs", default="6,12,18,24", help="chain sizes, comma-separated")
    parser.add_argument("--seconds", type=float, default=1.0, help="about this long a run")
    parser.add_argument("--profile", type=Path, default=None, help="the model's calibration")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    profile = load_profile(args.profile, say=None)
    folder = Path(tempfile.mkdtemp())
    robots = [("ur5", build_schema(load_robot("ur5")))]
    for n in (int(x) for x in args.dofs.split(",")):
        path = write_urdf(folder, f"chain{n}", random_urdf(n, seed=n, kinds=("revolute",)))
        robots.append((f"chain{n}", build_schema(load_robot(str(path)))))
    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    result = {
        "measured": started,
        "machine": {"processor": platform.processor() or platform.machine()},
        "robots": [_robot(label, schema, profile, args.seconds) for label, schema in robots],
    }
    _print(result)
    worst = max(r["max_abs_diff_reference"] for r in result["robots"])
    print(f"max_abs_diff_reference {worst:.1e}")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    if worst > 1e-9:
        raise SystemExit(2)


if __name__ == "__main__":
    main()
