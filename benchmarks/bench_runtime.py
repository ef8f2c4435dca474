"""The actor runtime beside the reference evaluator, raw Zenoh and Pinocchio, in one run.

    python benchmarks/bench_runtime.py [--robot ur5] [--workers 3] [--placement P,...]
        [--json FILE]

The same measurement as `zendyn bench` (zendyn.actors.measure.bench). Targets on a 2-core machine
for UR5 with 3 workers: ratio_vs_reference >= 1.0 at the best batch <= 1024, p50
single-tick latency <= 3 ms.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from zendyn.actors.cli.bench import table
from zendyn.actors.measure.bench import BATCHES, PLACEMENTS, bench
from zendyn.schema import build_schema, load_robot
from zendyn.schema.compute.allocator import keep_temporaries_in_heap


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="ur5")
    parser.add_argument("--workers", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--placement", default=",".join(PLACEMENTS), help="side by side")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args()
    keep_temporaries_in_heap()
    schema = build_schema(load_robot(args.robot))
    placements = tuple(args.placement.split(","))
    result = bench(schema, args.workers, BATCHES, args.seconds, placements=placements)
    print(table(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
