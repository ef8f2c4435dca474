"""Level II, the geometric model: A_0k and its non-zero first and second derivatives.

Derivatives are analytic, through the joint generator matrices: with Delta_s the generator
of joint s (skew(a) for a revolute axis a, a translation for a prismatic one) and
W_s = A_0s Delta_s A_0s^-1 its image in the base frame,

    dA_0k/dq_s = W_s A_0k,            d2A_0k/dq_i dq_j = W_i W_j A_0k   (i proximal to j)

for joints s, i, j on the path from the base to k; every other derivative is zero. For a
prismatic proximal joint i, W_i W_j = 0 exactly, so those second derivatives do not exist.
All derivatives have an identically zero last row: they are stored as their 3x4 top rows
(shape (3, 4)), and a consumer reads them as the 4x4 objects of the paper. The arithmetic
is in zendyn.schema.compute.kernels (`transform`, `derivative`, `second_derivative`).
"""

from __future__ import annotations

import numpy as np

from .nodes import Kind, Lowered, Node, NodeId, Role, RowOf

__all__ = ["DA", "DDA", "A"]


def _skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _lower_A(node: Node, row: RowOf) -> Lowered:
    """P_k exp(Delta q) = [R_P + sin q R_P K + (1 - cos q) R_P K^2 | t_P + q R_P a], with
    K = skew(a): the joint's constants premultiplied once (Rodrigues); q is the value of its
    coordinate, times the multiplier plus the offset for a mimic joint."""
    p = node.params
    P, a, prismatic = np.asarray(p["placement"]), np.asarray(p["axis"]), bool(p["prismatic"])
    R, K = P[:3, :3], _skew(a)
    RK = np.zeros((3, 3)) if prismatic else R @ K
    RK2 = RK @ K
    Ra = R @ a if prismatic else np.zeros(3)
    pars = [*R.ravel(), *RK.ravel(), *RK2.ravel(), *P[:3, 3], *Ra, float(prismatic)]
    pars += [float(p["multiplier"]), float(p["offset"])]  # the joint's value g q + o
    (parent,), _ = node.inputs
    return "transform", [row(parent), row(NodeId("q")) + int(p["joint"])], pars


def _lower_dA(node: Node, row: RowOf) -> Lowered:
    (A_s,), (A_k,) = node.inputs
    p = node.params
    return "derivative", [row(A_s), row(A_k)], [*np.asarray(p["axis"]), float(p["prismatic"])]


def _lower_ddA(node: Node, row: RowOf) -> Lowered:
    (A_i,), (dA_kj,) = node.inputs
    return "second_derivative", [row(A_i), row(dA_kj)], [*np.asarray(node.params["axis"])]


A = Kind(
    "A",
    "II",
    "A_0k: 4x4 transform from link k's frame to the base frame",
    roles=(Role("parent", ("base", "A")), Role("q", ("q",))),
    lower=_lower_A,
)
DA = Kind(
    "dA",
    "II",
    "dA_0k/dq_s: first derivative, for each joint s on the path to link k",
    roles=(Role("A_s", ("A",)), Role("A_k", ("A",))),
    lower=_lower_dA,
)
DDA = Kind(
    "ddA",
    "II",
    "d2A_0k/dq_i dq_j: second derivative, i <= j on the path to link k, i revolute",
    roles=(Role("A_i", ("A",)), Role("dA_kj", ("dA",))),
    lower=_lower_ddA,
)
