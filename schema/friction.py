"""An extension of the schema, and the worked example of one: joint friction.

Each joint s gets a node `friction/<s>` with the torque (or force) its drive must supply
against viscous and Coulomb friction, F_s = b_s dq_s + f_s tanh(dq_s / v_s), where a small
v_s smooths the sign of dq_s. Q_Ds gains + F_s; a Pinocchio user would write
rnea(q, dq, ddq) + b dq + f tanh(dq / v).

    schema = build_schema(robot, extensions=[Extension(
        "zendyn.schema.friction:joint_friction", {"viscous": 0.2, "coulomb": 1.5})])
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .model.build import SchemaBuilder
from .model.nodes import Kind, NodeId, Ops, Params, Role
from .model.robot import Robot

__all__ = ["FRICTION", "joint_friction"]


def _friction(p: Params, dq: np.ndarray) -> np.ndarray:
    """F_s = b dq_s + f tanh(dq_s / v): dq (N, n, B) -> (N, B)."""
    v = np.take_along_axis(dq, p["joint"][:, None], axis=1)[:, 0]
    return p["viscous"] * v + p["coulomb"] * np.tanh(v / p["smoothing"])


FRICTION = Kind(
    "friction",
    "III",
    "F_s: viscous and Coulomb friction of joint s, b dq_s + f tanh(dq_s / v)",
    roles=(Role("dq", ("dq",)),),
    kernel=_friction,
)


def _per_joint(name: str, value: float | Sequence[float], n: int) -> np.ndarray:
    arr = np.broadcast_to(np.asarray(value, dtype=float), (n,))
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        msg = f"friction {name} must be {n} finite non-negative numbers, got {value}"
        raise ValueError(msg)
    return arr


def joint_friction(
    builder: SchemaBuilder,
    robot: Robot,
    viscous: float | Sequence[float] = 0.0,
    coulomb: float | Sequence[float] = 0.0,
    smoothing: float = 1e-3,
) -> dict[int, list[NodeId]]:
    """Add `friction/<s>` for every joint; returns them as drive terms of Q_Ds."""
    b, f = _per_joint("viscous", viscous, robot.n), _per_joint("coulomb", coulomb, robot.n)
    out = {}
    for s in range(1, robot.n + 1):
        out[s] = [
            builder.add(
                FRICTION,
                (s,),
                [[NodeId("dq")]],
                (),
                Ops(mul=3, add=1),
                joint=s - 1,
                viscous=b[s - 1],
                coulomb=f[s - 1],
                smoothing=smoothing,
            )
        ]
    return out
