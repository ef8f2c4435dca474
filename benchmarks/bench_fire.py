"""A worker's firing of a batch, group by group against all ready groups in one compiled
call, beside the reference evaluator: microseconds per batch, in one process.

    python benchmarks/bench_fire.py [--robot ur5] [--repeat R]

One worker hosting the whole schema (one lane), its source frame stored, then every group
fired: `Batches.fire` once per group (one Python call and one compiled call each, as
workers did before) or once for all (`kernels.run_groups`, the cycle counter timing each
group inside the call). The reference evaluator's call on the same batch is the floor.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from zendyn.actors.core.batches import Batches
from zendyn.actors.core.hosting import host
from zendyn.actors.core.placement import place
from zendyn.schema import Evaluator, build_schema, constant_values, load_robot
from zendyn.schema.compute.allocator import keep_temporaries_in_heap

BATCHES = (1, 16, 256, 1024)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="ur5")
    parser.add_argument("--repeat", type=int, default=40)
    args = parser.parse_args()
    keep_temporaries_in_heap()
    schema = build_schema(load_robot(args.robot))
    hosting = host(schema, place(schema, ["w0"], "balanced"), "w0")
    constants = constant_values(schema)
    batches = Batches(hosting, {i: constants[i] for i in hosting.constants}, 8, time.perf_counter)
    groups = tuple(g for g, grp in enumerate(hosting.plan.groups) if not grp.kind.constant)
    ((channel, segs),) = hosting.inputs.items()
    reference = Evaluator(schema)
    rng = np.random.default_rng(0)
    print(f"{args.robot}: {len(groups)} groups; microseconds per batch, median of {args.repeat}")
    print(f"{'batch':>6} {'one by one':>11} {'one call':>9} {'reference':>10}")
    for batch in BATCHES:
        frame = rng.uniform(-1, 1, (batch, sum(s.width for s in segs)))
        q = rng.uniform(-1, 1, (batch, schema.n))

        def fire(
            together: bool, first: int, batch: int = batch, frame: np.ndarray = frame
        ) -> float:
            batches.arrive(first, batch, channel, frame, 0.0)
            t0 = time.perf_counter()
            if together:
                batches.fire(first, groups)
            else:
                for g in groups:
                    batches.fire(first, (g,))
            took = time.perf_counter() - t0
            batches.drop(first)
            return took

        def ref(q: np.ndarray = q) -> float:
            t0 = time.perf_counter()
            reference(q, q, q)
            return time.perf_counter() - t0

        times: dict[str, list[float]] = {"each": [], "one": [], "ref": []}
        for rep in range(args.repeat):  # interleaved, so a busy moment hits all three
            times["each"].append(fire(False, 2 * rep * batch))
            times["one"].append(fire(True, (2 * rep + 1) * batch))
            times["ref"].append(ref())
        each, one, floor = (float(np.median(times[k])) * 1e6 for k in ("each", "one", "ref"))
        print(f"{batch:>6} {each:>11.1f} {one:>9.1f} {floor:>10.1f}")


if __name__ == "__main__":
    main()
