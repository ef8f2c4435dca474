"""Build the object schema from a robot: "the dynamic model is an instruction for assembling
its object schema".

`build_schema` creates only the non-zero objects: a derivative of A_0k exists only for
joints on the path from the base to link k, and m, c, QG and QF elements only where k is at
or beyond every differentiated joint. Each node's depth is computed from its inputs
(inputs are always created before their consumers), never declared; its scalar
operations per tick are counted from its compiled kernel (zendyn.schema.compute.counting).
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from ..compute.counting import count_ops
from ..errors import InputError
from ..notice import stderr, told_if_slow
from . import assembly, elements, geometry, inertia, inputs, products
from .nodes import Kind, Node, NodeId, Ops, frozen_params
from .robot import Robot

__all__ = ["DEFAULT_GRAVITY", "Extension", "Schema", "SchemaBuilder", "build_schema"]

DEFAULT_GRAVITY = (0.0, 0.0, -9.81)
BUILD_NOTICE_S = 2.0  # say that the schema is being built if it takes longer than this


@dataclass(frozen=True)
class Extension:
    """A user's addition to the schema, by reference so that any worker can rebuild it.

    `ref` is "module:function"; the function is called as `function(builder, robot,
    **params)`, adds nodes with `builder.add(...)` and returns, per joint s (1-based), the
    ids of scalar nodes whose values the drive must supply in addition:
    Q_Ds = Q_s - Q_Gs - Q_Fs + sum of them (friction, for example).
    """

    ref: str
    params: Mapping[str, Any] = field(default_factory=dict)

    def resolve(self) -> Callable[..., Mapping[int, Sequence[NodeId]]]:
        """The extension's function; raises `InputError` if it cannot be imported."""
        module, sep, name = self.ref.partition(":")
        if not sep:
            msg = f"extension {self.ref!r}: expected 'module:function'"
            raise InputError(msg)
        try:
            function = getattr(importlib.import_module(module), name)
        except (ImportError, AttributeError) as exc:
            msg = f"extension {self.ref!r} cannot be loaded: {exc}"
            raise InputError(msg) from None
        return function  # type: ignore[no-any-return]


@dataclass(frozen=True, eq=False)
class Schema:
    """The constant DAG of one robot's dynamic model; nothing mutates it after building.

    `nodes` is in a topological order (every input before its consumer).
    """

    robot: Robot
    gravity: np.ndarray
    nodes: tuple[Node, ...]
    by_id: MappingProxyType[NodeId, Node]
    extensions: tuple[Extension, ...] = ()
    granularity: str = "node"  # or "element": level IV's products as information graphs
    build_seconds: float = 0.0  # how long `build_schema` took

    @property
    def n(self) -> int:
        return self.robot.n

    def node(self, node_id: NodeId) -> Node:
        return self.by_id[node_id]

    def kinds(self) -> dict[str, Kind]:
        """Kind name -> kind, in the order the kinds first appear."""
        return {node.kind.name: node.kind for node in self.nodes}

    def counts(self) -> dict[str, int]:
        """Kind name -> number of nodes."""
        return dict(Counter(node.kind.name for node in self.nodes))

    def ops(self) -> Ops:
        """Scalar operations per tick of the whole schema (constants count zero)."""
        return sum((node.ops for node in self.nodes if not node.kind.constant), Ops())

    def depth(self) -> int:
        return max(node.depth for node in self.nodes)

    def consumers(self) -> Mapping[NodeId, tuple[NodeId, ...]]:
        """Node id -> ids of the nodes that read it (worked out once: placements and the
        model ask for it per worker)."""
        return self._consumers

    @functools.cached_property
    def _consumers(self) -> Mapping[NodeId, tuple[NodeId, ...]]:
        out: dict[NodeId, list[NodeId]] = {node.id: [] for node in self.nodes}
        for node in self.nodes:
            for src in node.input_ids():
                out[src].append(node.id)
        return MappingProxyType({i: tuple(readers) for i, readers in out.items()})


class SchemaBuilder:
    """Collects nodes in creation order and computes each node's depth from its inputs.

    Extensions receive it to add nodes of their own kinds (see `Extension`).
    """

    def __init__(self) -> None:
        self.nodes: dict[NodeId, Node] = {}

    def add(
        self,
        kind: Kind,
        index: tuple[int, ...],
        inputs: Sequence[Sequence[NodeId]],
        shape: tuple[int, ...],
        ops: Ops = Ops(),  # noqa: B008 - Ops is frozen
        **params: Any,
    ) -> NodeId:
        node_id = NodeId(kind.name, index)
        roles = tuple(tuple(ids) for ids in inputs)
        if len(roles) != len(kind.roles):
            want = len(kind.roles)
            msg = f"{node_id}: {len(roles)} input roles given, kind {kind.name} has {want}"
            raise InputError(msg)
        for role, ids in zip(kind.roles, roles, strict=True):
            if not role.many and len(ids) != 1:
                msg = f"{node_id}: role {role.name} takes one input, got {len(ids)}"
                raise InputError(msg)
            for src in ids:
                if src not in self.nodes or not ({src.kind, "*"} & set(role.kinds)):
                    msg = f"{node_id}: input {src} of role {role.name} is not a known {role.kinds}"
                    raise InputError(msg)
        depth = 1 + max((self.nodes[i].depth for ids in roles for i in ids), default=-1)
        self.nodes[node_id] = Node(node_id, kind, roles, shape, ops, depth, frozen_params(**params))
        return node_id


def _geometry(b: SchemaBuilder, robot: Robot) -> None:
    """Level II: A_0k along the tree, dA for each support joint, ddA for each pair i <= j.

    A mimic joint s (value g_s q + o) enters A_0s through its own coordinate's value, and
    its derivatives as g_s W_s: dA and ddA take its axis times g_s (the chain rule), so every
    element built on them is already in the independent coordinates."""
    q = NodeId("q")
    for k in range(1, robot.links + 1):
        parent = robot.parents[k - 1]
        pri = bool(robot.prismatic[k - 1])
        b.add(
            geometry.A, (k,), [[NodeId("A", (parent,)) if parent else NodeId("base")], [q]],
            (4, 4), placement=robot.placements[k - 1], axis=robot.axes[k - 1], prismatic=pri,
            joint=int(robot.coordinate[k - 1]), multiplier=float(robot.multiplier[k - 1]),
            offset=float(robot.offset[k - 1]),
        )  # fmt: skip
    for k in range(1, robot.links + 1):
        for s in robot.supports(k):
            pri = bool(robot.prismatic[s - 1])
            b.add(
                geometry.DA, (k, s), [[NodeId("A", (s,))], [NodeId("A", (k,))]], (3, 4),
                axis=_chain_axis(robot, s), prismatic=pri,
            )  # fmt: skip
        path = robot.supports(k)
        for a, i in enumerate(path):
            if robot.prismatic[i - 1]:
                continue  # W_i W_j = 0 for a prismatic proximal joint: no object
            for j in path[a:]:
                b.add(
                    geometry.DDA, (k, i, j), [[NodeId("A", (i,))], [NodeId("dA", (k, j))]],
                    (3, 4), axis=_chain_axis(robot, i),
                )  # fmt: skip


def _chain_axis(robot: Robot, s: int) -> np.ndarray:
    """Joint s's axis times its multiplier: W_s of d/dq for the coordinate driving s."""
    return robot.axes[s - 1] * robot.multiplier[s - 1]


def _driven(robot: Robot, coordinate: int) -> list[int]:
    """The links whose joints the coordinate (1-based) drives: its joint and its mimics."""
    return [k for k in range(1, robot.links + 1) if robot.coordinate[k - 1] == coordinate - 1]


def _elements(b: SchemaBuilder, robot: Robot) -> None:
    """Level III: dA·H, the m and c elements, Q_G and Q_F."""
    for k in range(1, robot.links + 1):
        path = robot.supports(k)
        for s in path:
            b.add(elements.DAH, (k, s), [[NodeId("dA", (k, s))], [NodeId("H", (k,))]], (3, 4))
        for s in path:
            for j in path:
                if j >= s:
                    b.add(
                        elements.M_ELEMENT, (s, j, k),
                        [[NodeId("dAH", (k, s))], [NodeId("dA", (k, j))]], (),
                    )  # fmt: skip
            for i in path:
                for j in path:
                    if j >= i and NodeId("ddA", (k, i, j)) in b.nodes:
                        b.add(
                            elements.C_ELEMENT, (s, i, j, k),
                            [[NodeId("dAH", (k, s))], [NodeId("ddA", (k, i, j))]], (),
                        )  # fmt: skip
    for s in range(1, robot.n + 1):
        joints = _driven(robot, s)  # one joint, or one and the joints mimicking it
        beyond = [[k for k in range(1, robot.links + 1) if a in robot.supports(k)] for a in joints]
        dA = [NodeId("dA", (k, a)) for a, links in zip(joints, beyond, strict=True) for k in links]
        FG = [NodeId("FG", (k,)) for links in beyond for k in links]
        b.add(elements.QG, (s,), [dA, FG], ())
        b.add(
            elements.QF, (s,), [[NodeId("fext")], [NodeId("A", (a,)) for a in joints], dA], (),
            link=np.array([k for links in beyond for k in links]) - 1,
            count=np.array([len(links) for links in beyond]),
            axis=np.array([_chain_axis(robot, a) for a in joints]),
            prismatic=np.array([bool(robot.prismatic[a - 1]) for a in joints]),
        )  # fmt: skip


def _element_products(b: SchemaBuilder, s: int, n: int) -> None:
    """[M_s]{q̈}, {q̇}ᵀ[C_s]{q̇} and Q_s at element granularity (see zendyn.schema.model.products)."""
    kinds = products.element_kinds(n)
    row = [b.add(kinds["Mp"], (s, j), [[NodeId("M", (s,))], [NodeId("ddq")]], (), col=j - 1)
           for j in range(1, n + 1)]  # fmt: skip
    mddq = products.cascade(b.add, kinds, "Ms", (s,), row)
    form = []
    for i in range(1, n + 1):
        entries = [b.add(kinds["Cp"], (s, i, j), [[NodeId("C", (s,))], [NodeId("dq")]], (),
                         row=i - 1, col=j - 1, dof=n) for j in range(1, n + 1)]  # fmt: skip
        cdq = products.cascade(b.add, kinds, "Cs", (s, i), entries)
        form.append(b.add(kinds["qp"], (s, i), [[cdq], [NodeId("dq")]], (), row=i - 1))
    dqcdq = products.cascade(b.add, kinds, "qs", (s,), form)
    b.add(kinds["Q"], (s,), [[mddq], [dqcdq]], ())


def _assembly(
    b: SchemaBuilder, robot: Robot, drive: Mapping[int, Sequence[NodeId]], element: bool
) -> None:
    """Level IV: [M_s], [C_s], the two products, Q_s and Q_Ds (+ extensions' drive terms)."""
    n = robot.n
    of = [int(c) for c in robot.coordinate]  # link -> its coordinate (0-based)
    m_row: dict[int, list[tuple[NodeId, int, int]]] = {s: [] for s in range(n)}
    c_matrix: dict[int, list[tuple[NodeId, tuple[int, int], int]]] = {s: [] for s in range(n)}
    for i in b.nodes:  # m_j^sk for s <= j lands on (s, j) and (j, s); twice on one entry
        if i.kind == "m":  # where both joints follow one coordinate (a mimic on the path)
            a, c = of[i.index[0] - 1], of[i.index[1] - 1]
            if a == c:
                m_row[a].append((i, a, 1 if i.index[0] == i.index[1] else 2))
            else:
                m_row[a].append((i, c, 1))
                m_row[c].append((i, a, 1))
        elif i.kind == "c":  # c_ij^sk for i <= j: the upper triangle, as [C_s] fills it
            a, c = of[i.index[1] - 1], of[i.index[2] - 1]
            twice = 2 if a == c and i.index[1] != i.index[2] else 1
            c_matrix[of[i.index[0] - 1]].append((i, (min(a, c), max(a, c)), twice))
    for s in range(1, n + 1):
        row = m_row[s - 1]
        b.add(
            assembly.M_ROW, (s,), [[i for i, _, _ in row]], (n,),
            column=np.array([col for _, col, _ in row]), weight=np.array([w for *_, w in row]),
            row=s - 1, armature=float(robot.armature[s - 1]), dof=n,
        )  # fmt: skip
        cs = c_matrix[s - 1]
        b.add(
            assembly.C_MATRIX, (s,), [[i for i, _, _ in cs]], (n, n),
            entry=np.array([e for _, e, _ in cs], dtype=int).reshape(-1, 2),
            weight=np.array([w for *_, w in cs]), dof=n,
        )  # fmt: skip
        if element:
            _element_products(b, s, n)
        else:
            b.add(assembly.MDDQ, (s,), [[NodeId("M", (s,))], [NodeId("ddq")]], (), dof=n)
            pattern = assembly.c_pattern(np.array([e for _, e, _ in cs], dtype=int))
            b.add(
                assembly.DQCDQ, (s,), [[NodeId("C", (s,))], [NodeId("dq")]], (), dof=n,
                pattern=pattern,
            )  # fmt: skip
            b.add(assembly.Q, (s,), [[NodeId("Mddq", (s,))], [NodeId("dqCdq", (s,))]], ())
        extra = list(drive.get(s, ()))
        b.add(
            assembly.QD, (s,),
            [[NodeId("Q", (s,))], [NodeId("QG", (s,))], [NodeId("QF", (s,))], extra], (),
        )  # fmt: skip


def _gravity_vector(gravity: Iterable[float]) -> np.ndarray:
    g = np.asarray(list(gravity), dtype=float)
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        msg = f"gravity must be 3 finite numbers (gx, gy, gz), got {g.tolist()}"
        raise InputError(msg)
    g.setflags(write=False)
    return g


def build_schema(
    robot: Robot, gravity: Iterable[float] = DEFAULT_GRAVITY, extensions: Sequence[Extension] = (),
    granularity: str = "node",
) -> Schema:  # fmt: skip
    """The object schema of `robot`'s Lagrange-Euler model, gravity in the base frame,
    with the nodes that `extensions` add; `granularity` "element" builds level IV's
    products as the paper's information graphs (zendyn.schema.model.products)."""
    if granularity not in products.GRANULARITIES:
        msg = f"granularity must be one of {', '.join(products.GRANULARITIES)}, got {granularity!r}"
        raise InputError(msg)
    g = _gravity_vector(gravity)
    slow = f"building the schema of {robot.name} ({robot.links} links): a large tree takes seconds"
    with told_if_slow(BUILD_NOTICE_S, slow) as step:
        nodes = _nodes(robot, g, extensions, granularity == "element")
    if step.told:
        stderr(f"schema of {robot.name} built: {len(nodes):,} nodes in {step.seconds:.1f} s")
    by_id = MappingProxyType({n.id: n for n in nodes})
    return Schema(robot, g, nodes, by_id, tuple(extensions), granularity, step.seconds)


def _nodes(
    robot: Robot, g: np.ndarray, extensions: Sequence[Extension], element: bool
) -> tuple[Node, ...]:
    """Every node of the schema, inputs first, each with its counted operations."""
    b = SchemaBuilder()
    n = robot.n
    for kind in inputs.SOURCES:
        b.add(kind, (), [], (robot.links, 6) if kind is inputs.FEXT else (n,))
    b.add(inputs.BASE, (), [], (4, 4), placement=np.eye(4))
    for k in range(1, robot.links + 1):
        b.add(
            inertia.H, (k,), [], (4, 4), mass=robot.mass[k - 1], com=robot.com[k - 1],
            inertia=robot.inertia[k - 1],
        )  # fmt: skip
        b.add(inertia.FG, (k,), [[NodeId("H", (k,))]], (4, 4), gravity=g)
    _geometry(b, robot)
    _elements(b, robot)
    drive: dict[int, list[NodeId]] = {}
    for ext in extensions:
        for s, ids in ext.resolve()(b, robot, **ext.params).items():
            drive.setdefault(int(s), []).extend(ids)
    _assembly(b, robot, drive, element)
    counted = count_ops(list(b.nodes.values()))
    return tuple(
        dataclasses.replace(n, ops=counted[n.id]) if n.id in counted else n
        for n in b.nodes.values()
    )
