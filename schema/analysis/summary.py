"""What a schema looks like: node counts, emerged levels, paper levels and operation counts.

The summary is plain data (the `zendyn schema --json` contract) and a text table; it shows
that the paper's levels emerge from the data dependencies: each node's depth is computed,
and the paper's level never decreases along an edge.
"""

from __future__ import annotations

from collections import Counter
from typing import Any

from ..model.build import Schema
from ..model.nodes import PAPER_LEVELS, Ops
from ..model.robot import Robot

__all__ = [
    "SYMMETRIES",
    "level_violations",
    "mimic_joints",
    "paper_counts",
    "schema_summary",
    "summary_table",
]

SYMMETRIES = (
    "m_j^sk = m_s^jk: only m with s <= j exists; [M_s] reads it for both entries",
    "c_ij^sk = c_ji^sk: only c with i <= j exists; [C_s] is filled symmetrically",
    "d2A/dq_i dq_j = d2A/dq_j dq_i: only ddA with i <= j exists",
)


def paper_counts(n: int) -> dict[str, int]:
    """The paper's counts for a serial chain of n joints: N1 (7) and N2 (8)."""
    return {"N1": n * (n + 1) // 2, "N2": sum(k * (k + 1) // 2 for k in range(1, n + 1))}


def level_violations(schema: Schema) -> list[str]:
    """Edges along which the paper's level decreases (empty for a consistent schema)."""
    rank = {level: at for at, level in enumerate(PAPER_LEVELS)}
    bad = []
    for node in schema.nodes:
        for src in node.input_ids():
            if rank[schema.node(src).paper_level] > rank[node.paper_level]:
                up = schema.node(src).paper_level
                bad.append(f"{src} ({up}) -> {node.id} ({node.paper_level})")
    return bad


def mimic_joints(robot: Robot) -> list[dict[str, Any]]:
    """The robot's mimic joints: each one's name, the joint it follows, multiplier, offset."""
    return [
        {
            "joint": robot.joint_names[k - 1],
            "follows": robot.coordinates[int(robot.coordinate[k - 1])],
            "multiplier": float(robot.multiplier[k - 1]),
            "offset": float(robot.offset[k - 1]),
        }
        for k in robot.mimic
    ]


def _ops_dict(ops: Ops) -> dict[str, int]:
    return {"mul": ops.mul, "add": ops.add}


def schema_summary(schema: Schema) -> dict[str, Any]:
    """The `zendyn schema --json` object (a contract: keys are only ever added)."""
    levels = []
    for depth in range(schema.depth() + 1):
        nodes = [n for n in schema.nodes if n.depth == depth]
        per_tick = [n for n in nodes if not n.kind.constant]
        levels.append(
            {
                "level": depth,
                "kinds": dict(Counter(n.kind.name for n in nodes)),
                "paper_levels": sorted({n.paper_level for n in nodes}, key=PAPER_LEVELS.index),
                "nodes": len(nodes),
                "ops": _ops_dict(sum((n.ops for n in per_tick), Ops())),
            }
        )
    paper = []
    for level in PAPER_LEVELS:
        nodes = [n for n in schema.nodes if n.paper_level == level]
        depths = [n.depth for n in nodes]
        paper.append(
            {
                "level": level,
                "kinds": dict(Counter(n.kind.name for n in nodes)),
                "nodes": len(nodes),
                "depths": [min(depths), max(depths)] if depths else [],
                "ops": _ops_dict(sum((n.ops for n in nodes if not n.kind.constant), Ops())),
            }
        )
    robot = schema.robot
    return {
        "robot": robot.name,
        "urdf": str(robot.urdf),
        "dof": robot.n,
        "joints": list(robot.coordinates),
        "links": robot.links,
        "mimic": mimic_joints(robot),
        "nodes": len(schema.nodes),
        "build_seconds": round(schema.build_seconds, 3),
        "counts": schema.counts(),
        "levels": levels,
        "paper_levels": {kind.name: kind.paper_level for kind in schema.kinds().values()},
        "paper_level_summary": paper,
        "ops": _ops_dict(schema.ops()),
        "depth": schema.depth(),
        "paper_counts_serial": paper_counts(robot.links),
        "symmetries": list(SYMMETRIES),
        "level_violations": level_violations(schema),
        "gravity": schema.gravity.tolist(),
    }


def summary_table(summary: dict[str, Any]) -> str:
    """The summary as text: one row per emerged depth, then one per paper level."""
    total = sum(summary["counts"].values())
    ops = summary["ops"]
    lines = [
        f"zendyn schema: {summary['robot']} ({summary['dof']} DoF), {total} nodes, depth"
        f" {summary['depth']}, {ops['mul']} mul + {ops['add']} add per tick",
        "",
        f"{'depth':>5}  {'paper':<7} {'nodes':>5} {'mul':>6} {'add':>6}  kinds",
    ]
    for row in summary["levels"]:
        kinds = ", ".join(f"{k} {v}" for k, v in row["kinds"].items())
        lines.append(
            f"{row['level']:>5}  {','.join(row['paper_levels']):<7} {row['nodes']:>5}"
            f" {row['ops']['mul']:>6} {row['ops']['add']:>6}  {kinds}"
        )
    lines += ["", f"{'paper':<5}  {'depths':<7} {'nodes':>5} {'mul':>6} {'add':>6}  kinds"]
    for row in summary["paper_level_summary"]:
        depths = "-".join(map(str, row["depths"]))
        kinds = ", ".join(f"{k} {v}" for k, v in row["kinds"].items())
        lines.append(
            f"{row['level']:<5}  {depths:<7} {row['nodes']:>5} {row['ops']['mul']:>6}"
            f" {row['ops']['add']:>6}  {kinds}"
        )
    counts, paper = summary["counts"], summary["paper_counts_serial"]
    lines += [
        "",
        f"dA nodes {counts.get('dA', 0)} (N1 = n(n+1)/2 = {paper['N1']} for a serial chain), "
        f"ddA nodes {counts.get('ddA', 0)} (N2 = sum k(k+1)/2 = {paper['N2']}; none for a "
        "prismatic proximal joint)",
        "symmetries used: " + "; ".join(summary["symmetries"]),
        *(
            f"mimic joint {m['joint']} = {m['multiplier']:g} * {m['follows']}"
            f" {'-' if m['offset'] < 0 else '+'} {abs(m['offset']):g}:"
            " a link of its own; its dA, ddA and Q_F carry the multiplier (chain rule)"
            for m in summary.get("mimic", [])
        ),
        "paper level never decreases along an edge: "
        + ("yes" if not summary["level_violations"] else f"NO: {summary['level_violations']}"),
    ]
    return "\n".join(lines)
