"""Level 0, initialisation: the per-tick inputs q, dq, ddq, fext and the base frame.

External loads `fext` are one row (f, mu) per link k: a force f and a moment mu, both in
the base frame, applied at the origin of link k's frame.
"""

from __future__ import annotations

import numpy as np

from .nodes import Kind, Lowered, Node, RowOf

__all__ = ["BASE", "DDQ", "DQ", "FEXT", "SOURCES", "Q"]


def _lower_base(node: Node, row: RowOf) -> Lowered:
    return "constant", [], [*np.asarray(node.params["placement"], dtype=float).ravel()]


Q = Kind("q", "0", "{q}: generalised coordinates, one per joint (rad or m)")
DQ = Kind("dq", "0", "{dq}: generalised speeds")
DDQ = Kind("ddq", "0", "{ddq}: generalised accelerations")
FEXT = Kind("fext", "0", "external loads (f, mu) per link, base frame, at the link origin")
BASE = Kind(
    "base",
    "0",
    "A_00: the base frame in the world (identity by default)",
    lower=_lower_base,
    constant=True,
)
SOURCES = (Q, DQ, DDQ, FEXT)
