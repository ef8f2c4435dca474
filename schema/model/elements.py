"""Level III, the elements: m_j^sk (2), c_ij^sk (3), Q_Gs (5) and Q_Fs (6).

Every element is a trace tr(X Y^T) = sum(X * Y) of two 4x4 objects whose last rows are
zero (stored as their 3x4 top rows): a sum of 12 products. The product dA_0k/dq_s · H_k is
shared by every m and c element of (s, k), so it is an object of its own (`dAH`).
Symmetries used: m_j^sk = m_s^jk (only s <= j exists) and c_ij^sk = c_ji^sk (only i <= j).
The arithmetic is in zendyn.schema.compute.kernels (`times_inertia`, `traces`, `dot`, `loads`).
"""

from __future__ import annotations

import numpy as np

from .nodes import Kind, Lowered, Node, Role, RowOf

__all__ = ["C_ELEMENT", "DAH", "M_ELEMENT", "QF", "QG", "trace_pairs"]

TOP_ROWS = 12  # the 3x4 top rows of a 4x4 object, row-major: the same 12 rows in both


def trace_pairs(x: int, y: int) -> list[int]:
    """The (row of X, row of Y) pairs of tr(X Y^T) over the three top rows."""
    return [r for e in range(TOP_ROWS) for r in (x + e, y + e)]


def _lower_dAH(node: Node, row: RowOf) -> Lowered:
    """dA_0k/dq_s · H_k, shared by eqs. (2) and (3): (3, 4) @ (4, 4) -> (3, 4)."""
    (dA,), (H,) = node.inputs
    return "times_inertia", [row(dA), row(H)], []


def _lower_trace(node: Node, row: RowOf) -> Lowered:
    """m_j^sk = tr(dA_0k/dq_s H_k dA_0k^T/dq_j), eq. (2); c_ij^sk = tr(dA_0k/dq_s H_k
    d2A_0k^T/dq_i dq_j), eq. (3)."""
    (dAH,), (other,) = node.inputs
    return "traces", [1, 1, row(dAH), row(other)], []


def _lower_QG(node: Node, row: RowOf) -> Lowered:
    """Q_Gs = sum over k >= s of tr(F_Gk dA_0k^T/dq_s), eq. (5): -rnea(q, 0, 0)_s."""
    dA, FG = node.inputs
    pairs = [r for d, f in zip(dA, FG, strict=True) for r in trace_pairs(row(f), row(d))]
    return "dot", [len(pairs) // 2, *pairs], []


def _lower_QF(node: Node, row: RowOf) -> Lowered:
    """Q_Fs = sum over k >= s of tr(F_Rk dA_0k^T/dq_s + F_Mk,s A_0s^T), eq. (6).

    With F_Rk = (f_k, 0)(0, 0, 0, 1)^T the first trace is f_k . dp_k/dq_s; with
    F_Mk,s = (mu_k, 0)(a_s, 0)^T the second is mu_k . R_0s a_s (zero for prismatic s).
    A coordinate that drives mimic joints sums this over each of them (`count` links each).
    """
    (fext,), A_s, dA = node.inputs
    p = node.params
    links = [int(k) for k in np.asarray(p["link"])]
    args, pars, at = [row(fext), len(A_s)], [], 0
    for A, count, axis, prismatic in zip(A_s, p["count"], p["axis"], p["prismatic"], strict=True):
        ks, ds = links[at : at + int(count)], dA[at : at + int(count)]  # the joint's links
        args += [row(A), int(count), *(r for k, d in zip(ks, ds, strict=True) for r in (k, row(d)))]
        pars += [*np.asarray(axis), float(prismatic)]
        at += int(count)
    return "loads", args, pars


DAH = Kind(
    "dAH",
    "III",
    "dA_0k/dq_s · H_k: the factor shared by the m and c elements of (s, k)",
    roles=(Role("dA_ks", ("dA",)), Role("H_k", ("H",))),
    lower=_lower_dAH,
)
M_ELEMENT = Kind(
    "m",
    "III",
    "m_j^sk, eq. (2): inertia element, s <= j (m_j^sk = m_s^jk)",
    roles=(Role("dAH_ks", ("dAH",)), Role("dA_kj", ("dA",))),
    lower=_lower_trace,
)
C_ELEMENT = Kind(
    "c",
    "III",
    "c_ij^sk, eq. (3): centrifugal/Coriolis element, i <= j (c_ij^sk = c_ji^sk)",
    roles=(Role("dAH_ks", ("dAH",)), Role("ddA_kij", ("ddA",))),
    lower=_lower_trace,
)
QG = Kind(
    "QG",
    "III",
    "Q_Gs, eq. (5): generalised gravity force of joint s",
    roles=(Role("dA", ("dA",), many=True), Role("FG", ("FG",), many=True)),
    lower=_lower_QG,
)
QF = Kind(
    "QF",
    "III",
    "Q_Fs, eq. (6): generalised force of the external loads on joint s",
    roles=(
        Role("fext", ("fext",)),
        Role("A_s", ("A",), many=True),  # the coordinate's joint, then its mimics
        Role("dA", ("dA",), many=True),
    ),
    lower=_lower_QF,
)
