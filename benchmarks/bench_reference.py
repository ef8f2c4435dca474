"""Reference evaluator vs Pinocchio, side by side in one run: microseconds per tick.

    python benchmarks/bench_reference.py [--json FILE] [--repeat R] [--chunks] [--dofs 4-12]

Batches 1, 64 and 1024 for n = 6 (UR5), 7 (Panda) and 12 (a random revolute chain),
beside Pinocchio computing the same outputs per tick (rnea, crba, computeCoriolisMatrix,
computeGeneralizedGravity), plus the schema's scalar operation count beside the classic
counts; with --chunks, batch 1024 evaluated at every chunk size instead (the evaluator's
choice, `Evaluator.chunk`, is starred); with --dofs, random revolute chains of each size
at batch 1024 beside Pinocchio, alternated: where the schema's work (its c elements grow
as n^4) overtakes Pinocchio's recursions. Targets (issue 15): UR5 at batch 1024 at most 4 us
per tick (reference_vs_pinocchio >= 1), at batch 1 at most 100 us; Panda and the chain
the same ratio or better.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
from zendyn.schema import Evaluator, Schema, build_schema, load_robot
from zendyn.schema.analysis.crosscheck import pinocchio_ticks
from zendyn.schema.compute import reference
from zendyn.schema.compute.allocator import keep_temporaries_in_heap
from zendyn.schema.model.chains import random_urdf, write_urdf

BATCHES = (1, 64, 1024)
CLASSIC = {"lagrange_euler_4x4_n6": {"mul": 66_271, "add": 51_548}, "rnea_n6": {"mul": 852}}


def _median_seconds(fn, repeat: int) -> float:
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _pinocchio_per_tick(schema: Schema, q, dq, ddq, repeat: int) -> float:
    return _median_seconds(pinocchio_ticks(schema, q, dq, ddq), repeat) / len(q)


def _robots() -> list[tuple[str, Schema]]:
    folder = Path(tempfile.mkdtemp())
    chain = write_urdf(folder, "chain12", random_urdf(12, seed=12, kinds=("revolute",)))
    robots = (("ur5", "ur5"), ("panda", "panda"), ("chain12", str(chain)))
    return [(label, build_schema(load_robot(robot))) for label, robot in robots]


def chunks(repeat: int) -> None:
    """Batch 1024 at every chunk size, per robot: us per tick."""
    sizes = (64, 128, 256, 512, 1024)
    print("us per tick at batch 1024 by chunk (ticks per pass; * the evaluator's choice)")
    print(f"{'robot':<8} " + " ".join(f"{c:>7}" for c in sizes))
    chosen = reference.CHUNK_TICKS, reference.CHUNK_BYTES
    for label, schema in _robots():
        ev = Evaluator(schema)
        best = ev.chunk
        q, dq, ddq = (np.random.default_rng(0).uniform(-2, 2, (1024, schema.n)) for _ in range(3))
        cells = []
        for c in sizes:
            reference.CHUNK_TICKS, reference.CHUNK_BYTES = c, 8 * ev.plan.height * c
            state = (q, dq, ddq)
            took = _median_seconds(lambda ev=ev, s=state: ev(*s), repeat) / 1024 * 1e6
            cells.append(f"{took:>6.2f}" + ("*" if c == (best or 1024) else " "))
        reference.CHUNK_TICKS, reference.CHUNK_BYTES = chosen
        print(f"{label:<8} " + " ".join(cells))


def dofs(sizes: list[int], repeat: int) -> list[dict]:
    """Random revolute chains of each size at batch 1024, the evaluator and Pinocchio
    alternated five times (a noisy host moves both alike): median us per tick each."""
    folder = Path(tempfile.mkdtemp())
    print("random revolute chains, batch 1024, us per tick (medians of 5 alternations)")
    print(f"{'n':>2} {'ops':>7} {'zendyn':>7} {'pinocchio':>9} {'ratio':>6} {'ns/op':>6}")
    rows = []
    for n in sizes:
        urdf = write_urdf(folder, f"chain{n}", random_urdf(n, seed=n, kinds=("revolute",)))
        schema = build_schema(load_robot(str(urdf)))
        ev = Evaluator(schema)
        q, dq, ddq = (np.random.default_rng(0).uniform(-2, 2, (1024, n)) for _ in range(3))
        ours, theirs = [], []
        for _ in range(5):
            ours.append(_median_seconds(lambda ev=ev, s=(q, dq, ddq): ev(*s), repeat // 8 + 1))
            theirs.append(_pinocchio_per_tick(schema, q[:64], dq[:64], ddq[:64], repeat // 8 + 1))
        us, pin = float(np.median(ours)) / 1024 * 1e6, float(np.median(theirs)) * 1e6
        ops = schema.ops().mul + schema.ops().add
        rows.append({"n": n, "ops": ops, "zendyn_us_per_tick": us, "pinocchio_us_per_tick": pin,
                     "reference_vs_pinocchio": pin / us})  # fmt: skip
        print(f"{n:>2} {ops:>7} {us:>7.2f} {pin:>9.2f} {pin / us:>6.2f} {us / ops * 1e3:>6.3f}")
    return rows


def _sizes(text: str) -> list[int]:
    """'4-12' or '6,9,12': numbers of joints, each at least 1."""
    low, _, high = text.partition("-")
    sizes = list(range(int(low), int(high) + 1)) if high else [int(x) for x in text.split(",")]
    if not sizes or min(sizes) < 1:
        msg = f"--dofs {text!r}: give joints as 4-12 or 6,9,12, each at least 1"
        raise argparse.ArgumentTypeError(msg)
    return sizes


def measure(repeat: int) -> list[dict]:
    rows = []
    for label, schema in _robots():
        ev = Evaluator(schema)
        rng = np.random.default_rng(0)
        for batch in BATCHES:
            q, dq, ddq = (rng.uniform(-2, 2, (batch, schema.n)) for _ in range(3))
            reps = max(20, repeat * 64 // batch)
            ours = _median_seconds(lambda ev=ev, q=q, dq=dq, ddq=ddq: ev(q, dq, ddq), reps) / batch
            ref = _pinocchio_per_tick(schema, q[:64], dq[:64], ddq[:64], max(5, repeat // 4))
            rows.append(
                {
                    "robot": label,
                    "n": schema.n,
                    "batch": batch,
                    "chunk": min(batch, ev.chunk or batch),
                    "zendyn_us_per_tick": ours * 1e6,
                    "pinocchio_us_per_tick": ref * 1e6,
                    "reference_vs_pinocchio": ref / ours,
                    "ops": {"mul": schema.ops().mul, "add": schema.ops().add},
                }
            )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", help="write the results here")
    parser.add_argument("--repeat", type=int, default=40)
    parser.add_argument("--chunks", action="store_true", help="the chunk sizes at batch 1024")
    parser.add_argument("--dofs", type=_sizes, help="random chains of these joints: 4-12, 6,9,12")
    args = parser.parse_args()
    tuned = keep_temporaries_in_heap()
    if args.chunks:
        chunks(args.repeat)
        return
    if args.dofs:
        swept = dofs(args.dofs, args.repeat)
        if args.json:
            Path(args.json).write_text(json.dumps({"dofs": swept}, indent=2))
        return
    rows = measure(args.repeat)
    print(f"machine: {platform.processor() or platform.machine()}, {platform.python_version()}")
    print(f"malloc thresholds raised: {tuned}")
    print(f"{'robot':<8} {'n':>2} {'batch':>5} {'zendyn us/tick':>15} {'pinocchio us/tick':>18}"
          f" {'reference_vs_pinocchio':>23}")  # fmt: skip
    for r in rows:
        print(
            f"{r['robot']:<8} {r['n']:>2} {r['batch']:>5} {r['zendyn_us_per_tick']:>15.1f}"
            f" {r['pinocchio_us_per_tick']:>18.2f} {r['reference_vs_pinocchio']:>23.2f}"
        )
    print("\nscalar operations per tick (schema) beside the classic counts:")
    for r in rows[:: len(BATCHES)]:
        print(f"  {r['robot']:<8} n={r['n']:>2}: {r['ops']['mul']} mul, {r['ops']['add']} add")
    print("  4x4 Lagrange-Euler (Hollerbach 1980), n=6: 66,271 mul, 51,548 add")
    print("  recursive Newton-Euler, n=6: about 852 mul")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "classic": CLASSIC}, indent=2))


if __name__ == "__main__":
    main()
