"""Detection time, recovery time and throughput dip for each fault type, one run each.

    sudo python benchmarks/bench_recovery.py [--ticks 300000] [--json FILE]

Every run: UR5 on namespace hosts (zendyn.deploy.lab.netns), a router host, a driver host,
h1 with one worker and h2 with two, every session a client of the router, batch 16,
window 8. The fault comes 3 s into the stream:
- sigkill: SIGKILL of worker h2-w0;
- sigstop: SIGSTOP of h2-w0, SIGCONT 4 s later;
- router-restart: SIGKILL of the router, a new one 1 s later;
- router-failover: two meshed routers (router, router2), every session connecting to
  both; SIGKILL of `router`, which the clients dialled first, for good;
- link-cut: h2's link down for 3 s.
Detected and recovered after: the summary's first recovery of a worker gone (`lost`, or
`reconnected`: back through another router before its actors moved). Dip: the share of
the pre-fault throughput (median of the timeline's bins) not delivered in the 5 s after.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

from zendyn.deploy.lab.labrun import (
    driver_command,
    lab_hosts,
    mesh_commands,
    router_endpoint,
    start_router,
    start_routers,
    start_workers,
)
from zendyn.deploy.lab.netns import Lab

LAYOUT = {"h1": 1, "h2": 2}
STARTUP_S = 3.0  # workers start and the driver places them (about 2 s here)
FAULT_AT_S = 3.0


def _fault(name: str, lab: Lab, routers: dict[str, subprocess.Popen[str]], workers: dict) -> None:
    victim = workers["h2-w0"].pid
    if name == "sigkill":
        os.kill(victim, signal.SIGKILL)
    elif name == "sigstop":
        os.kill(victim, signal.SIGSTOP)
        time.sleep(4.0)
        os.kill(victim, signal.SIGCONT)
    elif name in ("router-restart", "router-failover"):
        routers["router"].kill()
        routers["router"].wait()
        if name == "router-restart":
            time.sleep(1.0)
            routers["router"] = start_router(lab, "router", mesh_commands(lab)["router"])
    elif name == "link-cut":
        lab.set_link("h2", up=False)
        time.sleep(3.0)
        lab.set_link("h2", up=True)


def measure(name: str, ticks: int, folder: Path) -> dict:
    out = folder / f"{name}.json"
    count = 2 if name == "router-failover" else 1
    with Lab(lab_hosts(LAYOUT, count)) as lab:
        routers = start_routers(lab, count)
        endpoints = [router_endpoint(lab, r) for r in routers]
        workers = start_workers(lab, name, LAYOUT, endpoints, mode="client")
        cmd = driver_command(lab, name, 3, endpoints, [
            "--ticks", str(ticks), "--batch", "16", "--json", str(out), "--quiet",
        ], mode="client")  # fmt: skip
        driver = subprocess.Popen(cmd, stderr=subprocess.DEVNULL)
        time.sleep(STARTUP_S + FAULT_AT_S)
        _fault(name, lab, routers, workers)
        if driver.wait(timeout=600) != 0:
            raise SystemExit(f"{name}: the run failed")
    s = json.loads(out.read_text())
    gone = [r for r in s["recoveries"] if r["event"] in ("lost", "reconnected")]
    if not gone:
        raise SystemExit(f"{name}: no worker was lost; did the run end before the fault? (--ticks)")
    bins, width = s["timeline"]["ticks_per_s"], s["timeline"]["bin_s"]
    at = gone[0]["at_s"] - (gone[0]["detected_after_ms"] or 0) / 1e3
    before = bins[1 : int(at / width)]
    baseline = statistics.median(before) if before else float("nan")
    # the 5 s after the fault, if the run lasted that long (a run that ended delivered nothing)
    lasted = at + 5.0 <= len(bins) * width
    window = bins[int(at / width) : int((at + 5.0) / width)] if lasted else []
    delivered = sum(window) * width
    return {
        "fault": name,
        "completed": s["completed"] == ticks,
        "max_abs_diff_pinocchio": s["max_abs_diff_pinocchio"],
        "detected_after_ms": gone[0]["detected_after_ms"],
        "recovered_after_ms": max((r["recovered_after_ms"] or 0) for r in gone),
        "workers_lost": sum(r["event"] == "lost" for r in gone),
        "workers_reconnected": sum(r["event"] == "reconnected" for r in gone),
        "actors_moved": max(r["actors_moved"] for r in gone),
        "ticks_replayed": s["ticks_replayed"],
        "baseline_ticks_per_s": baseline,
        "dip_pct": 100 * (1 - delivered / (baseline * 5.0)) if window else None,
        "seconds": s["seconds"],
    }


def _ms(value: float | None) -> str:
    return "-" if value is None else f"{value:.0f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=300000)  # a run outlasts its dip window
    faults = "sigkill,sigstop,router-restart,router-failover,link-cut"
    parser.add_argument("--faults", default=faults)
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        rows = [measure(f, args.ticks, Path(folder)) for f in args.faults.split(",")]
    print("fault            lost  back  moved  detected ms  recovered ms  dip % (5 s)  replayed"
          "  exact")  # fmt: skip
    for r in rows:
        exact = r["completed"] and r["max_abs_diff_pinocchio"] <= 1e-9
        print(f"{r['fault']:<16} {r['workers_lost']:>4}  {r['workers_reconnected']:>4}"
              f"  {r['actors_moved']:>5}  {_ms(r['detected_after_ms']):>11}"
              f"  {_ms(r['recovered_after_ms']):>12}  {_ms(r['dip_pct']):>11}"
              f"  {r['ticks_replayed']:>8}  {exact}")  # fmt: skip
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
