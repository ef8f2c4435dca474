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

from .linalg import COMPOSE_OPS, CROSS_OPS, ROTATE_OPS, cross_columns, matmul, rotate, skew
from .nodes import Kind, Ops, Params, Role

__all__ = ["DA", "DDA", "A", "A_ops", "dA_ops", "ddA_ops"]


def _A_constants(p: Params) -> dict[str, np.ndarray]:
    """P_k exp(Delta q) = [R_P + sin q R_P K + (1 - cos q) R_P K^2 | t_P + q R_P a], with
    K = skew(a): the joint's constants premultiplied once per group (Rodrigues)."""
    P, a = p["placement"][..., 0], p["axis"][..., 0]  # (N, 4, 4), (N, 3)
    R = P[:, :3, :3]
    K = skew(a[..., None])[..., 0]
    revolute = ~p["prismatic"][:, 0].astype(bool)
    RK = R @ K * revolute[:, None, None]
    return {
        "PR": R[..., None],
        "PK": RK[..., None],
        "PK2": (RK @ K)[..., None],
        "Pt": P[:, :3, 3, None],
        "Pa": (np.einsum("nij,nj->ni", R, a) * ~revolute[:, None])[..., None],
        "rows": np.arange(len(P)),
        "joints": np.ascontiguousarray(p["joint"][:, 0]),
    }


def _A(p: Params, parent: np.ndarray, q: np.ndarray) -> np.ndarray:
    """A_0k = A_0,parent(k) · P_k · exp(Delta_k q_k) (the paper's chain A_0,k-1 A_k-1,k)."""
    joints = p["joints"]  # q is one node read by all: (1, n, B), or one row per node
    qk = np.take(q[0], joints, axis=0) if len(q) == 1 else q[p["rows"], joints]  # (N, B)
    s, c1 = np.sin(qk)[:, None, None], (1.0 - np.cos(qk))[:, None, None]
    R = p["PR"] + s * p["PK"] + c1 * p["PK2"]
    t = p["Pt"] + p["Pa"] * qk[:, None]
    out = np.zeros((len(qk), 4, 4, qk.shape[-1]))
    out[:, :3, :3] = matmul(parent[:, :3, :3], R)
    out[:, :3, 3] = rotate(parent, t) + parent[:, :3, 3]
    out[:, 3, 3] = 1.0
    return out


def A_ops(prismatic: bool) -> Ops:
    """Per tick: the joint's local transform (Rodrigues with premultiplied constants, or a
    translation), then the parent's frame times it."""
    local = Ops(mul=3, add=3) if prismatic else Ops(mul=18, add=19)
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
    prepare=_A_constants,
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
