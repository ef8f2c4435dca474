"""Level III, the elements: m_j^sk (2), c_ij^sk (3), Q_Gs (5) and Q_Fs (6).

Every element is a trace tr(X Y^T) = sum(X * Y) of two 4x4 objects whose last rows are
zero (stored as their 3x4 top rows), so it costs 12 multiplications and 11 additions.
The product dA_0k/dq_s · H_k is shared by every m and c element of (s, k), so it is an
object of its own (`dAH`).
Symmetries used: m_j^sk = m_s^jk (only s <= j exists) and c_ij^sk = c_ji^sk (only i <= j).
"""

from __future__ import annotations

import numpy as np

from .linalg import ROTATE_OPS, matmul, rotate
from .nodes import Kind, Ops, Params, Role

__all__ = ["C_ELEMENT", "DAH", "M_ELEMENT", "QF", "QG", "TRACE_OPS", "QF_ops", "QG_ops"]

TRACE_OPS = Ops(mul=12, add=11)
DAH_OPS = Ops(mul=48, add=36)  # (3x4) @ (4x4)


def _trace(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """tr(X Y^T) over the three non-zero rows: (..., >=3, 4, T) x2 -> (..., T)."""
    return np.einsum("...ijt,...ijt->...t", X[..., :3, :, :], Y[..., :3, :, :])


def _dAH(p: Params, dA_ks: np.ndarray, H_k: np.ndarray) -> np.ndarray:
    """dA_0k/dq_s · H_k, shared by eqs. (2) and (3): (3, 4) @ (4, 4) -> (3, 4)."""
    return matmul(dA_ks, H_k)


def _m(p: Params, dAH_ks: np.ndarray, dA_kj: np.ndarray) -> np.ndarray:
    """m_j^sk = tr(dA_0k/dq_s · H_k · dA_0k^T/dq_j), eq. (2)."""
    return _trace(dAH_ks, dA_kj)


def _c(p: Params, dAH_ks: np.ndarray, ddA_kij: np.ndarray) -> np.ndarray:
    """c_ij^sk = tr(dA_0k/dq_s · H_k · d2A_0k^T/dq_i dq_j), eq. (3)."""
    return _trace(dAH_ks, ddA_kij)


def _QG(p: Params, dA: np.ndarray, FG: np.ndarray) -> np.ndarray:
    """Q_Gs = sum over k >= s of tr(F_Gk · dA_0k^T/dq_s), eq. (5): -rnea(q, 0, 0)_s."""
    return _trace(FG, dA).sum(axis=1)


def QG_ops(terms: int) -> Ops:
    return TRACE_OPS * terms + Ops(add=terms - 1)


def _QF(p: Params, fext: np.ndarray, A_s: np.ndarray, dA: np.ndarray) -> np.ndarray:
    """Q_Fs = sum over k >= s of tr(F_Rk dA_0k^T/dq_s + F_Mk,s A_0s^T), eq. (6).

    With F_Rk = (f_k, 0)(0, 0, 0, 1)^T the first trace is f_k . dp_k/dq_s; with
    F_Mk,s = (mu_k, 0)(a_s, 0)^T the second is mu_k . R_0s a_s (zero for prismatic s).
    """
    link = p["link"][..., 0]  # (N, K): the link each input dA belongs to
    rows = 0 if len(fext) == 1 else np.arange(len(fext))[:, None]
    loads = fext[rows, link]  # (N, K, 6, B)
    loads = loads * p["mask_dA"][..., None]
    force = (loads[:, :, :3] * dA[:, :, :, 3]).sum(axis=(1, 2))
    moment = (loads[:, :, 3:].sum(axis=1) * rotate(A_s, p["axis"])).sum(axis=1)
    return force + np.where(p["prismatic"], 0.0, moment)


def QF_ops(terms: int, prismatic: bool) -> Ops:
    force = Ops(mul=3, add=2) * terms + Ops(add=terms - 1)
    moment = Ops() if prismatic else ROTATE_OPS + Ops(mul=3, add=3 * (terms - 1) + 2 + 1)
    return force + moment


DAH = Kind(
    "dAH",
    "III",
    "dA_0k/dq_s · H_k: the factor shared by the m and c elements of (s, k)",
    roles=(Role("dA_ks", ("dA",)), Role("H_k", ("H",))),
    kernel=_dAH,
)
M_ELEMENT = Kind(
    "m",
    "III",
    "m_j^sk, eq. (2): inertia element, s <= j (m_j^sk = m_s^jk)",
    roles=(Role("dAH_ks", ("dAH",)), Role("dA_kj", ("dA",))),
    kernel=_m,
    split_by=lambda node: (node.index[0], node.index[-1]),  # per (s, k): one dAH, a dA run
)
C_ELEMENT = Kind(
    "c",
    "III",
    "c_ij^sk, eq. (3): centrifugal/Coriolis element, i <= j (c_ij^sk = c_ji^sk)",
    roles=(Role("dAH_ks", ("dAH",)), Role("ddA_kij", ("ddA",))),
    kernel=_c,
    split_by=lambda node: (node.index[0], node.index[-1]),  # per (s, k): one dAH, a ddA run
)
QG = Kind(
    "QG",
    "III",
    "Q_Gs, eq. (5): generalised gravity force of joint s",
    roles=(Role("dA", ("dA",), many=True), Role("FG", ("FG",), many=True)),
    kernel=_QG,
)
QF = Kind(
    "QF",
    "III",
    "Q_Fs, eq. (6): generalised force of the external loads on joint s",
    roles=(Role("fext", ("fext",)), Role("A_s", ("A",)), Role("dA", ("dA",), many=True)),
    kernel=_QF,
    per_input_params=("link",),
)
