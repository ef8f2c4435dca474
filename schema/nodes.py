"""The vocabulary of the object schema: node ids, kinds, roles, operation counts, nodes.

A `Kind` is a class of object of the paper (H, A, dA, m, c, ...) with a batched kernel;
a `Node` is one object of the schema: a kind, its indices, its typed inputs and its
per-node constants. References between nodes are `NodeId`s, never loose strings.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

__all__ = ["PAPER_LEVELS", "Kind", "Node", "NodeId", "Ops", "Params", "Role", "frozen_params"]

PAPER_LEVELS = ("0", "I", "II", "III", "IV")

Params = Mapping[str, np.ndarray]
Kernel = Callable[..., np.ndarray]


@dataclass(frozen=True, order=True)
class NodeId:
    """A typed reference to a node: its kind and its indices (1-based, paper order)."""

    kind: str
    index: tuple[int, ...] = ()

    def key(self, run: str) -> str:
        """The node's Zenoh key expression `zendyn/<run>/<kind>/<indices>`."""
        return "/".join(["zendyn", run, self.kind, *map(str, self.index)])

    def __str__(self) -> str:
        return "/".join([self.kind, *map(str, self.index)])

    @classmethod
    def parse(cls, text: str) -> NodeId:
        """The inverse of `str`: 'dA/3/2' -> NodeId('dA', (3, 2))."""
        kind, *index = text.split("/")
        try:
            return cls(kind, tuple(int(i) for i in index))
        except ValueError:
            msg = f"{text!r} is not a node id (kind/indices, e.g. dA/3/2)"
            raise ValueError(msg) from None


@dataclass(frozen=True)
class Ops:
    """Scalar operations of one node per tick: multiplications and additions."""

    mul: int = 0
    add: int = 0

    def __add__(self, other: Ops) -> Ops:
        return Ops(self.mul + other.mul, self.add + other.add)

    def __mul__(self, times: int) -> Ops:
        return Ops(self.mul * times, self.add * times)

    @property
    def total(self) -> int:
        return self.mul + self.add


@dataclass(frozen=True)
class Role:
    """One input slot of a kind: the kinds it may read and whether it takes a variable list."""

    name: str
    kinds: tuple[str, ...]
    many: bool = False


@dataclass(frozen=True)
class Kind:
    """A class of schema objects: its paper level, output shape rule, roles and kernel.

    `kernel(params, *inputs)` is pure and batched: nodes on the first axis, ticks on the
    last, so every elementwise step runs over contiguous tick vectors. Each input is
    (N, *shape, B) for a single role, or (N, K, *shape, B) for a `many` role (padded with
    zeros, with a `mask_<role>` param of shape (N, K, 1)); params are stacked over the nodes
    as (N, *pshape, 1), per-input ones as (N, K, *pshape, 1). It returns (N, *shape, B).
    Constant kinds (H, FG, base) are evaluated once per run with B = 1.
    """

    name: str
    paper_level: str
    doc: str
    roles: tuple[Role, ...] = ()
    kernel: Kernel | None = None  # None: a source, its values are given per tick
    constant: bool = False
    per_input_params: tuple[str, ...] = ()  # params listed per input of the many role
    # Derived constants of a group, computed once from its stacked params (e.g. index tables)
    prepare: Callable[[Params], dict[str, np.ndarray]] | None = None
    # Nodes with equal split keys are evaluated as one group (so inputs are views); None:
    # all nodes of the kind together.
    split_by: Callable[[NodeId], Hashable] | None = None

    def __post_init__(self) -> None:
        assert self.paper_level in PAPER_LEVELS, self.paper_level


@dataclass(frozen=True, eq=False)
class Node:
    """One object of the schema. `inputs[r]` lists the node ids feeding role r of its kind."""

    id: NodeId
    kind: Kind
    inputs: tuple[tuple[NodeId, ...], ...]
    shape: tuple[int, ...]
    ops: Ops
    depth: int
    params: Params = field(default_factory=lambda: MappingProxyType({}))

    @property
    def paper_level(self) -> str:
        return self.kind.paper_level

    def input_ids(self) -> tuple[NodeId, ...]:
        """All input node ids, role by role."""
        return tuple(i for role in self.inputs for i in role)


def frozen_params(**params: Any) -> Params:
    """Read-only numpy params for a node."""
    out = {}
    for name, value in params.items():
        arr = np.array(value)
        arr.setflags(write=False)
        out[name] = arr
    return MappingProxyType(out)
