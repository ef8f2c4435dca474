"""Evaluation plans: a set of schema nodes laid out in one buffer and run group by group.

A `Plan` lays out the values of a set of nodes (all of a schema, or the actors one worker
hosts) as rows of one buffer (rows, B), ticks last; per kind, `Values` gives a view of
shape (slots + 1, *shape, B) (the last slot stays zero: padding for extension kernels).
Its `groups` hold the nodes of one kind at one emerged depth each, constants first, then
by depth, so a group can run as soon as the groups and inputs of lower depths are there.
Built-in kinds are lowered to the compiled kernels of zendyn.schema.compute.kernels; an
extension's kind runs its own batched kernel on its gathered inputs. Values of nodes
outside the set, and of sources, are given from outside ("external").
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ..model.build import Schema
from ..model.nodes import Kind, Node, NodeId, Params
from . import kernels

__all__ = ["Group", "Layout", "Plan", "Program", "Values", "constant_values"]


class Values(dict[str, np.ndarray]):
    """Per kind, a view (slots + 1, *shape, B) of the one buffer `flat`, (rows, padded B):
    its first `ticks` columns."""

    def __init__(self, flat: np.ndarray, ticks: int, views: Mapping[str, np.ndarray]) -> None:
        super().__init__(views)
        self.flat, self.ticks = flat, ticks


@dataclass(frozen=True, eq=False)
class Program:
    """A plan's compiled nodes, lowered (see zendyn.schema.compute.kernels): per entry (a node, or
    traces fused by `kernels.fuse`) its operation code, first output row and where its rows
    and constants start in `args` and `pars`."""

    ops: np.ndarray
    outs: np.ndarray
    arg_at: np.ndarray
    args: np.ndarray
    par_at: np.ndarray
    pars: np.ndarray


@dataclass(frozen=True, eq=False)
class Group:
    """Nodes of one kind at one emerged depth, in slots start:stop of the kind: entries
    first:last of the plan's program, or for an extension's kind, one call of its kernel
    on the gathered inputs."""

    kind: Kind
    ids: tuple[NodeId, ...]
    depth: int
    start: int
    stop: int
    program: Program
    first: int = 0
    last: int = 0
    gathers: tuple[tuple[str, np.ndarray], ...] = ()  # extension kinds: per role, its slots
    params: Params | None = None

    def run(self, values: Values) -> np.ndarray:
        """Evaluate the group into `values`; returns its slots' view (N, *shape, B)."""
        if self.kind.lower is not None:
            kernels.run(values.flat, values.ticks, self.first, self.last, self.program)
        else:
            assert self.kind.kernel is not None and self.params is not None
            args = [np.take(values[kind], idx, axis=0) for kind, idx in self.gathers]
            values[self.kind.name][self.start : self.stop] = self.kind.kernel(self.params, *args)
        return values[self.kind.name][self.start : self.stop]


def _stack_params(kind: Kind, nodes: list[Node], gathers: list[tuple[str, np.ndarray]]) -> Params:
    """An extension kernel's params, stacked over its nodes as (N, ..., 1); per-input
    params and masks of `many` roles as (N, K, ..., 1)."""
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
    return params


def _value_rows(shape: tuple[int, ...]) -> int:
    """Buffer rows of one value of this shape."""
    return math.prod(shape)


class Layout:
    """Where each kind's values sit in one buffer and the runs that evaluate them: what
    evaluating a plan needs once it is built, without the schema (zendyn.schema.compute.stored
    keeps it on disk). `runs` are compiled ranges of the program, or extension groups."""

    sizes: dict[str, int]  # kind -> its slots
    shapes: dict[str, tuple[int, ...]]  # kind -> a value's shape
    rows: dict[str, int]  # kind -> its first row in the buffer
    height: int  # the buffer's rows
    program: Program
    runs: list[Group | tuple[int, int]]  # per-tick groups, constants left out
    constant_kinds: set[str]

    def __init__(
        self,
        sizes: dict[str, int],
        shapes: dict[str, tuple[int, ...]],
        program: Program,
        runs: list[Group | tuple[int, int]],
        constant_kinds: set[str],
    ) -> None:
        self.sizes, self.shapes, self.program = sizes, shapes, program
        self.runs, self.constant_kinds = runs, constant_kinds
        self._place_rows()

    def _place_rows(self) -> None:
        """Each kind's first row (kinds in the order of `sizes`), its rows per value, and the
        buffer's height (once: a buffer's allocation reads them per kind)."""
        self.rows, self.height = {}, 0
        self._value_rows = {k: _value_rows(shape) for k, shape in self.shapes.items()}
        for kind, size in self.sizes.items():
            self.rows[kind] = self.height
            self.height += (size + 1) * self._value_rows[kind]

    def allocate(self, batch: int) -> Values:
        """Zeroed values for `batch` ticks: one buffer, a view per kind."""
        flat = np.zeros((self.height, kernels.padded(batch)))
        views = {}
        for kind, size in self.sizes.items():
            rows = (size + 1) * self._value_rows[kind]
            block = flat[self.rows[kind] : self.rows[kind] + rows, :batch]
            views[kind] = block.reshape(size + 1, *self.shapes[kind], batch)
            assert np.may_share_memory(views[kind], flat)  # a view, never a copy
        return Values(flat, batch, views)

    def fill(self, values: Values, constants: Mapping[str, np.ndarray]) -> Values:
        """Copy per-kind constants (slots + 1, *shape, 1), e.g. `constants()`, into every
        tick of `values` (once per buffer: kernels never write them)."""
        for kind, arr in constants.items():
            if kind in self.constant_kinds and kind in values:
                values[kind][...] = arr
        return values

    def run(self, values: Values, constants: Mapping[str, np.ndarray] | None = None) -> Values:
        """Evaluate every per-tick group in order (compiled runs in one call each); with
        `constants`, copy them in first (see `fill`)."""
        if constants is not None:
            self.fill(values, constants)
        for segment in self.runs:
            if isinstance(segment, Group):
                segment.run(values)
            else:
                kernels.run(values.flat, values.ticks, segment[0], segment[1], self.program)
        return values


class Plan(Layout):
    """Layout and evaluation order of `hosted` nodes of `schema` (default: all of them)."""

    def __init__(self, schema: Schema, hosted: Iterable[NodeId] | None = None) -> None:
        self.schema = schema
        chosen = [n.id for n in schema.nodes] if hosted is None else list(hosted)
        self.computed = [schema.node(i) for i in chosen if schema.node(i).kind.computed]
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
        self._place_rows()
        self.program, entries = self._lower(batches)
        self.groups = self._groups(batches, entries)
        self.constant_kinds = {g.kind.name for g in self.groups if g.kind.constant} | {
            i.kind for i in self.external if schema.node(i).kind.constant
        }
        self.runs = self._runs()
        self._bounds: dict[tuple[int, ...], np.ndarray] = {}  # run_groups' node ranges

    def _slot(self, node_id: NodeId) -> None:
        self.slots[node_id] = self.sizes.get(node_id.kind, 0)
        self.sizes[node_id.kind] = self.slots[node_id] + 1
        self.shapes[node_id.kind] = self.schema.node(node_id).shape

    def rows_at(self, kind: str, slots: Sequence[int] | np.ndarray) -> np.ndarray:
        """The buffer rows of `slots` of `kind`, in their order, each value's rows in C
        order (a node's value is a run of rows)."""
        size = self._value_rows[kind]
        at = self.rows[kind] + size * np.asarray(slots, dtype=np.intp)
        return (at[:, None] + np.arange(size)).ravel()

    def row(self, node_id: NodeId) -> int:
        """The first row of a node's value in the plan's buffer."""
        return self.rows[node_id.kind] + self.slots[node_id] * self._value_rows[node_id.kind]

    def _batches(self) -> list[list[Node]]:
        """Computed nodes by (kind, emerged depth): constants first, then by depth, which
        respects every edge (an input's depth is always lower)."""
        by_key: dict[tuple[bool, int, str], list[Node]] = {}
        order = {kind: at for at, kind in enumerate(self.schema.kinds())}
        for node in self.computed:
            by_key.setdefault((not node.kind.constant, node.depth, node.kind.name), []).append(node)
        keys = sorted(by_key, key=lambda k: (k[0], k[1], order[k[2]]))
        return [by_key[k] for k in keys]

    def _lower(self, batches: list[list[Node]]) -> tuple[Program, list[tuple[int, int]]]:
        """The compiled nodes of every batch, lowered and fused (`kernels.fuse`), and per
        batch the range of its entries in the program."""
        ops: list[int] = []
        outs: list[int] = []
        arg_at: list[int] = []
        par_at: list[int] = []
        args: list[int] = []
        pars: list[float] = []
        ranges = []
        for nodes in batches:
            lowered: list[kernels.Entry] = []
            for node in nodes:
                if node.kind.lower is not None:
                    op, a, p = node.kind.lower(node, self.row)
                    lowered.append((op, self.row(node.id), a, p))
            fused = kernels.fuse(lowered)
            ranges.append((len(ops), len(ops) + len(fused)))
            for op, out, a, p in fused:
                ops.append(kernels.OPS[op])
                outs.append(out)
                arg_at.append(len(args))
                par_at.append(len(pars))
                args += a
                pars += p

        def ints(x: list[int]) -> np.ndarray:
            return np.asarray(x, dtype=np.int64)

        program = Program(
            ints(ops), ints(outs), ints(arg_at), ints(args), ints(par_at),
            np.asarray(pars, dtype=float),
        )  # fmt: skip
        return program, ranges

    def _groups(self, batches: list[list[Node]], entries: list[tuple[int, int]]) -> list[Group]:
        groups = []
        for nodes, (first, last) in zip(batches, entries, strict=True):
            kind = nodes[0].kind
            start = self.slots[nodes[0].id]
            assert [self.slots[n.id] for n in nodes] == list(range(start, start + len(nodes)))
            ids = tuple(n.id for n in nodes)
            if kind.lower is not None:
                group = Group(kind, ids, nodes[0].depth, start, start + len(nodes), self.program,
                              first, last)  # fmt: skip
            else:
                gathers = self._gathers(kind, nodes)
                params = _stack_params(kind, nodes, gathers)
                group = Group(kind, ids, nodes[0].depth, start, start + len(nodes), self.program,
                              gathers=tuple(gathers), params=params)  # fmt: skip
            groups.append(group)
        return groups

    def _gathers(self, kind: Kind, nodes: list[Node]) -> list[tuple[str, np.ndarray]]:
        """Per role of an extension's kind: the input kind and the slots to gather (a
        `many` role padded with the kind's zero slot)."""
        gathers = []
        for r, role in enumerate(kind.roles):
            src_kinds = {i.kind for n in nodes for i in n.inputs[r]}
            src = src_kinds.pop() if len(src_kinds) == 1 else role.kinds[0]
            if role.many:
                width = max(len(n.inputs[r]) for n in nodes)
                idx = np.full((len(nodes), width), self.sizes.get(src, 0), dtype=np.intp)
                for at, n in enumerate(nodes):
                    idx[at, : len(n.inputs[r])] = [self.slots[i] for i in n.inputs[r]]
            else:
                idx = np.array([self.slots[n.inputs[r][0]] for n in nodes], dtype=np.intp)
            gathers.append((src, idx))
        return gathers

    def _runs(self) -> list[Group | tuple[int, int]]:
        """The per-tick groups as runs: consecutive compiled groups merged into one node
        range (one compiled call), extension groups on their own."""
        out: list[Group | tuple[int, int]] = []
        for g in self.groups:
            if g.kind.constant:
                continue
            if g.kind.lower is None:
                out.append(g)
            elif out and isinstance(out[-1], tuple) and out[-1][1] == g.first:
                out[-1] = (out[-1][0], g.last)
            else:
                out.append((g.first, g.last))
        return out

    def constants(self) -> Values:
        """Values of the plan's constant nodes (H, FG, base), evaluated once with B = 1."""
        values = self.allocate(1)
        for group in self.groups:
            if group.kind.constant:
                group.run(values)
        return values

    def constant_arrays(self, given: Mapping[NodeId, np.ndarray]) -> dict[str, np.ndarray]:
        """Per kind, an array (slots + 1, *shape, 1) of the constant nodes' values `given`
        one by one (a worker fetches them from the driver), for `fill`."""
        out: dict[str, np.ndarray] = {}
        for node_id, value in given.items():
            kind = node_id.kind
            if kind not in out:
                out[kind] = np.zeros((self.sizes[kind] + 1, *self.shapes[kind], 1))
            out[kind][self.slots[node_id], ..., 0] = np.reshape(value, self.shapes[kind])
        return out

    def run_groups(self, values: Values, groups: Sequence[int]) -> np.ndarray:
        """Evaluate compiled `groups` (indices of `groups`, inputs first) in one compiled
        call; returns the cycle counter at the groups' boundaries (`kernels.run_groups`)."""
        key = tuple(groups)
        bounds = self._bounds.get(key)
        if bounds is None:  # a worker fires the same few runs of groups batch after batch
            pairs = [(self.groups[g].first, self.groups[g].last) for g in groups]
            bounds = self._bounds[key] = np.array(pairs, dtype=np.int64).reshape(-1, 2)
        return kernels.run_groups(values.flat, values.ticks, bounds, self.program)


def constant_values(schema: Schema) -> dict[NodeId, np.ndarray]:
    """Every constant node's value (H_k, F_Gk, the base frame), evaluated once: what a
    run's driver serves and its workers assemble with `Plan.constant_arrays`."""
    ids = [n.id for n in schema.nodes if n.kind.constant]
    plan = Plan(schema, ids)
    values = plan.constants()
    return {i: values[i.kind][plan.slots[i], ..., 0] for i in ids}
