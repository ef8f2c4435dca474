"""The vocabulary of the object schema: node ids, kinds, roles, operation counts, nodes.

A `Kind` is a class of object of the paper (H, A, dA, m, c, ...) and how its nodes are
computed; a `Node` is one object of the schema: a kind, its indices, its typed inputs and
its per-node constants. References between nodes are `NodeId`s, never loose strings.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

__all__ = [
    "PAPER_LEVELS",
    "Kind",
    "Lowered",
    "Node",
    "NodeId",
    "Ops",
    "Params",
    "Role",
    "RowOf",
    "frozen_params",
]

PAPER_LEVELS = ("0", "I", "II", "III", "IV")

Params = Mapping[str, np.ndarray]
Kernel = Callable[..., np.ndarray]
RowOf = Callable[["NodeId"], int]  # a node's first row in a plan's buffer
Lowered = tuple[str, list[int], list[float]]  # a compiled kernel's name, its rows, constants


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
    """A class of schema objects: its paper level, output shape rule, roles and computation.

    A built-in kind is `lower`ed: `lower(node, row)` gives the compiled kernel of
    zendyn.schema.compute.kernels that computes the node, the rows it reads (`row(node_id)` is a
    node's first row in the plan's buffer) and its constants. An extension's kind has a
    `kernel(params, *inputs)` instead, pure and batched: nodes on the first axis, ticks on
    the last. Each input is (N, *shape, B) for a single role, or (N, K, *shape, B) for a
    `many` role (padded with zeros, with a `mask_<role>` param of shape (N, K, 1)); params
    are stacked over the nodes as (N, *pshape, 1), per-input ones as (N, K, *pshape, 1).
    It returns (N, *shape, B). A kind with neither is a source, given per tick. Constant
    kinds (H, FG, base) are evaluated once per run.
    """

    name: str
    paper_level: str
    doc: str
    roles: tuple[Role, ...] = ()
    kernel: Kernel | None = None  # an extension's batched numpy kernel
    constant: bool = False
    per_input_params: tuple[str, ...] = ()  # params listed per input of the many role
    lower: Callable[[Node, RowOf], Lowered] | None = None  # a built-in kind's compiled kernel

    def __post_init__(self) -> None:
        assert self.paper_level in PAPER_LEVELS, self.paper_level

    @property
    def computed(self) -> bool:
        """True for a kind whose nodes are computed (not a source)."""
        return self.lower is not None or self.kernel is not None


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
