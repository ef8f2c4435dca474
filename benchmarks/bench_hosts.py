"""UR5 over 1, 2 and 3 namespace hosts with the same 3 workers, measured side by side.

    sudo python benchmarks/bench_hosts.py [--rounds 2] [--ticks 3000] [--json FILE]

Each layout is a fresh namespace lab (zendyn.deploy.netns): a router host, a driver host
and the worker hosts, every link a veth pair on one bridge. Layouts are measured in
turn, `--rounds` times, so a change in the machine's load hits all of them alike.
Throughput: batch 16, window 8 (the defaults). Latency: batch 1, window 1 (one tick in
flight: source publish to sink, through the router's host and the worker hosts).
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from zendyn.deploy.labrun import lab_hosts, run_across
from zendyn.deploy.netns import Lab

LAYOUTS = {1: {"h1": 3}, 2: {"h1": 2, "h2": 1}, 3: {"h1": 1, "h2": 1, "h3": 1}}


def measure(layout: dict[str, int], args: list[str], tag: str) -> dict:
    with Lab(lab_hosts(layout)) as lab:
        return run_across(lab, tag, layout, ["--robot", "ur5", *args])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--ticks", type=int, default=3000)
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args()
    rows: dict[int, dict[str, list[float]]] = {h: {} for h in LAYOUTS}
    for r in range(args.rounds):
        for hosts, layout in LAYOUTS.items():
            thr = measure(layout, ["--ticks", str(args.ticks)], f"t{r}h{hosts}")
            lat = measure(
                layout, ["--ticks", "500", "--batch", "1", "--window", "1"], f"l{r}h{hosts}"
            )
            assert thr["max_abs_diff_pinocchio"] <= 1e-9 and lat["max_abs_diff_pinocchio"] <= 1e-9
            row = rows[hosts]
            row.setdefault("ticks_per_s", []).append(thr["throughput_ticks_per_s"])
            row.setdefault("p50_ms", []).append(lat["latency_ms"]["p50"])
            row.setdefault("p99_ms", []).append(lat["latency_ms"]["p99"])
    result = {
        "robot": "ur5", "workers": 3, "rounds": args.rounds,
        "layouts": [
            {"hosts": h, "workers_per_host": list(LAYOUTS[h].values()),
             **{k: statistics.median(v) for k, v in row.items()}, "samples": row}
            for h, row in rows.items()
        ],
    }  # fmt: skip
    print("hosts  workers/host  ticks/s (b16 w8)  p50 ms (b1 w1)  p99 ms")
    for lay in result["layouts"]:
        per_host = "+".join(map(str, lay["workers_per_host"]))
        print(f"{lay['hosts']:>5}  {per_host:>12}  {lay['ticks_per_s']:>16.0f}"
              f"  {lay['p50_ms']:>14.2f}  {lay['p99_ms']:>6.2f}")  # fmt: skip
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
