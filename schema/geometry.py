"""Level II, the geometric model: A_0k and its non-zero first and second derivatives.

Derivatives are analytic, through the joint generator matrices: with Delta_s the generator
of joint s (skew(a) for a revolute axis a, a translation for a prismatic one) and
W_s = A_0s Delta_s A_0s^-1 its image in the base frame,

    dA_0k/dq_s = W_s A_0k,            d2A_0k/dq_i dq_j = W_i W_j A_0k   (i proximal to j)

for joints s, i, j on the path from the base to k; every other derivative is zero. For a
prismatic proximal joint i, W_i W_j = 0 exactly, so those second derivatives do not exist.
All derivatives have an identically zero last row: they are stored as their 3x4 top rows
(shape (3, 4)), and a consumer reads them as the 4x4 objects of the paper.
"""

from __future__ import annotations

import numpy as np

from .linalg import COMPOSE_OPS, CROSS_OPS, ROTATE_OPS, compose, cross_columns, matmul, rotate, skew
from .nodes import Kind, Ops, Params, Role

__all__ = ["DA", "DDA", "A", "A_ops", "dA_ops", "ddA_ops", "joint_transform"]

_TRIG_OPS = Ops(mul=18, add=19)  # R = E + sin K + (1 - cos) K^2 with K, K^2 constant


def joint_transform(q: np.ndarray, axis: np.ndarray, prismatic: np.ndarray) -> np.ndarray:
    """exp(Delta q): the joint's own motion, (N, B) angles or displacements -> (N, 4, 4, B).

    axis (N, 3, 1) and prismatic (N, 1) are the joints' constants.
    """
    K = skew(axis)
    rot = np.where(prismatic, 0.0, 1.0)[:, None, None, :]
    s, c1 = np.sin(q)[:, None, None, :] * rot, (1.0 - np.cos(q))[:, None, None, :] * rot
    T = np.zeros((q.shape[0], 4, 4, q.shape[-1]))
    T[:, :3, :3] = np.eye(3)[:, :, None] + s * K + c1 * matmul(K, K)
    T[:, :3, 3] = np.where(prismatic, 1.0, 0.0)[:, None, :] * axis * q[:, None, :]
    T[:, 3, 3] = 1.0
    return T


def _A(p: Params, parent: np.ndarray, q: np.ndarray) -> np.ndarray:
    """A_0k = A_0,parent(k) · P_k · exp(Delta_k q_k) (the paper's chain A_0,k-1 A_k-1,k)."""
    qk = np.take_along_axis(q, p["joint"][:, None], axis=1)[:, 0]
    local = compose(p["placement"], joint_transform(qk, p["axis"], p["prismatic"]))
    return compose(parent, local)


def A_ops(prismatic: bool) -> Ops:
    """Per tick: the joint motion, P_k times it, then the parent's frame times that."""
    local = Ops(mul=3 + 9, add=9) if prismatic else _TRIG_OPS + Ops(mul=27, add=18)
    return local + COMPOSE_OPS


def _dA(p: Params, A_s: np.ndarray, A_k: np.ndarray) -> np.ndarray:
    """dA_0k/dq_s = W_s A_0k: [w x R_k | w x (p_k - p_s)] (revolute), [0 | w] (prismatic)."""
    w = rotate(A_s, p["axis"])
    lead = np.broadcast_shapes(A_s.shape[:-3], A_k.shape[:-3])
    X = np.broadcast_to(A_k[:, :3], (*lead, 3, 4, A_k.shape[-1])).copy()
    X[:, :, 3] -= A_s[:, :3, 3]
    out = cross_columns(w, X)
    pri = p["prismatic"]
    if pri.any():  # [0 | w] for prismatic joints s
        out = np.where(pri[:, None, None], 0.0, out)
        out[:, :, 3] += np.where(pri[:, None], w, 0.0)
    return out


def dA_ops(prismatic: bool) -> Ops:
    return ROTATE_OPS if prismatic else ROTATE_OPS + Ops(add=3) + CROSS_OPS * 4


def _ddA(p: Params, A_i: np.ndarray, dA_kj: np.ndarray) -> np.ndarray:
    """d2A_0k/dq_i dq_j = W_i (dA_0k/dq_j) = w_i x every column of dA_0k/dq_j (i revolute)."""
    return cross_columns(rotate(A_i, p["axis"]), dA_kj)


def ddA_ops() -> Ops:
    return ROTATE_OPS + CROSS_OPS * 4


A = Kind(
    "A",
    "II",
    "A_0k: 4x4 transform from link k's frame to the base frame",
    roles=(Role("parent", ("base", "A")), Role("q", ("q",))),
    kernel=_A,
)
DA = Kind(
    "dA",
    "II",
    "dA_0k/dq_s: first derivative, for each joint s on the path to link k",
    roles=(Role("A_s", ("A",)), Role("A_k", ("A",))),
    kernel=_dA,
    split_by=lambda node: node.index[0],  # per link k: A_0s for s on the path is a view
)
DDA = Kind(
    "ddA",
    "II",
    "d2A_0k/dq_i dq_j: second derivative, i <= j on the path to link k, i revolute",
    roles=(Role("A_i", ("A",)), Role("dA_kj", ("dA",))),
    kernel=_ddA,
    split_by=lambda node: node.index[:2],  # per (k, i): one A_0i, a run of dA_0k/dq_j
)
