"""Level IV, assembly: rows [M_s], matrices [C_s], their products with q-dot-dot and q-dot,
Q_s = [M_s]{ddq} + {dq}^T [C_s] {dq} (1) and the drive force Q_Ds = Q_s - Q_Gs - Q_Fs (4).

Assembly kernels are scatter-sums of elements into rows and matrices; their cost is the
additions of elements that land on the same entry.
"""

from __future__ import annotations

import itertools

import numpy as np

from .linalg import SHORT
from .nodes import Kind, Ops, Params, Role

__all__ = ["C_MATRIX", "DQCDQ", "MDDQ", "M_ROW", "QD", "Q", "scatter_ops"]


def scatter_rounds(target: np.ndarray, mask: np.ndarray) -> dict[str, np.ndarray]:
    """Index tables to sum inputs into entries `target` (N, K, 1) in rounds.

    In each round every (node, entry) appears at most once, so a fancy-indexed += is exact:
    the sum costs O(K B). Returns flat (node, input, entry) triples ordered by round and
    the rounds' bounds.
    """
    target, valid = target[..., 0], mask[..., 0] > 0
    N, K = target.shape
    rank = np.zeros((N, K), dtype=int)
    for n in range(N):
        seen: dict[int, int] = {}
        for k in np.flatnonzero(valid[n]):
            rank[n, k] = seen.get(int(target[n, k]), 0)
            seen[int(target[n, k])] = rank[n, k] + 1
    rank[~valid] = -1
    nodes, inputs = np.nonzero(valid)
    order = np.argsort(rank[nodes, inputs], kind="stable")
    nodes, inputs = nodes[order], inputs[order]
    bounds = np.searchsorted(rank[nodes, inputs], np.arange(int(rank.max(initial=-1)) + 2))
    onehot = np.zeros((N, int(target.max(initial=0)) + 1, K))
    onehot[nodes, target[nodes, inputs], inputs] = 1.0
    return {
        "sc_node": nodes,
        "sc_input": inputs,
        "sc_entry": target[nodes, inputs],
        "sc_bounds": bounds,
        "sc_onehot": onehot,  # (N, entries, K): the same sum as one matrix product
    }


def _scatter(p: Params, values: np.ndarray, size: int) -> np.ndarray:
    """Sum the inputs values[:, K] (N, K, B) into their entries: (N, size, B).

    For few ticks one matrix product with the 0/1 matrix is fastest; for many, the rounds.
    """
    if values.shape[-1] < SHORT:
        out = np.zeros((values.shape[0], size, values.shape[-1]))
        dense = p["sc_onehot"] @ values
        out[:, : dense.shape[1]] = dense
        return out
    out = np.zeros((values.shape[0], size, values.shape[-1]))
    node, inp, entry, bounds = p["sc_node"], p["sc_input"], p["sc_entry"], p["sc_bounds"]
    for a, b in itertools.pairwise(bounds):
        out[node[a:b], entry[a:b]] += values[node[a:b], inp[a:b]]
    return out


def _M(p: Params, m: np.ndarray) -> np.ndarray:
    """[M_s]_j = sum over k of m_j^sk (+ the armature on the diagonal), eq. (2)."""
    n = int(p["dof"].flat[0])
    diag = (np.arange(n)[:, None] == p["row"][:, None]) * p["armature"][:, None]
    return _scatter(p, m, n) + diag


def _C(p: Params, c: np.ndarray) -> np.ndarray:
    """[C_s]_ij = sum over k of c_ij^sk, filled symmetrically from i <= j, eq. (3)."""
    n = int(p["dof"].flat[0])
    upper = _scatter(p, c, n * n).reshape(len(c), n, n, -1)
    strictly_lower = np.tri(n, n, -1)[:, :, None]
    return upper + np.swapaxes(upper, 1, 2) * strictly_lower


def _Mddq(p: Params, M: np.ndarray, ddq: np.ndarray) -> np.ndarray:
    """[M_s]{ddq}."""
    return (M * ddq).sum(axis=1)


def _dqCdq(p: Params, C: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """{dq}^T [C_s] {dq}, as dq . (C dq)."""
    return (dq * (C * dq[:, None]).sum(axis=2)).sum(axis=1)


def _Q(p: Params, Mddq: np.ndarray, dqCdq: np.ndarray) -> np.ndarray:
    """Q_s = [M_s]{ddq} + {dq}^T [C_s] {dq}, eq. (1)."""
    return Mddq + dqCdq


def _QD(p: Params, Q: np.ndarray, QG: np.ndarray, QF: np.ndarray, extra: np.ndarray) -> np.ndarray:
    """Q_Ds = Q_s - Q_Gs - Q_Fs, eq. (4): the drive force, Pinocchio's rnea(q, dq, ddq, fext),
    plus the drive terms extensions add (extra: (N, K, B), zero-padded)."""
    return Q - QG - QF + extra.sum(axis=1)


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
    prepare=lambda p: scatter_rounds(p["column"], p["mask_m"]),
)
C_MATRIX = Kind(
    "C",
    "IV",
    "[C_s]: n x n centrifugal and Coriolis matrix of joint s",
    roles=(Role("c", ("c",), many=True),),
    kernel=_C,
    per_input_params=("entry",),
    prepare=lambda p: scatter_rounds(
        p["entry"][..., 0, :] * int(p["dof"].flat[0]) + p["entry"][..., 1, :], p["mask_c"]
    ),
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
    roles=(
        Role("Q", ("Q",)),
        Role("QG", ("QG",)),
        Role("QF", ("QF",)),
        Role("extra", ("*",), many=True),  # drive terms of extensions (one kind)
    ),
    kernel=_QD,
)
