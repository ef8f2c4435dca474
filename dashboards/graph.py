"""The object schema as Rerun graphs, coloured by the paper's level: the groups (one graph
node per kind at one emerged depth, sized by its count, x = depth and y = kind), and the
full graph (one graph node per schema node, one edge per dependency, x = depth)."""

from __future__ import annotations

import math
from collections import defaultdict

import rerun as rr
from zendyn.schema import PAPER_LEVELS, Node, Schema

__all__ = ["LEVEL_COLOURS", "group_graph", "group_id", "groups", "schema_graph"]

LEVEL_COLOURS = {  # paper level -> RGB
    "0": (150, 150, 150),
    "I": (86, 180, 233),
    "II": (0, 158, 115),
    "III": (230, 159, 0),
    "IV": (204, 121, 167),
}


def schema_graph(schema: Schema) -> tuple[rr.GraphNodes, rr.GraphEdges]:
    """Graph nodes (labelled kind and indices, positioned by depth) and directed edges."""
    rows: dict[int, int] = defaultdict(int)
    ids, labels, positions, colours = [], [], [], []
    for node in schema.nodes:
        ids.append(str(node.id))
        labels.append(str(node.id).replace("/", " ", 1))
        positions.append((node.depth * 200.0, rows[node.depth] * 24.0))
        rows[node.depth] += 1
        colours.append(LEVEL_COLOURS[node.paper_level])
    edges = [(str(src), str(node.id)) for node in schema.nodes for src in node.input_ids()]
    assert set(LEVEL_COLOURS) == set(PAPER_LEVELS)
    return (
        rr.GraphNodes(ids, labels=labels, positions=positions, colors=colours),
        rr.GraphEdges(edges, graph_type="directed"),
    )


def groups(schema: Schema) -> dict[tuple[str, int], list[Node]]:
    """The schema's nodes by (kind, emerged depth), in the schema's order: the groups that
    the plans fire, one call each."""
    out: dict[tuple[str, int], list[Node]] = defaultdict(list)
    for node in schema.nodes:
        out[(node.kind.name, node.depth)].append(node)
    return dict(out)


def group_id(kind: str, depth: int) -> str:
    """A group's graph node id, e.g. `c@6`."""
    return f"{kind}@{depth}"


def group_graph(schema: Schema, run: str) -> tuple[rr.GraphNodes, rr.GraphEdges, rr.AnyValues]:
    """One graph node per (kind, depth) group, sized by its count and placed at (depth,
    kind); an edge wherever a node of one group reads a node of another; each group's node
    keys (`zendyn/<run>/<kind>/<indices>`, shown when it is selected)."""
    by_group = groups(schema)
    by_name = schema.kinds()
    kinds = sorted(by_name, key=lambda k: PAPER_LEVELS.index(by_name[k].paper_level))
    where = {node.id: group_id(node.kind.name, node.depth) for node in schema.nodes}
    ids = [group_id(*g) for g in by_group]
    nodes = rr.GraphNodes(
        ids,
        labels=[f"{kind}×{len(ns)}" for (kind, depth), ns in by_group.items()],
        positions=[(depth * 70.0, kinds.index(kind) * 32.0) for kind, depth in by_group],
        colors=[LEVEL_COLOURS[ns[0].paper_level] for ns in by_group.values()],
        radii=[6.0 + 3.0 * math.sqrt(len(ns)) for ns in by_group.values()],
        show_labels=True,
    )
    edges = sorted({(where[src], where[n.id]) for n in schema.nodes for src in n.input_ids()})
    keys = rr.AnyValues(
        keys=[" ".join(n.id.key(run) for n in ns) for ns in by_group.values()],
        count=[len(ns) for ns in by_group.values()],
        paper_level=[ns[0].paper_level for ns in by_group.values()],
    )
    return nodes, rr.GraphEdges(edges, graph_type="directed"), keys
