"""UR5 over 1, 2 and 3 namespace hosts with the same 3 workers, measured side by side,
each beside the cost model's prediction (zendyn.actors.core.model).

    sudo python benchmarks/bench_hosts.py [--rounds 2] [--ticks 30000]
        [--placements auto,balanced] [--json FILE]

Each layout is a fresh namespace lab (zendyn.deploy.lab.netns): a router host, a driver host
and the worker hosts, every link a veth pair on one bridge. Layouts are measured in
turn, `--rounds` times, so a change in the machine's load hits all of them alike.
Throughput: batch 16, window 8 (the defaults). Latency: batch 1, window 1 (one tick in
flight: source publish to sink, through the router's host and the worker hosts).

The model's profile: this machine's calibration (`zendyn calibrate`'s, in this process),
with the hop between hosts fitted, as `zendyn calibrate --hosts` does, to one-worker runs
from the driver's host to a worker host of the lab. `auto` runs choose their placement
from the same profile (`--profile`), and the prediction is of that choice; `balanced`
has links between the workers, which cross hosts in the 2- and 3-host layouts.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
from pathlib import Path

import msgspec
from zendyn.actors.core.model import Prediction, Profile, predict
from zendyn.actors.core.placement import place
from zendyn.actors.measure.calibrate import HOST_BATCHES, End, calibrate, host_hops
from zendyn.deploy.lab.labrun import lab_hosts, run_across, worker_hosts
from zendyn.deploy.lab.netns import Lab
from zendyn.schema import build_schema, load_robot

LAYOUTS = {1: {"h1": 3}, 2: {"h1": 2, "h2": 1}, 3: {"h1": 1, "h2": 1, "h3": 1}}
UR5 = build_schema(load_robot("ur5"))


def measure(layout: dict[str, int], args: list[str], tag: str) -> dict:
    with Lab(lab_hosts(layout)) as lab:
        return run_across(lab, tag, layout, ["--robot", "ur5", *args])


def lab_profile() -> Profile:
    """This machine's calibration, with the hop between hosts from the lab's driver host
    to a one-worker host."""
    profile = calibrate(UR5, say=lambda _: None)
    ends = []
    for batch in HOST_BATCHES:
        ticks = batch * (400 if batch == 1 else 100)
        s = measure({"h1": 1}, ["--ticks", str(ticks), "--batch", str(batch), "--window", "1",
                                "--placement", "balanced"], f"c{batch}")  # fmt: skip
        ends.append(End(batch, place(UR5, ["h1-w0"]), s["latency_ms"]["p50"] / 1e3))
    return host_hops(UR5, profile, ends)


def predicted(
    layout: dict[str, int], policy: str, batch: int, window: int, profile: Profile
) -> Prediction:
    """The model's figures for `policy` over the layout's workers, on their hosts."""
    hosts = worker_hosts(layout)
    return predict(UR5, place(UR5, list(hosts), policy), batch, window, profile,
                   hosts | {"driver": "driver"})  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--ticks", type=int, default=30000)
    parser.add_argument("--placements", default="auto,balanced")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args()
    placements = args.placements.split(",")
    profile = lab_profile()
    folder = tempfile.TemporaryDirectory()
    path = Path(folder.name) / "profile.json"
    path.write_bytes(msgspec.json.encode(profile))
    rows: dict[tuple[int, str], dict[str, list]] = {(h, p): {} for h in LAYOUTS for p in placements}
    for r in range(args.rounds):
        for (hosts, placement), row in rows.items():
            layout = LAYOUTS[hosts]
            common = ["--profile", str(path), "--placement", placement]
            tag = f"{r}h{hosts}{placement[:3]}"
            thr = measure(layout, [*common, "--ticks", str(args.ticks)], f"t{tag}")
            lat = measure(layout, [*common, "--ticks", "500", "--batch", "1", "--window", "1"],
                          f"l{tag}")  # fmt: skip
            assert thr["max_abs_diff_pinocchio"] <= 1e-9 and lat["max_abs_diff_pinocchio"] <= 1e-9
            thr_policy = (thr.get("placement_chosen") or {}).get("policy", placement)
            lat_policy = (lat.get("placement_chosen") or {}).get("policy", placement)
            row.setdefault("ticks_per_s", []).append(thr["throughput_ticks_per_s"])
            row.setdefault("predicted_ticks_per_s", []).append(
                predicted(layout, thr_policy, 16, 8, profile).ticks_per_s
            )
            row.setdefault("p50_ms", []).append(lat["latency_ms"]["p50"])
            row.setdefault("predicted_p50_ms", []).append(
                predicted(layout, lat_policy, 1, 1, profile).latency_ms
            )
            row.setdefault("p99_ms", []).append(lat["latency_ms"]["p99"])
            row.setdefault("placements", []).append(f"{thr_policy}/{lat_policy}")
    medians = ("ticks_per_s", "predicted_ticks_per_s", "p50_ms", "predicted_p50_ms", "p99_ms")
    result = {
        "robot": "ur5", "workers": 3, "rounds": args.rounds,
        "host_hop_s": profile.host_hop_s, "host_hop_byte_s": profile.host_hop_byte_s,
        "layouts": [
            {"hosts": h, "workers_per_host": list(LAYOUTS[h].values()), "placement": p,
             **{k: statistics.median(row[k]) for k in medians}, "samples": row}
            for (h, p), row in rows.items()
        ],
    }  # fmt: skip
    across = f"{profile.host_hop_s * 1e6:.0f} us + {(profile.host_hop_byte_s or 0) * 1e9:.2f} ns/B"
    within = f"{profile.hop_s * 1e6:.0f} us + {profile.hop_byte_s * 1e9:.2f} ns/B"
    print(f"hop between hosts (fitted): {across}; within a host: {within}")
    print("hosts  workers/host  placement  ticks/s (b16 w8)  predicted  ratio  p50 ms (b1 w1)"
          "  predicted  ratio  p99 ms  chosen (b16/b1)")  # fmt: skip
    for lay in result["layouts"]:
        per_host = "+".join(map(str, lay["workers_per_host"]))
        thr_ratio = lay["predicted_ticks_per_s"] / lay["ticks_per_s"]
        lat_ratio = lay["predicted_p50_ms"] / lay["p50_ms"]
        chosen = ",".join(sorted(set(lay["samples"]["placements"])))
        print(f"{lay['hosts']:>5}  {per_host:>12}  {lay['placement']:>9}"
              f"  {lay['ticks_per_s']:>16.0f}"
              f"  {lay['predicted_ticks_per_s']:>9.0f}  {thr_ratio:>5.2f}"
              f"  {lay['p50_ms']:>14.2f}  {lay['predicted_p50_ms']:>9.2f}  {lat_ratio:>5.2f}"
              f"  {lay['p99_ms']:>6.2f}  {chosen}")  # fmt: skip
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    folder.cleanup()


if __name__ == "__main__":
    main()
