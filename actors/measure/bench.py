"""`zendyn bench`: the actor runtime beside its baselines, measured in one run.

- the reference evaluator (one process, the same kernels) at each batch size, before and
  after each placement's run there (the ratio divides by the mean of the two);
- the actor runtime on N local workers at each batch size, and its single-tick latency
  (window 1, batch 1), also with the workers as threads of the driver's process
  (`RunOptions.in_process`);
- raw Zenoh (zendyn.actors.measure.raw_zenoh): the message-rate ceiling of this machine,
  and a batch-1 frame's round trip through another process, one at a time and a window
  of them in flight, with each side's CPU per round trip: the floors under the runtime's
  `cpu_us_per_batch`;
- Pinocchio per tick, computing what zendyn computes (rnea, crba, computeCoriolisMatrix,
  computeGeneralizedGravity), and rnea alone.

Every runtime result is checked against the reference evaluator (`max_abs_diff_reference`;
above 1e-9 the command writes its output and exits 2).
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from zendyn.schema import Evaluator, Schema
from zendyn.schema.analysis.crosscheck import pinocchio_ticks

from ..core.model import Profile, RunConfig, load_profile, prediction
from ..data.shared_memory import can_lock
from ..data.trajectory import make_trajectory
from ..data.wire import encode
from ..peers import measure_peers
from ..peers.compare import compare
from ..shells.cpu import cpu_us, thread_times
from ..shells.run import Run, RunOptions
from . import raw_zenoh
from .report import accuracy, percentiles, summarize

__all__ = [
    "BATCHES", "MODEL_TOLERANCE", "PEER_BATCHES", "PLACEMENTS", "TELEMETRY_PAIRS",
    "WARM_UP_BATCHES", "bench", "model_accuracy",
]  # fmt: skip

# up to 4096: at 1024 a batch's messages (442 KB of UR5 sources in, its Q_D out) still cost
# the runtime a fifth to a third of its throughput; the peers (--peers) stop at 1024
BATCHES = (1, 16, 64, 256, 1024, 4096)
PEER_BATCHES = tuple(b for b in BATCHES if b <= 1024)
# node parallelism, data parallelism over batches, and the cost model's choice at each batch
PLACEMENTS = ("balanced", "replicas", "auto")
ACCURACY = 1e-9  # the most a runtime result may differ from the reference
# single-batch latency leaves out a run's first batches, as the peers' leaves out theirs:
# each link's first messages wait for Zenoh's buffers (10-30 ms at batch 256-1024 here)
WARM_UP_BATCHES = 5
# runs with telemetry and without, each, at every batch measured: a single pair's
# difference was the machine's noise more than telemetry's (-11% and +17% an hour apart)
TELEMETRY_PAIRS = 3
# how far a prediction may be from its measurement and still count as right (issue's ±25%)
MODEL_TOLERANCE = 0.25


def _timed(call: Callable[[], object], batch: int, seconds: float) -> dict[str, Any]:
    """Ticks/s and per-call latency of `call` (one batch) repeated for about `seconds`."""
    call()
    durations: list[float] = []
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds or len(durations) < 3:
        started = time.perf_counter()
        call()
        durations.append(time.perf_counter() - started)
    return {"ticks_per_s": batch * len(durations) / sum(durations),
            "latency_ms": percentiles(durations)}  # fmt: skip


def _reference(schema: Schema, batch: int, seconds: float) -> dict[str, Any]:
    ev = Evaluator(schema)
    q = make_trajectory(schema.robot, "random", batch).slice(0, batch)
    return _timed(lambda: ev(*q), batch, seconds)


def _pinocchio(
    schema: Schema, batch: int, seconds: float, rnea_only: bool = False
) -> dict[str, Any]:
    """Pinocchio on a batch of states, tick by tick: every output zendyn has, or rnea."""
    q, dq, ddq, _ = make_trajectory(schema.robot, "random", batch).slice(0, batch)
    return _timed(pinocchio_ticks(schema, q, dq, ddq, rnea_only), batch, seconds)


def _runtime(
    schema: Schema, workers: int, batch: int, window: int, ticks: int, telemetry: bool = True,
    placement: str = "balanced", profile: Profile | None = None, warm_up: int = 0,
    in_process: bool = False, read_spans: bool = False,
) -> dict[str, Any]:  # fmt: skip
    """One run of `ticks` on local workers: ticks/s, latency (of the batches after the first
    `warm_up`), CPU per batch, accuracy; `profile`: the model's calibration a run of
    placement `auto` places by; `in_process`: the workers as threads of this process (their
    CPU is then this process's, counted once per worker); `read_spans`: something reads the
    workers' spans, as a dashboard does (a worker sends them only then), and
    `telemetry_messages` counts them."""
    traj = make_trajectory(schema.robot, "sinusoid", ticks).computed()  # as the reference's
    options = RunOptions(
        workers=workers,
        batch=batch,
        window=window,
        telemetry=telemetry,
        placement=placement,
        in_process=in_process,
    )
    run = Run(schema, options)
    run.policy.profile = profile  # None: the one `zendyn calibrate` wrote, or the shipped one
    spans = [0]
    with run:
        assert run.session is not None
        reader = run.session.declare_subscriber(
            run.keys.telemetry(), lambda _: spans.__setitem__(0, spans[0] + 1)
        ) if read_spans else None  # fmt: skip
        workers_before, driver_before = run.collect_stats(), thread_times()
        for _ in run.stream(traj):
            pass
        driver_after = thread_times()
        run.collect_stats()
        if reader is not None:
            reader.undeclare()
    checked = accuracy(run, traj, pinocchio_ticks=0)  # every tick against the reference
    s = summarize(run, traj, checked)
    batches = -(-ticks // batch)
    return {
        "ticks_per_s": s["throughput_ticks_per_s"],
        "msgs_per_s": s["messages"] / s["seconds"],
        "latency_ms": percentiles([seconds for _, _, seconds in run.latencies[warm_up:]]),
        "max_abs_diff_reference": checked["max_abs_diff_reference"],
        "telemetry_messages": spans[0],
        "policy": run.chosen["policy"] if run.chosen else placement,  # `auto`'s: its choice
        "cpu_us_per_batch": cpu_per_batch(
            driver_before, driver_after, workers_before, run.worker_stats, batches
        ),
    }


def _telemetry(
    schema: Schema, workers: int, batch: int, window: int, ticks: int, placement: str,
    profile: Profile, pairs: int,
) -> dict[str, Any]:  # fmt: skip
    """What telemetry costs at `batch`: `pairs` runs with it (its spans read, as by a
    dashboard) and as many without, in the order with, without, without, with, ... (a drift
    of the machine's load within the measurement falls on both alike); the ticks/s are each
    side's median, `pairs` each pair's cost, `messages` the span messages read in the runs
    with it, `runs` the runs themselves (for their accuracy)."""
    runs: dict[bool, list[dict[str, Any]]] = {True: [], False: []}
    for pair in range(pairs):
        for on in (True, False) if pair % 2 == 0 else (False, True):
            runs[on].append(_runtime(schema, workers, batch, window, ticks, on, placement,
                                     profile, read_spans=on))  # fmt: skip
    with_, without = ([r["ticks_per_s"] for r in runs[on]] for on in (True, False))
    return {
        "batch": batch,
        "ticks_per_s_with": statistics.median(with_),
        "ticks_per_s_without": statistics.median(without),
        "overhead": 1.0 - statistics.median(with_) / statistics.median(without),
        "pairs": [round(1.0 - w / wo, 4) for w, wo in zip(with_, without, strict=True)],
        "messages": sum(r["telemetry_messages"] for r in runs[True]),
        "runs": [*runs[True], *runs[False]],
    }


def _us(seconds: float, batches: int) -> float:
    return round(1e6 * seconds / batches, 1)


def cpu_per_batch(
    driver_before: dict[str, float], driver_after: dict[str, float],
    workers_before: list[dict[str, Any]], workers_after: list[dict[str, Any]], batches: int,
) -> dict[str, Any]:  # fmt: skip
    """Each process's CPU per batch over a stream of `batches`, by thread
    (zendyn.actors.shells.cpu): Zenoh's own threads (`zenoh`), and the runtime's Python work
    (`rest`: the main thread and the threads Zenoh's callbacks run in, of which `callbacks`
    is the latter's part); for a worker, less its kernels (`kernels`, their CPU), per batch
    it computed (a lane computes only its share)."""
    driver = cpu_us(driver_before, driver_after, batches)
    out: dict[str, Any] = {
        "driver": {"rest": round(driver.pop("main", 0.0) + driver.get("callbacks", 0.0), 1),
                   **driver},
        "workers": {},
    }  # fmt: skip
    before = {w["id"]: w for w in workers_before}
    for w in workers_after:
        was = before.get(w["id"], {"cpu_threads": {}, "kernel_cpu_s": 0.0, "batches": 0})
        cpu = {k: v - was["cpu_threads"].get(k, 0.0) for k, v in w["cpu_threads"].items()}
        own = max(1, w["batches"] - was["batches"])
        kernels = w["kernel_cpu_s"] - was["kernel_cpu_s"]
        out["workers"][w["id"]] = {
            "batches": own, "kernels": _us(kernels, own),
            "rest": _us(cpu.get("main", 0.0) + cpu.get("callbacks", 0.0) - kernels, own),
            "zenoh": _us(cpu.get("zenoh", 0.0), own),
            "callbacks": _us(cpu.get("callbacks", 0.0), own), "total": _us(sum(cpu.values()), own),
        }  # fmt: skip
    return out


def _median_try(tries: list[dict[str, Any]]) -> dict[str, Any]:
    """The row of a placement at a batch measured in several rounds: the try of the median
    ratio (the lower of the two middle ones for an even count), whole, so that its figures
    are of one run, with every try's ratio beside it (`ratios`). A round robin over the
    placements, one round after another, lets a drift of the machine's load fall on all."""
    ranked = sorted(tries, key=lambda t: t["ratio_vs_reference"])
    return ranked[(len(ranked) - 1) // 2] | {
        "ratios": [round(t["ratio_vs_reference"], 4) for t in tries],
        "max_abs_diff_reference": max(t["max_abs_diff_reference"] for t in tries),
    }


def model_accuracy(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """How well the cost model predicted the measured rows: how many it predicted within
    MODEL_TOLERANCE of their ticks/s, and the range of prediction over measurement."""
    over = [r["predicted_ticks_per_s"] / r["zendyn_ticks_per_s"] for r in rows]
    return {
        "rows": len(rows),
        "within": sum(abs(o - 1.0) <= MODEL_TOLERANCE for o in over),
        "tolerance": MODEL_TOLERANCE,
        "predicted_over_measured": [round(min(over), 3), round(max(over), 3)] if over else [],
    }


def _ticks(batch: int, reference_ticks_per_s: float, seconds: float) -> int:
    """Ticks for one runtime measurement: about `seconds / 2` of work at the reference's
    rate (a fixed count made runs at middle batches last 0.1 s, mostly start-up), and 24
    batches at least."""
    return max(batch * 24, int(reference_ticks_per_s * seconds / 2))


def bench(
    schema: Schema,
    workers: int = 3,
    batches: tuple[int, ...] = BATCHES,
    seconds: float = 2.0,
    peers: tuple[str, ...] = (),
    window: int = 8,
    placements: tuple[str, ...] = PLACEMENTS,
    profile: Profile | None = None,
    telemetry_pairs: int = TELEMETRY_PAIRS,
    repeats: int = 1,
) -> dict[str, Any]:
    """Every figure of the benchmark, measured now, side by side. Each placement is
    measured batch by batch between two measurements of the reference, whose mean is its
    figure there (a shared machine's load drifts within seconds; `placements`), `repeats`
    times in rounds (`_median_try`); the top-level zendyn figures are those of the
    placement with the best ratio (named in `placement`).
    With `peers`, the same schema on those engines too (see `zendyn.actors.peers`). Each
    row has the model's prediction beside the measurement (`profile`: its calibration;
    `model`: how many rows it predicts within MODEL_TOLERANCE).
    Telemetry's cost is measured over `telemetry_pairs` (see `_telemetry`)."""
    costs = profile or load_profile(None, say=None)
    entries = []
    per: dict[str, list[dict[str, Any]]] = {p: [] for p in placements}
    for batch in batches:
        ref = before = _reference(schema, batch, seconds / 4)
        ticks = _ticks(batch, ref["ticks_per_s"], seconds)
        tries: dict[str, list[dict[str, Any]]] = {p: [] for p in placements}
        for round_ in range(repeats):  # every other round the other way round
            for p in placements if round_ % 2 == 0 else placements[::-1]:
                ours = _runtime(schema, workers, batch, window, ticks, placement=p, profile=costs)
                after = _reference(schema, batch, seconds / 4)
                reference = (before["ticks_per_s"] + after["ticks_per_s"]) / 2
                before = after
                tries[p].append(
                    {
                        "batch": batch,
                        "reference_ticks_per_s": reference,
                        "zendyn_ticks_per_s": ours["ticks_per_s"],
                        "ratio_vs_reference": ours["ticks_per_s"] / reference,
                        "zendyn_msgs_per_s": ours["msgs_per_s"],
                        "max_abs_diff_reference": ours["max_abs_diff_reference"],
                        "cpu_us_per_batch": ours["cpu_us_per_batch"],
                        "policy": ours["policy"],
                    }
                )
        for p in placements:
            per[p].append(
                _median_try(tries[p])
                | {
                    "predicted_ticks_per_s": prediction(
                        schema, RunConfig(p, workers, batch, window), costs
                    )["ticks_per_s"],
                }
            )
        if peers:
            entries += [
                {"engine": "reference", "batch": batch, **ref},
                {"engine": "pinocchio", "batch": batch, **_pinocchio(schema, batch, seconds / 2)},
            ]  # fmt: skip
    compared = []
    single = {
        p: _runtime(schema, workers, 1, 1, 300 + WARM_UP_BATCHES, placement=p, profile=costs,
                    warm_up=WARM_UP_BATCHES)
        for p in placements
    }  # fmt: skip
    for p in placements:
        top = max(per[p], key=lambda r: r["ratio_vs_reference"])
        compared.append(
            {
                "placement": p,
                "best_batch": top["batch"],
                "ratio_vs_reference": top["ratio_vs_reference"],
                "latency_ms": single[p]["latency_ms"],
                "predicted_latency_ms": prediction(schema, RunConfig(p, workers, 1, 1), costs)[
                    "latency_ms"
                ],
                "by_batch": per[p],
            }
        )
    lead = max(compared, key=lambda c: c["ratio_vs_reference"])
    rows = lead["by_batch"]
    best = max(rows, key=lambda r: r["ratio_vs_reference"])
    b, first = best["batch"], lead["placement"]
    telemetry = {  # at every batch, in the lead placement
        row["batch"]: _telemetry(
            schema, workers, row["batch"], window,
            _ticks(row["batch"], row["reference_ticks_per_s"], seconds), first, costs,
            telemetry_pairs,
        )
        for row in rows
    }  # fmt: skip
    telemetry_runs = [r for t in telemetry.values() for r in t.pop("runs")]
    hosted = _runtime(schema, workers, 1, 1, 300 + WARM_UP_BATCHES, placement=first,
                      profile=costs, warm_up=WARM_UP_BATCHES, in_process=True)  # fmt: skip
    every_run = [*(r for p in per.values() for r in p), *single.values(), *telemetry_runs,
                 hosted]  # fmt: skip
    full = _pinocchio(schema, b, seconds / 2)["ticks_per_s"]
    result = {
        "robot": schema.robot.name,
        "workers": workers,
        "machine": {
            "cpus": os.cpu_count(),
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(),
            "shared_memory": can_lock(),  # large frames to workers through it (runtime.md)
        },
        "placement": first,
        "best_batch": best["batch"],
        "window": window,
        "reference_ticks_per_s": best["reference_ticks_per_s"],
        "zendyn_ticks_per_s": best["zendyn_ticks_per_s"],
        "ratio_vs_reference": best["ratio_vs_reference"],
        "zendyn_msgs_per_s": best["zendyn_msgs_per_s"],
        "latency_ms": lead["latency_ms"],
        "latency_in_process_ms": hosted["latency_ms"],
        "zenoh_msgs_per_s": raw_zenoh.message_rate(seconds / 2),
        "zenoh_round_trips": raw_zenoh.round_trips(
            (1, window),
            len(encode("r" * 12, 0, np.zeros((1, 3 * schema.n)))),  # batch 1's q, dq, ddq
            max(0.25, seconds / 4),
        ),
        "pinocchio_ticks_per_s": full,
        "pinocchio_rnea_ticks_per_s": _pinocchio(schema, b, seconds / 2, True)["ticks_per_s"],
        "reference_vs_pinocchio": best["reference_ticks_per_s"] / full,
        "max_abs_diff_reference": max(r["max_abs_diff_reference"] for r in every_run),
        "telemetry": {"batch": b, **telemetry[b], "by_batch": list(telemetry.values())},
        "by_batch": rows,
        "placements": compared,
        "repeats": repeats,
        "model": model_accuracy([r for p in per.values() for r in p]),
    }
    if peers:  # zendyn at each batch in its fastest placement there, latency at window 1
        for at, batch in enumerate(batches):
            p = max(placements, key=lambda p: per[p][at]["zendyn_ticks_per_s"])
            ticks = batch * (30 + WARM_UP_BATCHES)
            one = single[p] if batch == 1 else _runtime(
                schema, workers, batch, 1, ticks, placement=p, profile=costs,
                warm_up=WARM_UP_BATCHES,
            )  # fmt: skip
            entries.append(
                {"engine": "zendyn", "placement": p, "batch": batch, "window": window,
                 "ticks_per_s": per[p][at]["zendyn_ticks_per_s"],
                 "latency_ms": one["latency_ms"]}
            )  # fmt: skip
        measured = measure_peers(schema, list(peers), workers, batches, window, seconds)
        by_placement = {p: {b: per[p][at]["zendyn_ticks_per_s"] for at, b in enumerate(batches)}
                        for p in placements}  # fmt: skip
        result |= compare(entries, measured, by_placement)
    return result
