"""Evaluation plans: run a set of schema nodes kind by kind, vectorised across nodes.

A `Plan` lays out the values of a set of nodes (all of a schema, or the actors one worker
hosts) as one array per kind, (slots + 1, *shape, B): slot-major and ticks last, so
gathering a node is one contiguous copy, and a run of consecutive slots is read as a view
with no copy at all. The last slot stays zero to pad variable-length inputs. Its `groups`
run in dependency order; a kind is split by depth only where its nodes read each other
(A_0k reads A_0,parent). Values of nodes outside the set, and of sources, are given from
outside ("external").
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from graphlib import TopologicalSorter

import numpy as np

from .build import Schema
from .errors import InputError
from .nodes import Kind, Node, NodeId, Params

__all__ = ["Group", "Plan", "Values"]

Values = dict[str, np.ndarray]


@dataclass(frozen=True, eq=False)
class Group:
    """Nodes of one kind evaluated by one kernel call, into slots start:stop of the kind."""

    kind: Kind
    ids: tuple[NodeId, ...]
    start: int
    stop: int
    gathers: tuple[tuple[str, np.ndarray | slice], ...]  # per role: (input kind, slots)
    params: Params

    def run(self, values: Values) -> np.ndarray:
        """Evaluate the kernel on the gathered inputs and store the result in `values`."""
        assert self.kind.kernel is not None
        args = [
            values[kind][idx] if isinstance(idx, slice) else np.take(values[kind], idx, axis=0)
            for kind, idx in self.gathers
        ]
        out = self.kind.kernel(self.params, *args)
        values[self.kind.name][self.start : self.stop] = out
        return out


def _as_view(idx: np.ndarray) -> np.ndarray | slice:
    """A slice for one repeated slot (broadcast) or a run of consecutive slots, else idx."""
    if idx.ndim == 1 and (idx == idx[0]).all():
        return slice(int(idx[0]), int(idx[0]) + 1)
    if idx.ndim == 1 and (np.diff(idx) == 1).all():
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return idx


def _stack_params(kind: Kind, nodes: list[Node], gathers: list[tuple[str, np.ndarray]]) -> Params:
    params: dict[str, np.ndarray] = {}
    for name in nodes[0].params:
        rows = [np.asarray(node.params[name]) for node in nodes]
        if name in kind.per_input_params:
            width = max(len(r) for r in rows)
            padded = np.zeros((len(rows), width, *rows[0].shape[1:]), dtype=rows[0].dtype)
            for at, row in enumerate(rows):
                padded[at, : len(row)] = row
            params[name] = padded[..., None]
        else:
            params[name] = np.stack(rows)[..., None]
    for r, (role, (_, idx)) in enumerate(zip(kind.roles, gathers, strict=True)):
        if role.many:
            mask = np.zeros(idx.shape)
            for at, node in enumerate(nodes):
                mask[at, : len(node.inputs[r])] = 1.0
            params[f"mask_{role.name}"] = mask[:, :, None]
    if kind.prepare is not None:
        params.update(kind.prepare(params))
    return params


def _split(kind: Kind, nodes: list[Node]) -> dict[object, list[Node]]:
    """Nodes of one kind in groups: all together, or by the key `kind.split_by` gives."""
    if kind.split_by is None:
        return {None: nodes}
    groups: dict[object, list[Node]] = {}
    for node in nodes:
        groups.setdefault(kind.split_by(node.id), []).append(node)
    return groups


class Plan:
    """Layout and evaluation order of `hosted` nodes of `schema` (default: all of them).

    With `split`, kinds that declare `split_by` run as several groups whose inputs are
    views (fastest for large batches); without, every kind is one kernel call (fewest
    calls, fastest for small batches). With `by_depth`, every group holds nodes of one
    emerged depth (a worker in a cycle of workers needs that, see zendyn.actors.hosting).
    """

    def __init__(
        self,
        schema: Schema,
        hosted: Iterable[NodeId] | None = None,
        split: bool = True,
        by_depth: bool = False,
    ) -> None:
        self.schema = schema
        self.split = split
        self.by_depth = by_depth
        chosen = [n.id for n in schema.nodes] if hosted is None else list(hosted)
        self.computed = [schema.node(i) for i in chosen if schema.node(i).kind.kernel is not None]
        computed_ids = {n.id for n in self.computed}
        self.external = sorted(
            {i for n in self.computed for i in n.input_ids() if i not in computed_ids}
            | {i for i in chosen if i not in computed_ids}
        )
        self.slots: dict[NodeId, int] = {}
        self.sizes: dict[str, int] = {}
        self.shapes: dict[str, tuple[int, ...]] = {}
        batches = self._batches()
        for batch in batches:
            for node in batch:
                self._slot(node.id)
        for node_id in self.external:
            self._slot(node_id)
        self.groups = [self._group(batch) for batch in batches]

    def _slot(self, node_id: NodeId) -> None:
        self.slots[node_id] = self.sizes.get(node_id.kind, 0)
        self.sizes[node_id.kind] = self.slots[node_id] + 1
        self.shapes[node_id.kind] = self.schema.node(node_id).shape

    def _batches(self) -> list[list[Node]]:
        """Computed nodes split into kernel calls, in an order that respects every edge."""
        by_kind: dict[str, list[Node]] = {}
        deps: dict[str, set[str]] = {}
        for node in self.computed:
            by_kind.setdefault(node.kind.name, []).append(node)
            deps.setdefault(node.kind.name, set()).update(
                i.kind for i in node.input_ids() if i.kind != node.kind.name
            )
        batches: list[list[Node]] = []
        for kind in TopologicalSorter(deps).static_order():
            nodes = by_kind.get(kind, [])
            if self.by_depth or any(i.kind == kind for n in nodes for i in n.input_ids()):
                depths = sorted({n.depth for n in nodes})
                batches += [[n for n in nodes if n.depth == d] for d in depths]
            elif nodes and self.split:
                batches += list(_split(nodes[0].kind, nodes).values())
            elif nodes:
                batches.append(nodes)
        return [b for b in batches if b]

    def _group(self, nodes: list[Node]) -> Group:
        kind = nodes[0].kind
        gathers = []
        for r, role in enumerate(kind.roles):
            src_kinds = {i.kind for n in nodes for i in n.inputs[r]}
            if len(src_kinds) > 1:
                msg = f"{kind.name}: role {role.name} reads {sorted(src_kinds)}; one kind only"
                raise InputError(msg)
            src = src_kinds.pop() if src_kinds else role.kinds[0]
            if src not in self.sizes:  # a kind with no nodes (no c in a prismatic chain)
                self.sizes[src], self.shapes[src] = 0, ()  # only feeds empty many-roles
            if role.many:
                width = max(len(n.inputs[r]) for n in nodes)
                idx = np.full((len(nodes), width), self.sizes[src], dtype=np.intp)
                for at, n in enumerate(nodes):
                    idx[at, : len(n.inputs[r])] = [self.slots[i] for i in n.inputs[r]]
            else:
                idx = np.array([self.slots[n.inputs[r][0]] for n in nodes], dtype=np.intp)
            gathers.append((src, idx))
        start = self.slots[nodes[0].id]
        assert [self.slots[n.id] for n in nodes] == list(range(start, start + len(nodes)))
        params = _stack_params(kind, nodes, gathers)
        views = tuple((src, _as_view(idx)) for src, idx in gathers)
        return Group(kind, tuple(n.id for n in nodes), start, start + len(nodes), views, params)

    def allocate(self, batch: int) -> Values:
        """Zeroed value arrays for `batch` ticks: (slots + 1, *shape, batch) per kind."""
        return {k: np.zeros((n + 1, *self.shapes[k], batch)) for k, n in self.sizes.items()}

    def constants(self) -> Values:
        """Values of the plan's constant nodes (H, FG, base), evaluated once with B = 1."""
        values = self.allocate(1)
        for group in self.groups:
            if group.kind.constant:
                group.run(values)
        return values

    def run(self, values: Values, constants: Mapping[str, np.ndarray]) -> Values:
        """Evaluate every per-tick group in order; constants come from `constants()`."""
        for group in self.groups:
            if group.kind.constant:
                values[group.kind.name] = constants[group.kind.name]
            else:
                group.run(values)
        return values
