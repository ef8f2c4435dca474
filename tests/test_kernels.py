"""Kernels called directly, without a runtime: analytic derivatives against finite
differences, the pseudo-inertia against point masses, a hand-picked plan subset, the
operation counts taken from the kernels, a kernel that fails to compile, and the cache."""

from __future__ import annotations

import os
import subprocess
import sys

import numba
import numpy as np
import pytest
from conftest import zendyn_json
from zendyn.schema import Evaluator, InputError, NodeId, Ops, Plan, build_schema, load_robot
from zendyn.schema.compute import kernels
from zendyn.schema.compute.arithmetic import inertia
from zendyn.schema.compute.counting import count_ops


def _A_of(ev: Evaluator, q: np.ndarray) -> np.ndarray:
    v = ev.values(q, np.zeros_like(q), np.zeros_like(q))
    plan = ev.plan
    n = ev.schema.n
    return np.array([v["A"][plan.slots[NodeId("A", (k,))], ..., 0] for k in range(1, n + 1)])


def test_derivatives_are_the_derivatives_of_A(random_robot) -> None:
    robot = random_robot(5, seed=42)
    schema = build_schema(robot)
    ev = Evaluator(schema)
    q = np.random.default_rng(0).uniform(-1, 1, robot.n)
    v = ev.values(q, 0 * q, 0 * q)
    plan, h = ev.plan, 1e-6
    for node in schema.nodes:
        if node.kind.name == "dA":
            k, s = node.id.index
            dq = np.eye(robot.n)[s - 1] * h
            fd = (_A_of(ev, q + dq)[k - 1] - _A_of(ev, q - dq)[k - 1]) / (2 * h)
            np.testing.assert_allclose(v["dA"][plan.slots[node.id], ..., 0], fd[:3], atol=1e-7)
            assert np.allclose(fd[3], 0)  # the stored 3x4 is all there is
        if node.kind.name == "ddA":
            k, i, j = node.id.index
            di, dj = np.eye(robot.n)[i - 1] * 1e-4, np.eye(robot.n)[j - 1] * 1e-4
            A = [
                _A_of(ev, q + a + b)[k - 1] for a, b in ((di, dj), (di, -dj), (-di, dj), (-di, -dj))
            ]
            fd = (A[0] - A[1] - A[2] + A[3]) / 4e-8
            np.testing.assert_allclose(v["ddA"][plan.slots[node.id], ..., 0], fd[:3], atol=1e-5)


def test_pseudo_inertia_is_the_second_moment_of_the_mass() -> None:
    rng = np.random.default_rng(1)
    points, masses = rng.normal(size=(50, 3)), rng.uniform(0.1, 1, 50)
    m = masses.sum()
    c = (masses[:, None] * points).sum(0) / m
    rel = points - c
    I_c = sum(mi * (r @ r * np.eye(3) - np.outer(r, r)) for mi, r in zip(masses, rel, strict=True))
    r4 = np.hstack([points, np.ones((50, 1))])
    H = (masses[:, None, None] * r4[:, :, None] * r4[:, None, :]).sum(0)
    V, S = np.zeros((16, 1)), np.zeros((2, 1))
    pars = np.array([m, *c, *I_c.ravel()])
    inertia(V, 0, 1, 0, np.zeros(0, dtype=np.int64), 0, pars, 0, S)  # the kernel's source
    np.testing.assert_allclose(V[:, 0].reshape(4, 4), H, atol=1e-12)


def test_a_plan_over_a_subset_takes_its_inputs_from_outside() -> None:
    """What a worker does: compute some nodes from inputs published by others."""
    schema = build_schema(load_robot("ur5"))
    ev = Evaluator(schema)
    q = np.random.default_rng(2).uniform(-1, 1, (3, 6))
    full = ev.values(q, q, q)
    hosted = [n.id for n in schema.nodes if n.kind.name in ("c", "m")]
    plan = Plan(schema, hosted)
    assert {i.kind for i in plan.external} == {"dAH", "dA", "ddA"}
    values = plan.allocate(3)
    src = ev.plan
    for node_id in plan.external:
        values[node_id.kind][plan.slots[node_id]] = full[node_id.kind][src.slots[node_id]]
    plan.run(values, plan.constants())
    for node_id in hosted:
        np.testing.assert_array_equal(
            values[node_id.kind][plan.slots[node_id]], full[node_id.kind][src.slots[node_id]]
        )


def test_side_by_side_traces_fuse_into_blocks_that_compute_the_same() -> None:
    """Each link k's c elements are one `traces` block (its k dA·H by its k(k+1)/2 d2A), the
    m elements of one dA·H a row; every m and c node is in exactly one entry, and a plan of
    some of them (a worker's: c of one s only, no block) gives the same values."""
    schema = build_schema(load_robot("ur5"))
    plan = Plan(schema)
    prog, code = plan.program, kernels.OPS["traces"]
    shapes = [
        (int(prog.args[prog.arg_at[e]]), int(prog.args[prog.arg_at[e] + 1]))
        for e in range(len(prog.ops)) if prog.ops[e] == code
    ]  # fmt: skip
    blocks = {sh for sh in shapes if sh[0] > 1}
    assert blocks == {(k, k * (k + 1) // 2) for k in range(2, 7)}
    traced = sum(nx * ny for nx, ny in shapes)
    assert traced == sum(1 for n in schema.nodes if n.kind.name in ("m", "c"))
    q = np.random.default_rng(5).uniform(-2, 2, (300, 6))
    full = Evaluator(schema).values(q, q, q)
    some = [n.id for n in schema.nodes if n.kind.name == "c" and n.id.index[0] == 2]
    part = Plan(schema, some)
    assert not any(part.program.ops[e] == code and part.program.args[part.program.arg_at[e]] > 1
                   for e in range(len(part.program.ops)))  # fmt: skip
    values = part.allocate(300)
    for node_id in part.external:
        values[node_id.kind][part.slots[node_id]] = full[node_id.kind][plan.slots[node_id]]
    part.run(values, part.constants())
    for node_id in some:
        np.testing.assert_allclose(
            values["c"][part.slots[node_id]], full["c"][plan.slots[node_id]], rtol=0, atol=1e-12
        )


def test_operation_counts_are_the_kernels_own(random_robot) -> None:
    """`zendyn schema --json` reports what an instrumented evaluation of one tick counts,
    and for UR5 that is the count the old hand-written formulas gave."""
    chain = random_robot(5, seed=3)  # revolute and prismatic joints
    for robot, total in ((load_robot("ur5"), Ops(8412, 6878)), (chain, None)):
        schema = build_schema(robot)
        counted = count_ops(list(schema.nodes))
        assert set(counted) == {n.id for n in schema.nodes if n.kind.lower and not n.kind.constant}
        measured = sum(counted.values(), Ops())
        if total is not None:
            assert measured == total
        summary = zendyn_json("schema", "--robot", str(robot.urdf), "--json")
        assert summary["ops"] == {"mul": measured.mul, "add": measured.add}
        for level in summary["levels"]:
            ops = sum(
                (c for i, c in counted.items() if schema.node(i).depth == level["level"]), Ops()
            )
            assert level["ops"] == {"mul": ops.mul, "add": ops.add}
    by_kind = {n.kind.name: counted[n.id] for n in build_schema(load_robot("ur5")).nodes
               if n.id in counted}  # fmt: skip
    assert by_kind["m"] == by_kind["c"] == Ops(12, 11)  # a trace of two 3x4 blocks
    assert by_kind["dAH"] == Ops(48, 36)  # (3x4) @ (4x4)
    assert by_kind["A"] == Ops(54, 46)  # Rodrigues with premultiplied constants, then compose


def test_a_kernel_that_does_not_compile_is_one_line_naming_it(monkeypatch) -> None:
    def broken(V, t0, t1, out, args, a, pars, p, S):
        V[out, t0] = "not a number"

    def broken_run(V, ticks, first, last, ops, outs, arg_at, args, par_at, pars, tile):
        broken(V, 0, 1, 0, args, 0, pars, 0, V)  # what the dispatcher would call

    compiled = list(kernels._COMPILED)
    compiled[kernels.OPS["dot"]] = numba.njit(broken)
    monkeypatch.setattr(kernels, "_COMPILED", tuple(compiled))
    monkeypatch.setattr(kernels, "_run", numba.njit(broken_run))
    monkeypatch.setattr(kernels, "_compiled", False)
    with pytest.raises(InputError, match=r"^compiling kernel dot failed: ") as err:
        kernels.compile_kernels(progress=lambda _text: None)
    assert "\n" not in str(err.value)


_FIRST_CALL = """
import sys
import numpy as np
from zendyn.schema.compute import kernels
kernels.compile_kernels()
before = set(sys.modules)
V, ints, floats = np.zeros((2, 8)), np.zeros(0, dtype=np.int64), np.zeros(0)
bounds, stamps = np.zeros((0, 2), dtype=np.int64), np.zeros(1, dtype=np.int64)
kernels._run_groups(V, 1, bounds, ints, ints, ints, ints, ints, floats, kernels.TILE, stamps)
print(sorted(set(sys.modules) - before))
"""


def test_once_the_kernels_are_loaded_their_first_call_waits_for_no_import() -> None:
    """A dispatcher's first call types its arguments through modules imported on first use
    (numpy.ma); `compile_kernels` makes that call, so a worker's first batch does not."""
    done = subprocess.run(
        [sys.executable, "-c", _FIRST_CALL], capture_output=True, text=True, timeout=300,
        check=True,
    )  # fmt: skip
    assert done.stdout.strip() == "[]", done.stdout


@pytest.mark.long
def test_a_fresh_cache_compiles_and_a_warm_one_loads_saying_which(tmp_path) -> None:
    """On a fresh numba cache the kernels compile; the next process loads them, and a slow
    load (here: any, the notice threshold at zero) says it loaded rather than compiled. A
    cache whose arithmetic digest differs (zendyn.schema.compute.arithmetic changed alone, which
    numba does not see) is compiled afresh."""
    code = (
        "from zendyn.schema.compute import kernels; kernels.COMPILE_NOTICE_S = 0.0;"
        " kernels.compile_kernels()"
    )
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    run = [sys.executable, "-c", code]
    said = [
        subprocess.run(
            run, env=env, capture_output=True, text=True, timeout=300, check=True
        ).stderr.splitlines()[-1]
        for _ in range(2)
    ]
    assert said[0].startswith("zendyn: kernels compiled in "), said
    assert said[1].startswith("zendyn: kernels loaded from the cache in "), said
    (stamp,) = tmp_path.rglob("arithmetic.sha256")
    stamp.write_text("the digest of other arithmetic")
    again = subprocess.run(run, env=env, capture_output=True, text=True, timeout=300, check=True)
    assert again.stderr.splitlines()[-1].startswith("zendyn: kernels compiled in "), again.stderr
    assert stamp.read_text() != "the digest of other arithmetic"


_INTERRUPTED_IN_A_CALLBACK = """
import signal
from llvmlite.binding import executionengine as ee
notify = ee.ExecutionEngine._raw_object_cache_notify
calls = []
def interrupted(engine, data):  # Ctrl-C comes while numba is in its ctypes callback
    calls.append(1)
    signal.raise_signal(signal.SIGINT)
    return notify(engine, data)
ee._notify_c_hook = ee._ObjectCacheNotifyFunc(interrupted)
from zendyn.schema.compute.kernels import compile_kernels
try:
    compile_kernels()
    print("not interrupted", len(calls))
except KeyboardInterrupt:
    print("interrupted", len(calls))
"""


def test_ctrl_c_while_the_kernels_load_is_not_lost() -> None:
    """Numba's ctypes callbacks swallow a KeyboardInterrupt raised in them: a `zendyn run
    --serve` interrupted while loading its kernels went on waiting for workers. The signal
    is raised once the kernels are loaded."""
    done = subprocess.run([sys.executable, "-c", _INTERRUPTED_IN_A_CALLBACK],
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    said, calls = done.stdout.split()[:-1], int(done.stdout.split()[-1])
    assert calls > 0, "numba's callback was not reached: the test tests nothing"
    assert said == ["interrupted"], done.stderr[-2000:]
