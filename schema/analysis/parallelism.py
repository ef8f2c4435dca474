"""How much parallelism the model has, and what it costs on fewer processors (the paper's
second half), computed from explicit graphs rather than declared.

- `dag_profile`: work T1, span T∞ (critical path, each node costing its scalar operations)
  and T1/T∞ of any DAG, in total and per emerged depth.
- `matvec_graph` / `matmat_graph`: the information graphs of an (n×n)·(n×1) and an
  (n×n)·(n×n) product with cascade (pairwise tree) summation, one node per scalar
  operation (the paper's Figs. 8–10), so T1, p (the widest step), Tp (the depth), Sp and
  Ep come from the graph; `closed_form` gives the paper's formulas (10)–(18) beside them.
- `list_schedule`: greedy list scheduling (longest remaining path first) of a DAG on p
  processors: makespan, speed-up, efficiency, and per group (paper level) how much longer
  its nodes take from first start to last finish than with unbounded processors.
"""

from __future__ import annotations

import functools
import heapq
import math
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ..model.build import Schema

__all__ = [
    "Dag",
    "closed_form",
    "dag_profile",
    "graph_figures",
    "list_schedule",
    "matmat_graph",
    "matvec_graph",
    "schema_dag",
    "slowdowns",
]


@dataclass(frozen=True)
class Dag:
    """Nodes in topological order, each with a cost, its inputs and a group label."""

    order: tuple[Hashable, ...]
    cost: Mapping[Hashable, float]
    inputs: Mapping[Hashable, tuple[Hashable, ...]]
    group: Mapping[Hashable, str]
    level: Mapping[Hashable, int] | None = None  # given depths (the schema's emerged ones)

    def depths(self) -> dict[Hashable, int]:
        """`level`, else unit depth: 1 without inputs in the graph, else 1 + their max."""
        if self.level is not None:
            return dict(self.level)
        depth: dict[Hashable, int] = {}
        for node in self.order:
            depth[node] = 1 + max((depth[i] for i in self.inputs[node]), default=0)
        return depth

    def finish_times(self) -> dict[Hashable, float]:
        """Earliest finish of each node with unbounded processors (cost-weighted)."""
        end: dict[Hashable, float] = {}
        for node in self.order:
            end[node] = self.cost[node] + max((end[i] for i in self.inputs[node]), default=0.0)
        return end


def schema_dag(schema: Schema) -> Dag:
    """The schema's computed nodes (inputs and constants excluded: they are given), each
    costing its scalar operations per tick, grouped by paper level."""
    nodes = [n for n in schema.nodes if n.kind.computed and not n.kind.constant]
    ids = {n.id for n in nodes}
    return Dag(
        tuple(n.id for n in nodes),
        {n.id: float(n.ops.total) for n in nodes},
        {n.id: tuple(i for i in n.input_ids() if i in ids) for n in nodes},
        {n.id: n.paper_level for n in nodes},
        {n.id: n.depth for n in nodes},
    )


def dag_profile(dag: Dag) -> dict[str, Any]:
    """Work, span and parallelism, and per emerged depth: work, span and node count."""
    work = sum(dag.cost.values())
    span = max(dag.finish_times().values(), default=0.0)
    levels: dict[int, list[float]] = {}
    depth = dag.depths()
    for node in dag.order:
        levels.setdefault(depth[node], []).append(dag.cost[node])
    return {
        "work": work,
        "span": span,
        "parallelism": work / span if span else 0.0,
        "levels": [
            {"level": d, "work": sum(c), "span": max(c), "nodes": len(c)}
            for d, c in sorted(levels.items())
        ],
    }


def _cascade(terms: list[Hashable], name: Callable[[int, int], Hashable], g: _Builder) -> Hashable:
    """A pairwise tree of additions over `terms` (node `name(step, k)`); returns its root."""
    step = 0
    while len(terms) > 1:
        nxt = []
        for k in range(0, len(terms) - 1, 2):
            nxt.append(g.add(name(step, k), (terms[k], terms[k + 1]), "add"))
        if len(terms) % 2:
            nxt.append(terms[-1])
        terms, step = nxt, step + 1
    return terms[0]


class _Builder:
    def __init__(self) -> None:
        self.order: list[Hashable] = []
        self.inputs: dict[Hashable, tuple[Hashable, ...]] = {}
        self.group: dict[Hashable, str] = {}

    def add(self, node: Hashable, inputs: tuple[Hashable, ...], group: str) -> Hashable:
        self.order.append(node)
        self.inputs[node] = inputs
        self.group[node] = group
        return node

    def dag(self) -> Dag:
        return Dag(tuple(self.order), dict.fromkeys(self.order, 1.0), self.inputs, self.group)


def _named(*parts: Hashable) -> tuple[Hashable, ...]:
    return parts


def matvec_graph(n: int) -> Dag:
    """y_i = Σ_j A_ij x_j: n² multiplications, then a cascade of additions per row."""
    g = _Builder()
    for i in range(n):
        products = [g.add(("mul", i, j), (), "mul") for j in range(n)]
        _cascade(products, functools.partial(_named, "add", i), g)
    return g.dag()


def matmat_graph(n: int) -> Dag:
    """C_ik = Σ_j A_ij B_jk: n³ multiplications, then a cascade per element."""
    g = _Builder()
    for i in range(n):
        for k in range(n):
            products = [g.add(("mul", i, j, k), (), "mul") for j in range(n)]
            _cascade(products, functools.partial(_named, "add", i, k), g)
    return g.dag()


def graph_figures(dag: Dag, n: int) -> dict[str, Any]:
    """T1 (operations), p (the widest step), Tp (steps), Sp = T1/Tp, Ep = Sp/p of a unit-cost
    information graph."""
    depth = dag.depths()
    width: dict[int, int] = {}
    for d in depth.values():
        width[d] = width.get(d, 0) + 1
    t1, tp, p = len(dag.order), max(depth.values()), max(width.values())
    return {"n": n, "p": p, "T1": t1, "Tp": tp, "Sp": t1 / tp, "Ep": t1 / tp / p}


def closed_form(kind: str, n: int) -> dict[str, Any]:
    """The paper's formulas: mat-vec (10)–(14), mat-mat (16)–(18)."""
    t1, p = (2 * n**2, n**2) if kind == "matvec" else (2 * n**3, n**3)
    tp = 1 + math.log2(n)
    return {"n": n, "p": p, "T1": t1, "Tp": tp, "Sp": t1 / tp, "Ep": t1 / tp / p}


def list_schedule(dag: Dag, processors: int) -> dict[str, Any]:
    """Greedy list scheduling on `processors`: a free processor takes the ready node with
    the longest path to the end (ties: topological order)."""
    order = {node: at for at, node in enumerate(dag.order)}
    consumers: dict[Hashable, list[Hashable]] = {node: [] for node in dag.order}
    for node in dag.order:
        for i in dag.inputs[node]:
            consumers[i].append(node)
    tail: dict[Hashable, float] = {}
    for node in reversed(dag.order):
        tail[node] = dag.cost[node] + max((tail[c] for c in consumers[node]), default=0.0)
    waiting = {node: len(dag.inputs[node]) for node in dag.order}
    ready = [(-tail[n], order[n], n) for n in dag.order if waiting[n] == 0]
    heapq.heapify(ready)
    running: list[tuple[float, int, Hashable]] = []  # (finish, order, node)
    now, start, finish = 0.0, {}, {}
    while ready or running:
        while ready and len(running) < processors:
            _, at, node = heapq.heappop(ready)
            start[node] = now
            heapq.heappush(running, (now + dag.cost[node], at, node))
        now, _, done = heapq.heappop(running)
        finish[done] = now
        for c in consumers[done]:
            waiting[c] -= 1
            if waiting[c] == 0:
                heapq.heappush(ready, (-tail[c], order[c], c))
    work = sum(dag.cost.values())
    makespan = max(finish.values(), default=0.0)
    return {
        "processors": processors,
        "makespan": makespan,
        "speedup": work / makespan if makespan else 0.0,
        "efficiency": work / makespan / processors if makespan else 0.0,
        "groups": _group_spans(dag, start, finish),
    }


def _group_spans(
    dag: Dag, start: Mapping[Hashable, float], finish: Mapping[Hashable, float]
) -> dict[str, float]:
    """Per group: time from its first node's start to its last node's finish."""
    spans: dict[str, list[float]] = {}
    for node in dag.order:
        lo_hi = spans.setdefault(dag.group[node], [math.inf, -math.inf])
        lo_hi[0], lo_hi[1] = min(lo_hi[0], start[node]), max(lo_hi[1], finish[node])
    return {g: hi - lo for g, (lo, hi) in spans.items()}


def slowdowns(dag: Dag, processors: Sequence[int]) -> list[dict[str, Any]]:
    """Per processor count and group (paper level), run level by level as the paper's
    algorithm does: the group's own makespan on p processors over its makespan with as many
    processors as it has nodes. The group with the most independent work slows most."""
    groups = sorted(set(dag.group.values()))
    subs = {g: _subdag(dag, g) for g in groups}
    free = {g: list_schedule(sub, len(sub.order))["makespan"] for g, sub in subs.items()}
    return [
        {
            "processors": p,
            "slowdown": {g: list_schedule(subs[g], p)["makespan"] / free[g] for g in groups},
        }
        for p in processors
    ]


def _subdag(dag: Dag, group: str) -> Dag:
    keep = tuple(n for n in dag.order if dag.group[n] == group)
    inside = set(keep)
    return Dag(
        keep, {n: dag.cost[n] for n in keep},
        {n: tuple(i for i in dag.inputs[n] if i in inside) for n in keep},
        {n: group for n in keep},
    )  # fmt: skip
