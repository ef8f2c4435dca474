"""Level I, the inertial model: pseudo-inertia matrices H_k and gravity loads F_Gk.

Both are constants of a run (no per-tick input); they are computed once and published once.
The arithmetic is in zendyn.schema.compute.kernels (`inertia`, `gravity`).
"""

from __future__ import annotations

import numpy as np

from .nodes import Kind, Lowered, Node, Role, RowOf

__all__ = ["FG", "H"]


def _lower_H(node: Node, row: RowOf) -> Lowered:
    p = node.params
    pars = [float(p["mass"]), *np.asarray(p["com"]), *np.asarray(p["inertia"]).ravel()]
    return "inertia", [], pars


def _lower_FG(node: Node, row: RowOf) -> Lowered:
    """F_Gk = g~ (m_k c~_k)^T with g~ = (g, 0): tr(F_Gk dA^T) = m_k g . (dA c~_k), eq. (5)."""
    ((H,),) = node.inputs
    return "gravity", [row(H)], [*np.asarray(node.params["gravity"])]


H = Kind(
    "H",
    "I",
    "H_k: 4x4 pseudo-inertia of link k in its own frame (Pinocchio's model.inertias[k])",
    lower=_lower_H,
    constant=True,
)
FG = Kind(
    "FG",
    "I",
    "F_Gk: 4x4 gravity load of link k, g~ (m_k c~_k)^T, for eq. (5)",
    roles=(Role("H", ("H",)),),
    lower=_lower_FG,
    constant=True,
)
