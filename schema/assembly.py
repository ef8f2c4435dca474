"""Level IV, assembly: rows [M_s], matrices [C_s], their products with q-dot-dot and q-dot,
Q_s = [M_s]{ddq} + {dq}^T [C_s] {dq} (1) and the drive force Q_Ds = Q_s - Q_Gs - Q_Fs (4).

Assembly kernels are scatter-sums of elements into rows and matrices; their cost is the
additions of elements that land on the same entry.
"""

from __future__ import annotations

import numpy as np

from .nodes import Kind, Ops, Params, Role

__all__ = ["C_MATRIX", "DQCDQ", "MDDQ", "M_ROW", "QD", "Q", "scatter_ops"]


def _scatter(values: np.ndarray, target: np.ndarray, mask: np.ndarray, size: int) -> np.ndarray:
    """Sum the inputs values[:, K] into entries target[:, K]: (N, K, B) -> (N, size, B).

    target and mask are (N, K, 1); done as one matrix product with a 0/1 matrix.
    """
    onehot = (target == np.arange(size)) * mask  # (N, K, size)
    return np.swapaxes(onehot, 1, 2) @ values


def _M(p: Params, m: np.ndarray) -> np.ndarray:
    """[M_s]_j = sum over k of m_j^sk (+ the armature on the diagonal), eq. (2)."""
    n = int(p["dof"].flat[0])
    row = _scatter(m, p["column"], p["mask_m"], n)
    diag = (np.arange(n)[:, None] == p["row"][:, None]) * p["armature"][:, None]
    return row + diag


def _C(p: Params, c: np.ndarray) -> np.ndarray:
    """[C_s]_ij = sum over k of c_ij^sk, filled symmetrically from i <= j, eq. (3)."""
    n = int(p["dof"].flat[0])
    i, j = p["entry"][..., 0, :], p["entry"][..., 1, :]
    upper = _scatter(c, i * n + j, p["mask_c"], n * n)
    lower = _scatter(c, j * n + i, p["mask_c"] * (i != j), n * n)
    return (upper + lower).reshape(len(upper), n, n, -1)


def _Mddq(p: Params, M: np.ndarray, ddq: np.ndarray) -> np.ndarray:
    """[M_s]{ddq}."""
    return (M * ddq).sum(axis=1)


def _dqCdq(p: Params, C: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """{dq}^T [C_s] {dq}, as dq . (C dq)."""
    return (dq * (C * dq[:, None]).sum(axis=2)).sum(axis=1)


def _Q(p: Params, Mddq: np.ndarray, dqCdq: np.ndarray) -> np.ndarray:
    """Q_s = [M_s]{ddq} + {dq}^T [C_s] {dq}, eq. (1)."""
    return Mddq + dqCdq


def _QD(p: Params, Q: np.ndarray, QG: np.ndarray, QF: np.ndarray) -> np.ndarray:
    """Q_Ds = Q_s - Q_Gs - Q_Fs, eq. (4): the drive force, Pinocchio's rnea(q, dq, ddq, fext)."""
    return Q - QG - QF


def scatter_ops(targets: list, extra: int = 0) -> Ops:
    """Additions of a scatter-sum: each input after the first on the same entry, + extras."""
    return Ops(add=len(targets) - len(set(targets)) + extra)


def product_ops(n: int) -> tuple[Ops, Ops]:
    """Cost of [M_s]{ddq} and of {dq}^T [C_s] {dq} (C dq first, then the dot product)."""
    return Ops(mul=n, add=n - 1), Ops(mul=n * n + n, add=n * (n - 1) + n - 1)


M_ROW = Kind(
    "M",
    "IV",
    "[M_s]: row s of the inertia matrix",
    roles=(Role("m", ("m",), many=True),),
    kernel=_M,
    per_input_params=("column",),
)
C_MATRIX = Kind(
    "C",
    "IV",
    "[C_s]: n x n centrifugal and Coriolis matrix of joint s",
    roles=(Role("c", ("c",), many=True),),
    kernel=_C,
    per_input_params=("entry",),
)
MDDQ = Kind(
    "Mddq",
    "IV",
    "[M_s]{ddq}: row times vector",
    roles=(Role("M", ("M",)), Role("ddq", ("ddq",))),
    kernel=_Mddq,
)
DQCDQ = Kind(
    "dqCdq",
    "IV",
    "{dq}^T [C_s] {dq}: the quadratic form",
    roles=(Role("C", ("C",)), Role("dq", ("dq",))),
    kernel=_dqCdq,
)
Q = Kind(
    "Q",
    "IV",
    "Q_s, eq. (1): [M_s]{ddq} + {dq}^T [C_s] {dq}",
    roles=(Role("Mddq", ("Mddq",)), Role("dqCdq", ("dqCdq",))),
    kernel=_Q,
)
QD = Kind(
    "QD",
    "IV",
    "Q_Ds, eq. (4): drive force of joint s, Q_s - Q_Gs - Q_Fs",
    roles=(Role("Q", ("Q",)), Role("QG", ("QG",)), Role("QF", ("QF",))),
    kernel=_QD,
)
