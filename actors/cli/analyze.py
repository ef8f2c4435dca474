"""`zendyn analyze`: the parallelism analysis and the model's prediction, as a table, JSON,
Rerun plots or an image."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from zendyn.actors.cli.schema import add_robot_options, schema_from_args
from zendyn.actors.cli.words import examples
from zendyn.actors.core.model import (
    RunConfig,
    load_profile,
)
from zendyn.actors.data.output import emit
from zendyn.actors.measure.analyze import PROCESSORS, analyze
from zendyn.schema import InputError


def _table(a: dict[str, Any]) -> str:
    lines = [
        f"zendyn analyze: {a['robot']} (n = {a['dof']})",
        f"  work T1 {a['work']:.0f} scalar operations per tick, span T∞ {a['span']:.0f},"
        f" parallelism T1/T∞ {a['parallelism']:.1f}",
        "  level  nodes   work   span",
        *(f"  {lv['level']:>5}  {lv['nodes']:>5}  {lv['work']:>5.0f}  {lv['span']:>5.0f}"
          for lv in a["levels"]),
        "  product       n     p     T1     Tp      Sp     Ep  from",
    ]  # fmt: skip
    for kind in ("matvec", "matmat"):
        for m in a[kind]:
            lines.append(f"  {kind:<10} {m['n']:>4}  {m['p']:>4}  {m['T1']:>5}  {m['Tp']:>5.2f}"
                         f"  {m['Sp']:>6.1f}  {m['Ep']:>5.2f}  {m['from']}")  # fmt: skip
    lines.append("  processors  makespan  speed-up  efficiency  slowest level (slowdown)")
    for e in a["schedule"]:
        worst = a["slowest_level"][e["processors"]]
        slow = e["level_slowdown"][worst]
        lines.append(f"  {e['processors']:>10}  {e['makespan']:>8.0f}  {e['speedup']:>8.2f}"
                     f"  {e['efficiency']:>10.2f}  {worst} ({slow:.1f}x)")  # fmt: skip
    if "prediction" in a:
        p = a["prediction"]
        lines.append(f"  predicted: {p['placement']} on {p['workers']} workers, batch {p['batch']},"
                     f" window {p['window']}: {p['ticks_per_s']:.0f} ticks/s, single-tick latency"
                     f" {p['latency_ms']:.2f} ms, bottleneck: {p['bottleneck']}")  # fmt: skip
        if "measured_run" in a:
            m = a["measured_run"]
            lines.append(
                f"  measured:  {m['ticks_per_s']:.0f} ticks/s, latency {m['latency_ms']:.2f} ms"
            )
    for r in a.get("measured", []):
        lines.append(f"  measured: {r['workers']} workers {r['ticks_per_s']:.0f} ticks/s, speed-up"
                     f" {r['speedup']:.2f} (predicted {r['predicted_speedup']:.2f})")  # fmt: skip
    return "\n".join(lines)


def _rerun(a: dict[str, Any], path: Path) -> None:
    """The figures as Rerun time series over `processors` and `level`."""
    import rerun as rr

    rec = rr.RecordingStream("zendyn-analyze")
    for e in a["schedule"]:
        rec.set_time("processors", sequence=e["processors"])
        rec.log("schedule/speedup", rr.Scalars(e["speedup"]))
        rec.log("schedule/efficiency", rr.Scalars(e["efficiency"]))
        for level, slow in e["level_slowdown"].items():
            rec.log(f"schedule/slowdown/{level}", rr.Scalars(slow))
    for r in a.get("measured", []):
        rec.set_time("processors", sequence=r["workers"])
        rec.log("schedule/measured_speedup", rr.Scalars(r["speedup"]))
    for lv in a["levels"]:
        rec.set_time("level", sequence=lv["level"])
        rec.log("levels/work", rr.Scalars(lv["work"]))
        rec.log("levels/nodes", rr.Scalars(lv["nodes"]))
    rec.save(str(path))
    rec.flush()


def _png(a: dict[str, Any], path: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        msg = "--png needs matplotlib: pip install 'zendyn[plots]'"
        raise InputError(msg) from None
    fig, (left, mid, right) = plt.subplots(1, 3, figsize=(15, 4.2))
    levels = [lv["level"] for lv in a["levels"]]
    left.bar(levels, [lv["work"] for lv in a["levels"]])
    left.set(
        title=f"{a['robot']}: work per emerged level", xlabel="level (depth)", ylabel="scalar ops"
    )
    ps = [e["processors"] for e in a["schedule"]]
    mid.plot(ps, [e["speedup"] for e in a["schedule"]], "o-", label="list schedule")
    mid.plot(ps, ps, ":", label="linear")
    if a.get("measured"):
        mid.plot([r["workers"] for r in a["measured"]], [r["speedup"] for r in a["measured"]],
                 "s-", label="measured runs")  # fmt: skip
    mid.set(title=f"speed-up (T1/T∞ = {a['parallelism']:.1f})", xlabel="processors",
            xscale="log", yscale="log")  # fmt: skip
    mid.legend()
    for level in a["schedule"][0]["level_slowdown"]:
        right.plot(
            ps, [e["level_slowdown"][level] for e in a["schedule"]], "o-", label=f"level {level}"
        )
    right.set(title="slowdown per paper level", xlabel="processors", xscale="log", yscale="log")
    right.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _command(args: argparse.Namespace) -> int:
    measure = args.measure or []
    if any(p < 1 for p in args.processors) or any(w < 1 for w in measure):
        msg = "--processors and --measure take counts >= 1"
        raise InputError(msg)
    if min(args.workers, args.batch, args.window) < 1:
        msg = "--workers, --batch and --window take counts >= 1"
        raise InputError(msg)
    config = RunConfig(args.placement, args.workers, args.batch, args.window)
    profile = load_profile(args.profile, say=lambda m: print(m, file=sys.stderr))
    schema = schema_from_args(args)
    result = analyze(
        schema, sorted(set(args.processors)), measure, config, profile,
        measure_config=args.measure == [], profile_path=args.profile,
    )  # fmt: skip
    if args.rerun_save:
        _rerun(result, args.rerun_save)
    if args.png:
        _png(result, args.png)
    emit(result, args.json, _table(result))
    return 0


def register(commands: argparse._SubParsersAction) -> None:
    """Add `analyze` to the CLI."""
    p = commands.add_parser(
        "analyze", help="parallelism: work, span, schedules, the paper's analysis, predictions",
        **examples(
            "zendyn analyze --robot ur5",
            "zendyn analyze --robot ur5 --processors 1 2 3 --measure 1 2 3 --png analysis.png",
            "zendyn analyze --robot ur5 --placement replicas --workers 3 --batch 256 --measure",
        ),
    )  # fmt: skip
    add_robot_options(p)
    p.add_argument("--processors", type=int, nargs="+", default=list(PROCESSORS), metavar="P")
    p.add_argument(
        "--measure", type=int, nargs="*", default=None, metavar="N",
        help="also time real runs with these worker counts (e.g. --measure 1 2 3); alone, the"
        " run of --placement/--workers/--batch/--window beside its prediction",
    )  # fmt: skip
    p.add_argument("--placement", default="balanced", help="the run to predict (default: balanced)")
    p.add_argument("--workers", type=int, default=3, help="its local workers (default: 3)")
    p.add_argument("--batch", type=int, default=16, help="its batch size (default: 16)")
    p.add_argument("--window", type=int, default=8, help="its batches in flight (default: 8)")
    p.add_argument(
        "--profile", type=Path, metavar="FILE",
        help="the calibration (default: `zendyn calibrate`'s in the user cache, else shipped)",
    )  # fmt: skip
    p.add_argument("--json", help="write the analysis as JSON to FILE, or - for stdout")
    p.add_argument("--rerun-save", type=Path, metavar="FILE.rrd", help="the plots, for Rerun")
    p.add_argument("--png", type=Path, metavar="FILE.png", help="the plots as an image")
    p.set_defaults(func=_command)
