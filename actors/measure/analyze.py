"""`zendyn analyze`: the parallelism of a robot's schema, the paper's matrix-operation
analysis, list schedules on fewer processors, and (`--measure`) real runs beside them.

The figures come from zendyn.schema.analysis.parallelism; this module adds the measured runs and the
plots (Rerun `--rerun-save`, and a PNG with matplotlib, `pip install zendyn[plots]`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from zendyn.schema import Schema
from zendyn.schema.analysis.parallelism import (
    closed_form,
    dag_profile,
    graph_figures,
    list_schedule,
    matmat_graph,
    matvec_graph,
    schema_dag,
    slowdowns,
)

from ..core.model import Profile, RunConfig, prediction, reference_seconds_per_tick
from ..data.trajectory import make_trajectory
from ..shells.run import Run, RunOptions
from .report import percentiles

__all__ = ["analyze"]

PROCESSORS = (1, 2, 4, 8, 16, 32, 64)


def _matrix(kind: str, sizes: list[int]) -> list[dict[str, Any]]:
    graph = matvec_graph if kind == "matvec" else matmat_graph
    out = []
    for n in sizes:
        out.append({**graph_figures(graph(n), n), "from": "graph"})
        out.append({**closed_form(kind, n), "from": "formula"})
    return out


def measure(schema: Schema, workers: list[int], ticks: int = 4000) -> list[dict[str, Any]]:
    """Throughput of real runs with each worker count (local processes, batch 16)."""
    trajectory = make_trajectory(schema.robot, "sinusoid", ticks)
    rates = []
    for count in workers:
        with Run(schema, RunOptions(workers=count, batch=16, window=8)) as run:
            for _ in run.stream(trajectory):
                pass
        rates.append(ticks / run.stream_seconds)
    return [{"workers": w, "ticks_per_s": r, "speedup": r / rates[0]}
            for w, r in zip(workers, rates, strict=True)]  # fmt: skip


def measure_one(
    schema: Schema, config: RunConfig, ticks: int = 3000, profile: Path | None = None
) -> dict[str, Any]:
    """A real run of `config` (local workers): ticks/s at its window, and the single-tick
    latency p50 of one batch alone (a second run at window 1)."""
    # about a second or more: a short run measures mostly its first batches
    trajectory = make_trajectory(schema.robot, "sinusoid", max(ticks, config.batch * 1000))
    out: dict[str, Any] = {}
    for window, key in ((config.window, "ticks_per_s"), (1, "latency_ms")):
        options = RunOptions(
            workers=config.workers, batch=config.batch, window=window,
            placement=config.placement, profile=profile,
        )  # fmt: skip
        with Run(schema, options) as run:
            for _ in run.stream(trajectory):
                pass
        if key == "ticks_per_s":
            out[key] = trajectory.ticks / run.stream_seconds
        else:
            out[key] = percentiles([lat for _, _, lat in run.latencies])["p50"]
    return out


def analyze(
    schema: Schema, processors: list[int], measured: list[int], config: RunConfig | None = None,
    profile: Profile | None = None, measure_config: bool = False, profile_path: Path | None = None,
) -> dict[str, Any]:  # fmt: skip
    """The `zendyn analyze --json` object (a contract: keys are only ever added)."""
    dag = schema_dag(schema)
    figures = dag_profile(dag)
    schedule = [
        {k: v for k, v in list_schedule(dag, p).items() if k != "groups"} for p in processors
    ]
    slow = slowdowns(dag, processors)
    for entry, s in zip(schedule, slow, strict=True):
        entry["level_slowdown"] = s["slowdown"]
    worst = {
        e["processors"]: max(e["level_slowdown"], key=e["level_slowdown"].get) for e in schedule
    }
    sizes = sorted({4, schema.n})
    out: dict[str, Any] = {
        "robot": schema.robot.name, "dof": schema.n, **figures,
        "matvec": _matrix("matvec", sizes), "matmat": _matrix("matmat", sizes),
        "schedule": schedule, "slowest_level": worst,
    }  # fmt: skip
    if profile is not None and config is not None:
        out["prediction"] = prediction(schema, config, profile)
        out["communication"] = communication(schema, processors, config, profile)
        if measure_config:
            out["measured_run"] = measure_one(schema, config, profile=profile_path)
    if measured:
        runs = measure(schema, measured)
        for r in runs:
            r["predicted_speedup"] = list_schedule(dag, r["workers"])["speedup"]
        out["measured"] = runs
    return out


def communication(
    schema: Schema, processors: list[int], config: RunConfig, profile: Profile
) -> list[dict[str, Any]]:
    """The paper's Sp and Ep on p workers with the calibrated message costs: the model's
    throughput of `config`'s placement on p workers over one process's (the reference's
    kernels alone, at the same batch)."""
    alone = 1.0 / reference_seconds_per_tick(schema, config.batch, profile)
    rows = []
    for p in processors:
        if p > 64:
            continue
        c = RunConfig(config.placement, p, config.batch, config.window)
        ticks = prediction(schema, c, profile)["ticks_per_s"]
        rows.append(
            {"processors": p, "ticks_per_s": ticks, "Sp": ticks / alone, "Ep": ticks / alone / p}
        )
    return rows
