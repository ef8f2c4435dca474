"""Pinocchio's reference dynamics in zendyn's conventions, for checking every result.

zendyn's q has one value per joint; Pinocchio's continuous joints use (cos, sin), so states
go through `Robot.pin_configuration`. External loads (f, mu per link, base frame, at the
link origin) become Pinocchio `Force`s in each joint's local frame.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .build import Schema

__all__ = [
    "PinocchioDynamics", "max_rel_diff", "pinocchio_dynamics", "pinocchio_tau", "pinocchio_ticks",
]  # fmt: skip


@dataclass(frozen=True)
class PinocchioDynamics:
    """Per tick (B, n[, n]): rnea, crba, computeGeneralizedGravity, nle - gravity, aba."""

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


def _model(schema: Schema) -> tuple[pin.Model, pin.Data]:
    """The robot's Pinocchio model with the schema's gravity, and a workspace for it."""
    model = pin.Model(schema.robot.model)
    model.gravity = pin.Motion(np.asarray(schema.gravity), np.zeros(3))
    return model, model.createData()


def _states(
    q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, fext: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    q, dq, ddq = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (q, dq, ddq))
    batch, n = q.shape
    loads = np.zeros((batch, n, 6)) if fext is None else np.asarray(fext).reshape(batch, n, 6)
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
    schema: Schema, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, fext: np.ndarray | None = None
) -> PinocchioDynamics:
    """Pinocchio's answers for a batch of states (a Python loop: this is the oracle)."""
    robot = schema.robot
    model, data = _model(schema)
    q, dq, ddq, loads = _states(q, dq, ddq, fext)
    out: dict[str, list[np.ndarray]] = {k: [] for k in ("tau", "M", "gravity", "coriolis", "ddq")}
    for b in range(len(q)):
        qp = robot.pin_configuration(q[b])
        tau, forces = _rnea(model, data, qp, dq[b], ddq[b], loads[b])
        M = pin.crba(model, data, qp).copy()
        M = np.triu(M) + np.triu(M, 1).T
        g = pin.computeGeneralizedGravity(model, data, qp).copy()
        nle = pin.nonLinearEffects(model, data, qp, dq[b]).copy()
        if forces is None:
            ddq_aba = pin.aba(model, data, qp, dq[b], tau).copy()
        else:
            ddq_aba = pin.aba(model, data, qp, dq[b], tau, forces).copy()
        for key, val in zip(out, (tau, M, g, nle - g, ddq_aba), strict=True):
            out[key].append(val)
    return PinocchioDynamics(**{k: np.array(v) for k, v in out.items()})


def pinocchio_tau(
    schema: Schema, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, fext: np.ndarray | None = None
) -> np.ndarray:
    """Pinocchio's tau (rnea) alone for a batch of states (B, n): the oracle of every tick of
    a run, at a tenth of `pinocchio_dynamics`'s cost (which runs five algorithms a tick)."""
    model, data = _model(schema)
    q, dq, ddq, loads = _states(q, dq, ddq, fext)
    tau = np.empty(q.shape)
    for b in range(len(q)):
        qp = schema.robot.pin_configuration(q[b])
        tau[b] = _rnea(model, data, qp, dq[b], ddq[b], loads[b])[0]
    return tau


def pinocchio_ticks(
    schema: Schema, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, rnea_only: bool = False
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
