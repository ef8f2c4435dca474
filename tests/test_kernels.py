"""Kernels called directly, without a runtime: analytic derivatives against finite
differences, the pseudo-inertia against point masses, and a hand-picked plan subset."""

from __future__ import annotations

import numpy as np
from zendyn.schema import Evaluator, NodeId, Plan, build_schema, load_robot
from zendyn.schema.inertia import pseudo_inertia


def _A_of(ev: Evaluator, q: np.ndarray) -> np.ndarray:
    v = ev.values(q, np.zeros_like(q), np.zeros_like(q))
    plan = ev.plan_for(1)
    n = ev.schema.n
    return np.array([v["A"][plan.slots[NodeId("A", (k,))], ..., 0] for k in range(1, n + 1)])


def test_derivatives_are_the_derivatives_of_A(random_robot) -> None:
    robot = random_robot(5, seed=42)
    schema = build_schema(robot)
    ev = Evaluator(schema)
    q = np.random.default_rng(0).uniform(-1, 1, robot.n)
    v = ev.values(q, 0 * q, 0 * q)
    plan, h = ev.plan_for(1), 1e-6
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
    np.testing.assert_allclose(pseudo_inertia(np.array([m]), c[None], I_c[None])[0], H, atol=1e-12)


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
    src = ev.plan_for(3)
    for node_id in plan.external:
        values[node_id.kind][plan.slots[node_id]] = full[node_id.kind][src.slots[node_id]]
    plan.run(values, plan.constants())
    for node_id in hosted:
        np.testing.assert_array_equal(
            values[node_id.kind][plan.slots[node_id]], full[node_id.kind][src.slots[node_id]]
        )
