"""Placement: which live worker hosts which actor. Deterministic, so every process that
computes it from the same schema and worker list gets the same answer.

Sources (q, dq, ddq, fext) belong to the run's source and constants (H, FG, base) to the
run itself; every other node is an actor placed on a worker. Policies:
- `balanced` (default): nodes in link-major order (the geometry and elements of link 1,
  then link 2, ..., the assembly last; by depth within each), cut into contiguous runs of
  equal operation count, one per worker. The work is balanced and the workers form a
  pipeline whose links carry mostly scalars (m, c) and few matrices: for UR5 on three
  workers, 921 values per tick, against 1381 for a depth-major order.
- `level`: one paper level per worker group (II, III and IV round-robin on the workers).
- a JSON placement file: `{"rules": [{"match": "c", "worker": 1}, ...]}`, first match wins;
  `match` is a kind (`c`), a node (`A/3`), a glob (`ddA/6/*`) or a paper level (`level:III`);
  `worker` an index into the sorted worker ids. Unmatched nodes are placed `balanced`.
"""

from __future__ import annotations

import fnmatch
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from zendyn.schema import Node, NodeId, Schema, ZendynError

__all__ = ["Placement", "place"]


@dataclass(frozen=True)
class Placement:
    """A versioned assignment of actors to workers."""

    version: int
    workers: tuple[str, ...]
    assign: Mapping[NodeId, str]

    def hosted(self, worker: str) -> list[NodeId]:
        return sorted(i for i, w in self.assign.items() if w == worker)

    def to_json(self) -> str:
        nodes = {w: [str(i) for i in self.hosted(w)] for w in self.workers}
        return json.dumps({"version": self.version, "workers": list(self.workers), "nodes": nodes})

    @classmethod
    def from_json(cls, text: str | bytes) -> Placement:
        data = json.loads(text)
        assign = {NodeId.parse(i): w for w, ids in data["nodes"].items() for i in ids}
        return cls(int(data["version"]), tuple(data["workers"]), assign)


_LINK_OF = {"A": 0, "dA": 0, "ddA": 0, "dAH": 0, "m": -1, "c": -1}  # index of k


def _link(node: Node) -> int:
    """The link k a node belongs to; assembly nodes (per joint s) come after every link."""
    at = _LINK_OF.get(node.id.kind)
    return 10**6 if at is None else node.id.index[at]


def actors(schema: Schema) -> list[Node]:
    """The nodes placed on workers, link-major (see `balanced`), by depth within a link."""
    order = {node.id: at for at, node in enumerate(schema.nodes)}
    nodes = [n for n in schema.nodes if n.kind.kernel is not None and not n.kind.constant]
    return sorted(nodes, key=lambda n: (_link(n), n.depth, order[n.id]))


def _balanced(nodes: Sequence[Node], workers: Sequence[str]) -> dict[NodeId, str]:
    weights = [max(1, n.ops.total) for n in nodes]
    total, out, acc = sum(weights), {}, 0
    for node, w in zip(nodes, weights, strict=True):
        share = min(len(workers) - 1, int(len(workers) * (acc + w / 2) / total))
        out[node.id] = workers[share]
        acc += w
    return out


def _by_level(nodes: Sequence[Node], workers: Sequence[str]) -> dict[NodeId, str]:
    levels = sorted({n.paper_level for n in nodes}, key=("0", "I", "II", "III", "IV").index)
    return {n.id: workers[levels.index(n.paper_level) % len(workers)] for n in nodes}


def _matches(node: Node, pattern: str) -> bool:
    if pattern.startswith("level:"):
        return node.paper_level == pattern.removeprefix("level:")
    return pattern == node.id.kind or fnmatch.fnmatchcase(str(node.id), pattern)


def _from_rules(
    nodes: Sequence[Node], workers: Sequence[str], rules: list[dict[str, Any]], source: str
) -> dict[NodeId, str]:
    out: dict[NodeId, str] = {}
    for rule in rules:
        if not isinstance(rule, dict) or set(rule) != {"match", "worker"}:
            msg = f"{source}: each rule must be {{'match': PATTERN, 'worker': INDEX}}, got {rule}"
            raise ZendynError(msg)
        if not isinstance(rule["worker"], int) or not 0 <= rule["worker"] < len(workers):
            msg = f"{source}: worker {rule['worker']!r} is not an index below {len(workers)}"
            raise ZendynError(msg)
    rest: list[Node] = []
    for node in nodes:
        hit = [r["worker"] for r in rules if _matches(node, str(r["match"]))]
        if hit:
            out[node.id] = workers[hit[0]]
        else:
            rest.append(node)
    return out | (_balanced(rest, workers) if rest else {})


def place(
    schema: Schema, workers: Sequence[str], policy: str = "balanced", version: int = 1
) -> Placement:
    """Assign every actor of `schema` to one of `workers` (sorted) by `policy`."""
    if not workers:
        msg = "no live worker to place the actors on"
        raise ZendynError(msg)
    ws = sorted(workers)
    nodes = actors(schema)
    if policy == "balanced":
        assign = _balanced(nodes, ws)
    elif policy == "level":
        assign = _by_level(nodes, ws)
    else:
        path = Path(policy.removeprefix("file:"))
        try:
            rules = json.loads(path.read_text())["rules"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            want = "balanced, level or a JSON file with 'rules'"
            msg = f"placement {policy!r}: expected {want} ({exc})"
            raise ZendynError(msg) from None
        assign = _from_rules(nodes, ws, rules, str(path))
    return Placement(version, tuple(ws), assign)
