"""The object schema as a Rerun graph: one node per schema node, one edge per dependency,
laid out by emerged level (x = depth) and coloured by the paper's level."""

from __future__ import annotations

from collections import defaultdict

import rerun as rr
from zendyn.schema import PAPER_LEVELS, Schema

__all__ = ["LEVEL_COLOURS", "schema_graph"]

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
