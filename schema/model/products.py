"""Element granularity: the level-IV products as the paper's information graphs (Figs. 8–10).

With `granularity = "element"`, [M_s]{q̈} and {q̇}ᵀ[C_s]{q̇} are not one object each but one
object per scalar product and a cascade (pairwise tree) of adders:

    Mp/s/j   = [M_s]_j · q̈_j                      then Ms1/s/*, Ms2/s/*, … to Ms<L>/s/1
    Cp/s/i/j = [C_s]_ij · q̇_j                     then Cs1/s/i/*, … to Cs<L>/s/i/1 = (C_s q̇)_i
    qp/s/i   = q̇_i · (C_s q̇)_i                    then qs1/s/*, … to qs<L>/s/1

with L = max(1, ceil(log2 n)) adder levels (a pair, or a single carried term, per adder).
Q_s then reads Ms<L>/s/1 and qs<L>/s/1. The results are the node schema's to rounding;
the emerged levels deepen by 2L + 1 along the {q̇}ᵀ[C_s]{q̇} path.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from .assembly import lower_Q, signed_sum
from .nodes import Kind, Lowered, Node, NodeId, Role, RowOf

if TYPE_CHECKING:
    from .build import Schema

__all__ = ["GRANULARITIES", "cascade", "cascade_levels", "element_kinds", "quadratic_form"]

GRANULARITIES = ("node", "element")


def cascade_levels(n: int) -> int:
    """Adder levels of a cascade over n terms (at least one: a single term is carried)."""
    return max(1, math.ceil(math.log2(n))) if n > 1 else 1


def _lower_row_product(node: Node, row: RowOf) -> Lowered:
    """[M_s]_j q̈_j."""
    (M,), (ddq,) = node.inputs
    j = int(node.params["col"])
    return "dot", [1, row(M) + j, row(ddq) + j], []


def _lower_entry_product(node: Node, row: RowOf) -> Lowered:
    """[C_s]_ij q̇_j."""
    (C,), (dq,) = node.inputs
    i, j, n = int(node.params["row"]), int(node.params["col"]), int(node.params["dof"])
    return "dot", [1, row(C) + i * n + j, row(dq) + j], []


def _lower_form_product(node: Node, row: RowOf) -> Lowered:
    """q̇_i ([C_s]{q̇})_i."""
    (Cdq,), (dq,) = node.inputs
    return "dot", [1, row(Cdq), row(dq) + int(node.params["row"])], []


def _lower_sum(node: Node, row: RowOf) -> Lowered:
    """One adder: its one or two terms summed."""
    (terms,) = node.inputs
    args, pars = signed_sum([(row(t), 1.0) for t in terms])
    return "linear", [1, *args], pars


def _adders(prefix: str, first: str, levels: int, what: str) -> list[Kind]:
    kinds, below = [], first
    for level in range(1, levels + 1):
        kinds.append(Kind(
            f"{prefix}{level}", "IV", f"{what}: cascade level {level} of {levels}",
            roles=(Role("terms", (below,), many=True),), lower=_lower_sum,
        ))  # fmt: skip
        below = kinds[-1].name
    return kinds


@functools.cache
def element_kinds(n: int) -> dict[str, Kind]:
    """The element kinds for an n-joint robot, by name (and "Q", reading the cascades)."""
    levels = cascade_levels(n)
    products = [
        Kind("Mp", "IV", "[M_s]_j q̈_j: one product of [M_s]{q̈}",
             roles=(Role("M", ("M",)), Role("ddq", ("ddq",))), lower=_lower_row_product),
        Kind("Cp", "IV", "[C_s]_ij q̇_j: one product of [C_s]{q̇}",
             roles=(Role("C", ("C",)), Role("dq", ("dq",))), lower=_lower_entry_product),
    ]  # fmt: skip
    m_sums = _adders("Ms", "Mp", levels, "[M_s]{q̈}")
    c_sums = _adders("Cs", "Cp", levels, "([C_s]{q̇})_i")
    form = Kind("qp", "IV", "q̇_i ([C_s]{q̇})_i: one product of {q̇}ᵀ[C_s]{q̇}",
                roles=(Role("Cdq", (c_sums[-1].name,)), Role("dq", ("dq",))),
                lower=_lower_form_product)  # fmt: skip
    q_sums = _adders("qs", "qp", levels, "{q̇}ᵀ[C_s]{q̇}")
    q = Kind(
        "Q", "IV", "Q_s, eq. (1), from the cascades' roots",
        roles=(Role("Mddq", (m_sums[-1].name,)), Role("dqCdq", (q_sums[-1].name,))),
        lower=lower_Q,
    )  # fmt: skip
    return {k.name: k for k in [*products, *m_sums, *c_sums, form, *q_sums, q]}


def cascade(
    add: Callable[..., NodeId], kinds: dict[str, Kind], prefix: str, index: tuple[int, ...],
    terms: list[NodeId],
) -> NodeId:  # fmt: skip
    """Add the adders of one cascade over `terms` (node ids `<prefix><level>/index/k`)
    with the builder's `add`; returns the root."""
    for level in range(1, cascade_levels(len(terms)) + 1):
        kind = kinds[f"{prefix}{level}"]
        pairs = [terms[k : k + 2] for k in range(0, len(terms), 2)]
        terms = [add(kind, (*index, at + 1), [pair], ()) for at, pair in enumerate(pairs)]
    return terms[0]


def quadratic_form(schema: Schema, s: int) -> NodeId:
    """The node holding {q̇}ᵀ[C_s]{q̇} at the schema's granularity."""
    if schema.granularity == "element":
        return NodeId(f"qs{cascade_levels(schema.n)}", (s, 1))
    return NodeId("dqCdq", (s,))
