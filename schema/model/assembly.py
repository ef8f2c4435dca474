"""Level IV, assembly: rows [M_s], matrices [C_s], their products with q-dot-dot and q-dot,
Q_s = [M_s]{ddq} + {dq}^T [C_s] {dq} (1) and the drive force Q_Ds = Q_s - Q_Gs - Q_Fs (4).

Assembly is scatter-sums of elements into rows and matrices: an entry costs the additions
of the elements that land on it. The arithmetic is in zendyn.schema.compute.kernels (`linear`,
`dot`, `quadratic`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .nodes import Kind, Lowered, Node, Role, RowOf

__all__ = ["C_MATRIX", "DQCDQ", "MDDQ", "M_ROW", "QD", "Q", "c_pattern", "signed_sum"]


def signed_sum(terms: Sequence[tuple[int, float]], const: float = 0.0) -> tuple[list, list]:
    """One entry of a `linear` node: (args, pars) for const + sum of sign * V[row]."""
    return [len(terms), *(r for r, _ in terms)], [const, *(s for _, s in terms)]


def _linear(entries: Sequence[tuple[list, list]]) -> Lowered:
    args, pars = [len(entries)], []
    for a, p in entries:
        args += a
        pars += p
    return "linear", args, pars


def _lower_M(node: Node, row: RowOf) -> Lowered:
    """[M_s]_j = sum over k of m_j^sk (+ the armature on the diagonal), eq. (2); an element
    counts twice where both its joints follow one coordinate (a mimic joint)."""
    (m,) = node.inputs
    columns = [int(c) for c in np.asarray(node.params["column"])]
    weights = [int(w) for w in np.asarray(node.params["weight"])]
    n, s = int(node.params["dof"]), int(node.params["row"])
    arm = float(node.params["armature"])
    terms: list[list[tuple[int, float]]] = [[] for _ in range(n)]
    for i, c, w in zip(m, columns, weights, strict=True):
        terms[c] += [(row(i), 1.0)] * w  # the `linear` kernel adds +-1 terms
    return _linear([signed_sum(terms[e], arm if e == s else 0.0) for e in range(n)])


def _lower_C(node: Node, row: RowOf) -> Lowered:
    """[C_s]_ij = sum over k of c_ij^sk for i <= j; the lower triangle copies the upper (an
    element of two joints that follow one coordinate counts twice on its diagonal). Only the
    entries some element reaches are computed: a tree's [C_s] is mostly zeros."""
    (c,) = node.inputs
    n = int(node.params["dof"])
    entries = [tuple(int(x) for x in e) for e in np.asarray(node.params["entry"]).reshape(-1, 2)]
    weights = [int(w) for w in np.asarray(node.params["weight"])]
    upper: dict[tuple[int, ...], list[int]] = {}
    for x, e, w in zip(c, entries, weights, strict=True):
        upper.setdefault(e, []).extend([row(x)] * w)
    args = [n, len(upper)]
    for (i, j), rows in sorted(upper.items()):
        args += [i, j, len(rows), *rows]
    return "symmetric", args, []


def c_pattern(entries: np.ndarray) -> np.ndarray:
    """The entries (i, j) of [C_s] that can be non-zero, both triangles, sorted: from the
    upper entries its elements land on."""
    upper = {tuple(int(x) for x in e) for e in np.asarray(entries).reshape(-1, 2)}
    both = upper | {(j, i) for i, j in upper}
    return np.array(sorted(both), dtype=int).reshape(-1, 2)


def _lower_Mddq(node: Node, row: RowOf) -> Lowered:
    """[M_s]{ddq}."""
    (M,), (ddq,) = node.inputs
    n = int(node.params["dof"])
    return "dot", [n, *(r for j in range(n) for r in (row(M) + j, row(ddq) + j))], []


def _lower_dqCdq(node: Node, row: RowOf) -> Lowered:
    """{dq}^T [C_s] {dq}, as dq . (C dq) over the entries of [C_s] that can be non-zero."""
    (C,), (dq,) = node.inputs
    pattern = np.asarray(node.params["pattern"]).reshape(-1, 2)
    args = [row(C), row(dq), int(node.params["dof"]), len(set(pattern[:, 0].tolist()))]
    for i in sorted(set(pattern[:, 0].tolist())):
        columns = pattern[pattern[:, 0] == i, 1].tolist()
        args += [i, len(columns), *columns]
    return "quadratic", args, []


def lower_Q(node: Node, row: RowOf) -> Lowered:
    """Q_s = [M_s]{ddq} + {dq}^T [C_s] {dq}, eq. (1)."""
    (mddq,), (dqcdq,) = node.inputs
    return _linear([signed_sum([(row(mddq), 1.0), (row(dqcdq), 1.0)])])


def _lower_QD(node: Node, row: RowOf) -> Lowered:
    """Q_Ds = Q_s - Q_Gs - Q_Fs, eq. (4): the drive force, Pinocchio's rnea(q, dq, ddq, fext),
    plus the drive terms extensions add."""
    (Q,), (QG,), (QF,), extra = node.inputs
    terms = [(row(Q), 1.0), (row(QG), -1.0), (row(QF), -1.0), *((row(e), 1.0) for e in extra)]
    return _linear([signed_sum(terms)])


M_ROW = Kind(
    "M",
    "IV",
    "[M_s]: row s of the inertia matrix",
    roles=(Role("m", ("m",), many=True),),
    lower=_lower_M,
)
C_MATRIX = Kind(
    "C",
    "IV",
    "[C_s]: n x n centrifugal and Coriolis matrix of joint s",
    roles=(Role("c", ("c",), many=True),),
    lower=_lower_C,
)
MDDQ = Kind(
    "Mddq",
    "IV",
    "[M_s]{ddq}: row times vector",
    roles=(Role("M", ("M",)), Role("ddq", ("ddq",))),
    lower=_lower_Mddq,
)
DQCDQ = Kind(
    "dqCdq",
    "IV",
    "{dq}^T [C_s] {dq}: the quadratic form",
    roles=(Role("C", ("C",)), Role("dq", ("dq",))),
    lower=_lower_dqCdq,
)
Q = Kind(
    "Q",
    "IV",
    "Q_s, eq. (1): [M_s]{ddq} + {dq}^T [C_s] {dq}",
    roles=(Role("Mddq", ("Mddq",)), Role("dqCdq", ("dqCdq",))),
    lower=lower_Q,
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
    lower=_lower_QD,
)
