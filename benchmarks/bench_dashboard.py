"""Whether the dashboard keeps up with a run: how long it works on after the run ends.

    python benchmarks/bench_dashboard.py [--ticks 60000] [--batch 16] [--repeat 2] [--json FILE]

Per repeat: `zendyn run` of UR5 (`--placement balanced`, three local workers, listening on
loopback) and `zendyn dashboard` attached to it, saving its recording to a temporary file.
Reported: the run's seconds, its batches per second, the seconds the dashboard takes after
the run has ended (its backlog, and about a second of waiting for the last messages), and
the batches whose spans it recorded whole (a span message may be dropped under congestion;
the first batches may pass before it subscribes). A dashboard that keeps up finishes about
a second after the run.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from zendyn.actors.data.transport import loopback_endpoint

CLI = [sys.executable, "-m", "zendyn.actors.cli"]


def once(ticks: int, batch: int, run_id: str, folder: Path) -> dict[str, Any]:
    """One run beside its dashboard; their times."""
    endpoint = loopback_endpoint()
    started = time.monotonic()
    run = subprocess.Popen(
        [*CLI, "run", "--run", run_id, "--listen", endpoint, "--ticks", str(ticks), "--batch",
         str(batch), "--placement", "balanced", "--quiet", "--json", str(folder / "run.json")],
        stderr=subprocess.DEVNULL,
    )  # fmt: skip
    dash = subprocess.Popen(
        [*CLI, "dashboard", "--run", run_id, "--connect", endpoint, "--save",
         str(folder / "d.rrd"), "--no-robot"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        run_code = run.wait(timeout=600)
        run_ended = time.monotonic()
        out, _ = dash.communicate(timeout=600)
        dash_ended = time.monotonic()
    finally:
        for proc in (run, dash):
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    if run_code != 0 or dash.returncode != 0:
        msg = f"run exited {run_code}, dashboard {dash.returncode}: {out.strip()[-300:]}"
        raise SystemExit(msg)
    summary = json.loads((folder / "run.json").read_text())
    done = next(line for line in out.splitlines() if line.startswith("dashboard done"))
    return {
        "run_s": round(run_ended - started, 2),
        "batches_per_s": round(ticks / batch / summary["seconds"], 1),
        "dashboard_after_run_s": round(dash_ended - run_ended, 2),
        "batches_recorded": int(done.split(": ")[1].split()[0]),
        "batches": ticks // batch,
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ticks", type=int, default=60_000)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--repeat", type=int, default=2)
    p.add_argument("--json", help="write the results to FILE")
    args = p.parse_args()
    runs = []
    for k in range(args.repeat):
        with tempfile.TemporaryDirectory() as folder:
            runs.append(once(args.ticks, args.batch, f"dashbench{k}", Path(folder)))
        r = runs[-1]
        print(f"run {r['run_s']:.1f} s ({r['batches_per_s']:.0f} batches/s); the dashboard"
              f" {r['dashboard_after_run_s']:.1f} s after it, {r['batches_recorded']} of"
              f" {r['batches']} batches recorded whole", flush=True)  # fmt: skip
    result = {"ticks": args.ticks, "batch": args.batch, "machine": platform.node(), "runs": runs}
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
