"""The reference evaluator against Pinocchio: max |d| <= 1e-9 max(1, |ref|) on 200 states.

Inverse dynamics vs rnea, [M] vs crba, gravity vs computeGeneralizedGravity, the quadratic
term vs nonLinearEffects - gravity, external loads vs rnea with fext, forward dynamics vs aba.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import STATES, random_state
from zendyn.schema import (
    Evaluator,
    InputError,
    NodeId,
    build_schema,
    load_robot,
    max_rel_diff,
    pinocchio_dynamics,
)
from zendyn.schema.compute import kernels, reference
from zendyn.schema.model.robot import robot_from_model, robots_root

TOL = 1e-9


def assert_matches_pinocchio(robot, seed: int, gravity=(0.0, 0.0, -9.81)) -> None:
    schema = build_schema(robot, gravity)
    q, dq, ddq, fext = random_state(robot, seed)
    ev = Evaluator(schema)
    ref = pinocchio_dynamics(schema, q, dq, ddq, fext)
    free = pinocchio_dynamics(schema, q, dq, ddq)
    loaded = ev(q, dq, ddq, fext)
    plain = ev(q, dq, ddq)
    assert max_rel_diff(plain.tau, free.tau) <= TOL, "rnea"
    assert max_rel_diff(plain.M, free.M) <= TOL, "crba"
    assert max_rel_diff(plain.gravity, free.gravity) <= TOL, "computeGeneralizedGravity"
    assert max_rel_diff(plain.coriolis, free.coriolis) <= TOL, "nonLinearEffects - gravity"
    assert max_rel_diff(loaded.tau, ref.tau) <= TOL, "rnea with fext"
    assert max_rel_diff(ev.forward(q, dq, ref.tau, fext), ref.ddq) <= TOL, "aba with fext"
    assert max_rel_diff(ev.forward(q, dq, free.tau), free.ddq) <= TOL, "aba"
    assert max_rel_diff(free.ddq, ddq) <= 1e-7  # Pinocchio is consistent with itself


@pytest.mark.parametrize("name", ["ur5", "panda", "ur3", "ur10", "kinova", "z1", "xarm7", "so101"])
def test_builtin_arms(name: str) -> None:
    assert_matches_pinocchio(load_robot(name), seed=len(name))


@pytest.mark.parametrize("n", range(1, 13))
def test_random_serial_chains_mixed_revolute_prismatic(random_robot, n: int) -> None:
    assert_matches_pinocchio(random_robot(n, seed=100 + n), seed=n)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_prismatic_only_chain(random_robot, seed: int) -> None:
    robot = random_robot(5, seed=seed, kinds=("prismatic",))
    assert robot.prismatic.all()
    assert_matches_pinocchio(robot, seed=seed)


@pytest.mark.parametrize("seed", [4, 5, 6])
def test_kinematic_trees(random_robot, seed: int) -> None:
    robot = random_robot(9, seed=seed, tree=True)
    assert len(set(robot.parents)) < robot.n
    assert_matches_pinocchio(robot, seed=seed)


# every URDF of example-robot-data with mimic joints that Pinocchio 4.1 builds in
# independent coordinates (alex_psyonic_hands, romeo and talos_full_v2 it cannot)
MIMIC_URDFS = [
    "panda_description/urdf/panda.urdf", "panda_description/urdf/panda_collision.urdf",
    "baxter_description/urdf/baxter.urdf", "pr2_description/urdf/pr2.urdf",
    "tiago_pro_description/robots/tiago_pro.urdf",
]  # fmt: skip


@pytest.mark.parametrize("path", MIMIC_URDFS)
def test_real_robots_with_mimic_joints(path: str) -> None:
    robot = load_robot(robots_root() / path)
    assert robot.mimic and robot.n == robot.model.nv < robot.links
    assert_matches_pinocchio(robot, seed=len(path))


@pytest.mark.parametrize(("seed", "tree"), [(31, False), (32, False), (33, True), (34, True)])
def test_random_chains_and_trees_with_mimic_joints(random_robot, seed: int, tree: bool) -> None:
    robot = random_robot(9, seed=seed, tree=tree, mimic=0.4)
    assert robot.mimic and (robot.multiplier != 1).any() and (robot.offset != 0).any()
    assert_matches_pinocchio(robot, seed=seed)


@pytest.mark.parametrize("path", [*MIMIC_URDFS, "random"])
def test_pinocchios_mimic_model_agrees(random_robot, path: str) -> None:
    """The oracle above is the URDF's free joints, projected; Pinocchio's mimic model agrees
    on rnea and gravity everywhere, and on crba (on a fresh Data each time: a reused one
    keeps wrong entries) for the real robots (on some random trees it misses entries)."""
    real = path != "random"
    robot = (
        load_robot(robots_root() / path) if real else random_robot(9, seed=34, tree=True, mimic=0.4)
    )
    model = robot.model
    data = model.createData()
    q, dq, ddq, _ = random_state(robot, seed=36, ticks=40)
    d = Evaluator(build_schema(robot))(q, dq, ddq)
    for b in range(len(q)):
        qp = robot.pin_configuration(q[b])
        assert max_rel_diff(d.tau[b], pin.rnea(model, data, qp, dq[b], ddq[b])) <= TOL
        assert max_rel_diff(d.gravity[b], pin.computeGeneralizedGravity(model, data, qp)) <= TOL
        if real:
            M = pin.crba(model, model.createData(), qp)
            assert max_rel_diff(d.M[b], np.triu(M) + np.triu(M, 1).T) <= TOL


def test_a_humanoid_tree_of_43_joints() -> None:
    """Unitree G1 with its hands: a tree of 43 joints, 20,529 nodes."""
    robot = load_robot(robots_root() / "g1_description/urdf/g1_29dof_with_hand_rev_1_0.urdf")
    assert robot.n == 43 and len(set(robot.parents)) < robot.n
    assert_matches_pinocchio(robot, seed=43)


def test_continuous_joints_urdf(random_robot) -> None:
    robot = random_robot(6, seed=21, kinds=("continuous",))
    assert robot.model.nq == 12
    assert_matches_pinocchio(robot, seed=21)


def test_gravity_vector_is_configurable() -> None:
    assert_matches_pinocchio(load_robot("ur5"), seed=7, gravity=(1.0, -2.0, -3.0))


def test_armature_is_honoured() -> None:
    base = load_robot("ur5")
    model = pin.Model(base.model)
    model.armature = np.linspace(0.1, 0.6, model.nv)
    assert_matches_pinocchio(robot_from_model(model, "ur5-armature"), seed=8)


def test_batches_of_any_size_give_the_same_answers_as_single_ticks() -> None:
    schema = build_schema(load_robot("panda"))
    ev = Evaluator(schema)
    tile = kernels.TILE
    q, dq, ddq, fext = random_state(schema.robot, seed=9, ticks=2 * tile + 3)
    big = ev(q, dq, ddq, fext)  # two whole tiles and a part of one
    small = ev(q[:5], dq[:5], ddq[:5], fext[:5])  # part of one tile
    one = ev(q[2], dq[2], ddq[2], fext[2])
    np.testing.assert_allclose(small.tau, big.tau[:5], rtol=0, atol=1e-12)
    np.testing.assert_allclose(one.M[0], big.M[2], rtol=0, atol=1e-12)
    assert STATES >= 200
    # evaluated in chunks (a workspace that stays in cache), and the last one partial:
    # every tick as in one pass over the whole batch, and as Pinocchio has it
    assert ev.chunk is not None and (2 * tile + 3) % ev.chunk and ev.chunk < tile
    slots = [ev.plan.slots[NodeId("QD", (s,))] for s in range(1, schema.n + 1)]
    whole = ev.values(q, dq, ddq, fext)["QD"][slots].T
    np.testing.assert_array_equal(big.tau, whole)
    assert max_rel_diff(big.tau, pinocchio_dynamics(schema, q, dq, ddq, fext).tau) <= TOL


def test_a_larger_schema_is_evaluated_in_smaller_chunks(random_robot) -> None:
    # the 12-joint chain's 256 ticks (26.6 MB) do not fit in CHUNK_BYTES: 128 ticks do
    schema = build_schema(random_robot(12, seed=12, kinds=("revolute",)))
    ev = Evaluator(schema)
    per_tick = 8 * ev.plan.height
    assert ev.chunk is not None and ev.chunk < reference.CHUNK_TICKS
    assert ev.chunk * per_tick <= reference.CHUNK_BYTES < 2 * ev.chunk * per_tick
    q, dq, ddq, fext = random_state(schema.robot, seed=4, ticks=ev.chunk + 5)
    chunked = ev(q, dq, ddq, fext)
    slots = [ev.plan.slots[NodeId("QD", (s,))] for s in range(1, schema.n + 1)]
    np.testing.assert_array_equal(chunked.tau, ev.values(q, dq, ddq, fext)["QD"][slots].T)
    assert max_rel_diff(chunked.tau, pinocchio_dynamics(schema, q, dq, ddq, fext).tau) <= TOL


def test_inputs_are_checked_with_the_argument_named() -> None:
    ev = Evaluator(build_schema(load_robot("ur5")))
    z = np.zeros(6)
    with pytest.raises(InputError, match=r"q has shape \(5,\): expected 6 values"):
        ev(np.zeros(5), z, z)
    with pytest.raises(InputError, match="dq has a non-finite value"):
        ev(z, np.array([0, 0, np.nan, 0, 0, 0]), z)
    with pytest.raises(InputError, match=r"fext has shape \(6,\): expected \(6, 6\)"):
        ev(z, z, z, fext=z)
    with pytest.raises(InputError, match="ddq has 2 ticks, q has 1"):
        ev(z, z, np.zeros((2, 6)))
    none = np.zeros((0, 6))
    with pytest.raises(InputError, match=r"^q has no ticks: a batch needs at least one$"):
        ev(none, none, none)


def test_forward_dynamics_of_a_singular_inertia_matrix_is_one_line_naming_the_joints() -> None:
    """Romeo's small model has two gripper joints whose links carry no mass: M is singular,
    and forward dynamics says which coordinates move nothing (inverse dynamics is fine)."""
    robot = load_robot(robots_root() / "romeo_description/urdf/romeo_laas_small.urdf")
    ev = Evaluator(build_schema(robot))
    q = np.full(robot.n, 0.1)
    assert np.isfinite(ev(q, q, q).tau).all()
    with pytest.raises(
        InputError, match=r"singular at tick 0 \(l_gripper_joint, r_gripper_joint move no mass\)$"
    ):
        ev.forward(q, q, q)
