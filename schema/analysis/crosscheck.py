"""Pinocchio's reference dynamics in zendyn's conventions, for checking every result.

zendyn's q has one value per joint; Pinocchio's continuous joints use (cos, sin), so states
go through `Robot.pin_configuration`. External loads (f, mu per link, base frame, at the
link origin) become Pinocchio `Force`s in each joint's local frame.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import pinocchio as pin

from ..model.robot import Robot

__all__ = [
    "PinocchioDynamics", "max_rel_diff", "pinocchio_dynamics", "pinocchio_tau", "pinocchio_ticks",
]  # fmt: skip


class Modelled(Protocol):
    """What the oracle needs of a schema: its robot and gravity (a `Schema`, or an
    `Evaluator`, which need not hold the schema's nodes)."""

    @property
    def robot(self) -> Robot: ...

    @property
    def gravity(self) -> np.ndarray: ...


@dataclass(frozen=True)
class PinocchioDynamics:
    """Per tick (B, n[, n]): rnea, crba, computeGeneralizedGravity, nle - gravity, aba (for a
    robot with mimic joints: of its free joints, projected; M^-1 (tau - rnea(q, dq, 0)))."""

    tau: np.ndarray
    M: np.ndarray
    gravity: np.ndarray
    coriolis: np.ndarray
    ddq: np.ndarray  # aba(q, dq, tau) with the same loads: should give back ddq


def _local_forces(model: pin.Model, data: pin.Data, fext: np.ndarray) -> list[pin.Force]:
    forces = [pin.Force.Zero()]
    for k in range(1, model.njoints):
        R = data.oMi[k].rotation
        forces.append(pin.Force(R.T @ fext[k - 1, :3], R.T @ fext[k - 1, 3:]))
    return forces


@dataclass
class _Oracle:
    """Pinocchio's model of a schema's robot (its gravity set) and a workspace; for a robot
    with mimic joints, the model of its URDF with every joint free, whose results project
    onto the coordinates through G (joint k's value is G[k] q + offset): Pinocchio 4.1's
    algorithms on its mimic models are not all right (crba misses entries on some trees,
    aba refuses them), its plain ones are."""

    robot: Robot
    model: pin.Model
    data: pin.Data
    G: np.ndarray | None  # (links, n), None: the coordinates are the joints

    @classmethod
    def of(cls, schema: Modelled) -> _Oracle:
        robot = schema.robot
        mimic = bool(robot.mimic and robot.urdf_text)
        model = pin.Model(robot.free_model if mimic else robot.model)  # its own gravity
        model.gravity = pin.Motion(np.asarray(schema.gravity), np.zeros(3))
        G = None
        if mimic:
            G = np.zeros((robot.links, robot.n))
            G[np.arange(robot.links), robot.coordinate] = robot.multiplier
        return cls(robot, model, model.createData(), G)

    def configuration(self, q: np.ndarray) -> np.ndarray:
        if self.G is None:
            return self.robot.pin_configuration(q)
        return pin.integrate(self.model, pin.neutral(self.model), self.robot.joint_values(q))

    def lift(self, v: np.ndarray) -> np.ndarray:
        """Joint speeds (or accelerations) from the coordinates'."""
        return v if self.G is None else self.G @ v

    def project(self, x: np.ndarray) -> np.ndarray:
        """Generalised forces on the joints as forces on the coordinates (G^T x)."""
        return x if self.G is None else self.G.T @ x

    def drive(self, tau: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """The coordinates' drive forces from the joints' rnea (the free model has no
        armature: the coordinates' is added here)."""
        return tau if self.G is None else self.G.T @ tau + self.robot.armature * ddq

    def inertia(self, qp: np.ndarray) -> np.ndarray:
        M = pin.crba(self.model, self.data, qp).copy()
        M = np.triu(M) + np.triu(M, 1).T
        if self.G is None:
            return M
        return self.G.T @ M @ self.G + np.diag(self.robot.armature)


def _states(
    q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, fext: np.ndarray | None, links: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    q, dq, ddq = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (q, dq, ddq))
    batch = len(q)
    shape = (batch, links, 6)
    loads = np.zeros(shape) if fext is None else np.asarray(fext).reshape(shape)
    return q, dq, ddq, loads


def _rnea(
    model: pin.Model, data: pin.Data, qp: np.ndarray, dq: np.ndarray, ddq: np.ndarray,
    loads: np.ndarray,
) -> tuple[np.ndarray, list[pin.Force] | None]:  # fmt: skip
    """rnea with the tick's loads as local forces (none where the tick has none), and them."""
    if not loads.any():
        return pin.rnea(model, data, qp, dq, ddq).copy(), None
    pin.forwardKinematics(model, data, qp)
    forces = _local_forces(model, data, loads)
    return pin.rnea(model, data, qp, dq, ddq, forces).copy(), forces


def pinocchio_dynamics(
    schema: Modelled, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, fext: np.ndarray | None = None
) -> PinocchioDynamics:
    """Pinocchio's answers for a batch of states (a Python loop: this is the oracle)."""
    o = _Oracle.of(schema)
    model, data = o.model, o.data
    q, dq, ddq, loads = _states(q, dq, ddq, fext, schema.robot.links)
    out: dict[str, list[np.ndarray]] = {k: [] for k in ("tau", "M", "gravity", "coriolis", "ddq")}
    for b in range(len(q)):
        qp, v = o.configuration(q[b]), o.lift(dq[b])
        tau_joints, forces = _rnea(model, data, qp, v, o.lift(ddq[b]), loads[b])
        tau = o.drive(tau_joints, ddq[b])
        M = o.inertia(qp)
        g = o.project(pin.computeGeneralizedGravity(model, data, qp).copy())
        nle = o.project(pin.nonLinearEffects(model, data, qp, v).copy())
        if o.G is not None:  # aba has no coordinates to solve in: M^-1 (tau - rnea(q, dq, 0))
            bias, _ = _rnea(model, data, qp, v, np.zeros(model.nv), loads[b])
            ddq_aba = np.linalg.solve(M, tau - o.project(bias))
        elif forces is None:
            ddq_aba = pin.aba(model, data, qp, dq[b], tau).copy()
        else:
            ddq_aba = pin.aba(model, data, qp, dq[b], tau, forces).copy()
        for key, val in zip(out, (tau, M, g, nle - g, ddq_aba), strict=True):
            out[key].append(val)
    return PinocchioDynamics(**{k: np.array(v) for k, v in out.items()})


def pinocchio_tau(
    schema: Modelled, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, fext: np.ndarray | None = None
) -> np.ndarray:
    """Pinocchio's tau (rnea) alone for a batch of states (B, n): the oracle of every tick of
    a run, at a tenth of `pinocchio_dynamics`'s cost (which runs five algorithms a tick)."""
    o = _Oracle.of(schema)
    q, dq, ddq, loads = _states(q, dq, ddq, fext, schema.robot.links)
    tau = np.empty(q.shape)
    for b in range(len(q)):
        qp, v, a = o.configuration(q[b]), o.lift(dq[b]), o.lift(ddq[b])
        tau[b] = o.drive(_rnea(o.model, o.data, qp, v, a, loads[b])[0], ddq[b])
    return tau


def pinocchio_ticks(
    schema: Modelled, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, rnea_only: bool = False
) -> Callable[[], None]:
    """A call that computes, tick by tick, what the schema computes per tick: tau (rnea), M
    (crba), the Coriolis matrix (computeCoriolisMatrix) and gravity
    (computeGeneralizedGravity); with `rnea_only`, tau alone. For timing Pinocchio beside
    the schema like for like."""
    model = schema.robot.model
    data = model.createData()
    states = [(schema.robot.pin_configuration(a), b, c) for a, b, c in zip(q, dq, ddq, strict=True)]

    def every_output() -> None:
        for a, b, c in states:
            pin.rnea(model, data, a, b, c)
            pin.crba(model, data, a)
            pin.computeCoriolisMatrix(model, data, a, b)
            pin.computeGeneralizedGravity(model, data, a)

    def tau_only() -> None:
        for a, b, c in states:
            pin.rnea(model, data, a, b, c)

    return tau_only if rnea_only else every_output


def max_rel_diff(value: np.ndarray, ref: np.ndarray) -> float:
    """max |value - ref| / max(1, |ref|), the project's correctness measure (<= 1e-9)."""
    value, ref = np.asarray(value), np.asarray(ref)
    return float(np.max(np.abs(value - ref) / np.maximum(1.0, np.abs(ref)), initial=0.0))
