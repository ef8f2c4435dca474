"""Operation counts taken from the kernels themselves: an instrumented evaluation of a tick.

Each built-in node's kernel (zendyn.schema.compute.kernels) runs once, uncompiled, on numbers that
count every multiplication and every addition or subtraction done with them; what one node
does is its `Ops`. So the counts behind the schema's tables, placements and analytics are
the compiled code's own, not formulas kept beside it. Sines, cosines and sign changes are
not counted, nor are constants (H_k, F_Gk, the base frame), computed once per run.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from ..model.nodes import Node, NodeId, Ops
from .kernels import PYTHON_KERNELS, SCRATCH_ROWS

__all__ = ["Counted", "count_ops"]


class _Tally:
    mul = 0
    add = 0


class Counted:
    """A float that counts the arithmetic done with it (in one shared tally)."""

    __slots__ = ("value",)
    tally = _Tally()

    def __init__(self, value: float) -> None:
        self.value = float(value)

    @staticmethod
    def _of(x: object) -> float:
        return x.value if isinstance(x, Counted) else float(x)  # type: ignore[arg-type]

    def __mul__(self, other: object) -> Counted:
        Counted.tally.mul += 1
        return Counted(self.value * Counted._of(other))

    __rmul__ = __mul__

    def __add__(self, other: object) -> Counted:
        Counted.tally.add += 1
        return Counted(self.value + Counted._of(other))

    __radd__ = __add__

    def __sub__(self, other: object) -> Counted:
        Counted.tally.add += 1
        return Counted(self.value - Counted._of(other))

    def __rsub__(self, other: object) -> Counted:
        Counted.tally.add += 1
        return Counted(Counted._of(other) - self.value)

    def __neg__(self) -> Counted:
        return Counted(-self.value)

    def sin(self) -> Counted:
        return Counted(np.sin(self.value))

    def cos(self) -> Counted:
        return Counted(np.cos(self.value))


Lowered = tuple[str, list[int], list[float]]
RowOf = Callable[[NodeId], int]


def _signature(node: Node) -> tuple:
    """What a node's kernel does depends on its kind, its inputs' count per role and its
    params, never on where its values lie (no kernel branches on a row or a value): nodes
    alike count alike, so each signature is counted once (a hundred-joint tree has 60,000
    m and c elements and a few signatures of them)."""
    params = tuple((k, v.shape, v.tobytes()) for k, v in sorted(node.params.items()))
    return node.kind.name, tuple(len(ids) for ids in node.inputs), params


def count_ops(nodes: Sequence[Node]) -> dict[NodeId, Ops]:
    """Per computed per-tick node, the multiplications and additions its kernel does for
    one tick, measured by running it on counting numbers."""
    rows: dict[NodeId, int] = {}
    total = 0
    for node in nodes:
        rows[node.id] = total
        total += int(np.prod(node.shape, dtype=np.int64))
    V = np.full((total, 1), Counted(0.1), dtype=object)  # immutable: one object will do
    S = np.full((SCRATCH_ROWS, 1), Counted(0.1), dtype=object)
    kernels = {name: fn for name, fn, _ in PYTHON_KERNELS}
    out: dict[NodeId, Ops] = {}
    counted: dict[tuple, Ops] = {}
    tally = Counted.tally
    for node in nodes:
        if node.kind.lower is None or node.kind.constant:
            continue
        key = _signature(node)
        if key not in counted:
            op, args, pars = node.kind.lower(node, rows.__getitem__)
            a = np.asarray(args, dtype=np.int64)
            p = np.asarray(pars, dtype=float)
            before = (tally.mul, tally.add)
            kernels[op](V, 0, 1, rows[node.id], a, 0, p, 0, S)
            counted[key] = Ops(tally.mul - before[0], tally.add - before[1])
        out[node.id] = counted[key]
    return out
