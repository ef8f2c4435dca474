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
- a placement file (JSON, or TOML by its suffix): `{"rules": [{"match": "c", "worker": 1},
  ...]}` or a plain table `{"c": 1, ...}`, first match wins; `match` is a kind (`c`), a node
  (`A/3`), a glob (`ddA/6/*`) or a paper level (`level:III`); `worker` an index into the
  sorted worker ids. Unmatched nodes are placed `balanced`.
- `replicas` and `lanes:K`: data parallelism over batches. The workers form K lanes
  (`replicas`: one per worker), each hosting the whole schema `balanced` over its
  workers; the driver sends each batch to the lane with the fewest in flight (with
  sources on their public keys, batch b to lane b mod K: `lane_for`). Fewer messages and
  hops per tick, at the cost of every lane holding every actor.
- `host:FILE`: the same rules with host names (`{"level:III": "lab2"}`, or `"host": NAME` in
  a rule); what a rule matches is balanced over that host's workers, the rest over all.
"""

from __future__ import annotations

import fnmatch
import functools
import json
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from zendyn.schema import MalformedPayloadError, Node, NodeId, Schema, ZendynError

from .control import PlacementMessage, decode_control

__all__ = ["Placement", "place"]


def tag_of(version: int) -> bytes:
    """The frame tag of placement `version` (see `Placement.tag`)."""
    return str(version).encode()


@dataclass(frozen=True)
class Placement:
    """A versioned assignment of actors to workers.

    With `lanes`, each lane (a group of workers, itself a `Placement`) hosts the whole
    schema and computes the batches the driver sends it (see `lane_for`): data parallelism
    over batches on top of the node parallelism within a lane. `assign` is then empty,
    and `worker_of` refuses.
    """

    version: int
    workers: tuple[str, ...]
    assign: Mapping[NodeId, str]
    lanes: tuple[Placement, ...] = ()

    @functools.cached_property
    def tag(self) -> bytes:
        """What every data frame sent under this placement carries (its version), so a
        receiver can tell another placement's frames without decoding them."""
        return tag_of(self.version)

    def renumbered(self, version: int) -> Placement:
        """The same assignment (and lanes) as placement `version`."""
        lanes = tuple(lane.renumbered(version) for lane in self.lanes)
        return Placement(version, self.workers, self.assign, lanes)

    def lane(self, worker: str) -> tuple[int, Placement]:
        """The lane `worker` belongs to, and its placement (the whole one without lanes; an
        empty one for a worker in no lane, such as one that joined after it was made)."""
        for at, lane in enumerate(self.lanes):
            if worker in lane.workers:
                return at, lane
        return 0, Placement(self.version, (), {}) if self.lanes else self

    def lane_for(self, batch_index: int) -> int:
        """The lane that computes the run's `batch_index`-th batch (first tick // batch) when
        the sources come on their public keys; the driver's links pick the least busy."""
        return batch_index % max(1, len(self.lanes))

    def worker_of(self, node_id: NodeId) -> str | None:
        """The worker hosting `node_id` (None: a source or constant). A laned placement has
        one per lane, so it refuses: ask `lane(worker)` or `lanes[i]` instead."""
        if self.lanes:
            msg = "a placement with lanes hosts every node once per lane; ask a lane"
            raise ValueError(msg)
        return self.assign.get(node_id)

    def hosted(self, worker: str) -> list[NodeId]:
        lane = self.lane(worker)[1]
        return sorted(i for i, w in lane.assign.items() if w == worker)

    def to_json(self) -> str:
        nodes = {w: [str(i) for i in self.hosted(w)] for w in self.workers}
        data: dict[str, Any] = {"version": self.version, "workers": list(self.workers)}
        if self.lanes:
            data["lanes"] = [list(lane.workers) for lane in self.lanes]
        return json.dumps(data | {"nodes": nodes})

    @classmethod
    def from_json(cls, text: str | bytes) -> Placement:
        """The placement a `to_json` text describes; a MalformedPayloadError if it is not
        one (wrong types, node ids or workers that do not add up)."""
        data = decode_control(PlacementMessage, text if isinstance(text, bytes) else text.encode())
        try:
            groups = [list(lane) for lane in data.lanes] if data.lanes else [list(data.workers)]
            if {w for lane in groups for w in lane} - set(data.workers) or set(data.nodes) - set(
                data.workers
            ):
                msg = "lanes or nodes name workers the placement does not list"
                raise ValueError(msg)

            def one(workers: list[str]) -> Placement:
                ids = {NodeId.parse(i): w for w in workers for i in data.nodes.get(w, ())}
                return cls(data.version, tuple(workers), ids)

            if data.lanes:
                lanes = tuple(one(ws) for ws in groups)
                return cls(data.version, tuple(data.workers), {}, lanes)
            return one(list(data.workers))
        except ValueError as exc:
            msg = f"placement message rejected: {exc}"
            raise MalformedPayloadError(msg) from None

    def check(self, schema: Schema) -> None:
        """A MalformedPayloadError unless every lane places each of `schema`'s actors once,
        on one of its own workers, and nothing else."""
        want = {n.id for n in actors(schema)}
        for lane in self.lanes or (self,):
            placed = set(lane.assign)
            if placed != want or set(lane.assign.values()) - set(lane.workers):
                extra, missing = sorted(map(str, placed - want)), sorted(map(str, want - placed))
                msg = (
                    f"placement {self.version} does not fit the schema (extra {extra[:3]}, "
                    f"missing {missing[:3]})"
                )
                raise MalformedPayloadError(msg)


_LINK_OF = {"A": 0, "dA": 0, "ddA": 0, "dAH": 0, "m": -1, "c": -1}  # index of k


def _link(node: Node) -> int:
    """The link k a node belongs to; assembly nodes (per joint s) come after every link."""
    at = _LINK_OF.get(node.id.kind)
    return 10**6 if at is None else node.id.index[at]


def actors(schema: Schema) -> list[Node]:
    """The nodes placed on workers, link-major (see `balanced`), by depth within a link."""
    order = {node.id: at for at, node in enumerate(schema.nodes)}
    nodes = [n for n in schema.nodes if n.kind.computed and not n.kind.constant]
    return sorted(nodes, key=lambda n: (_link(n), n.depth, order[n.id]))


def _balanced(nodes: Sequence[Node], workers: Sequence[str]) -> dict[NodeId, str]:
    weights = [max(1, n.ops.total) for n in nodes]
    total, out, acc = sum(weights), {}, 0
    for node, w in zip(nodes, weights, strict=True):
        share = min(len(workers) - 1, int(len(workers) * (acc + w / 2) / total))
        out[node.id] = workers[share]
        acc += w
    return out


def _lane_count(policy: str) -> int:
    text = policy.removeprefix("lanes:")
    if not text.isdigit() or int(text) < 1:
        msg = f"placement {policy!r}: lanes:K needs a whole number K >= 1"
        raise ZendynError(msg)
    return int(text)


def _by_level(nodes: Sequence[Node], workers: Sequence[str]) -> dict[NodeId, str]:
    levels = sorted({n.paper_level for n in nodes}, key=("0", "I", "II", "III", "IV").index)
    return {n.id: workers[levels.index(n.paper_level) % len(workers)] for n in nodes}


def _matches(node: Node, pattern: str) -> bool:
    if pattern.startswith("level:"):
        return node.paper_level == pattern.removeprefix("level:")
    return pattern == node.id.kind or fnmatch.fnmatchcase(str(node.id), pattern)


def _load_rules(path: Path, target: str) -> list[tuple[str, Any]]:
    """(pattern, target) pairs from a JSON or TOML file: `{"rules": [{"match": P, target:
    T}, ...]}` or a plain table `{P: T, ...}`; first match wins, in file order."""
    try:
        text = path.read_text()
        data = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (OSError, ValueError) as exc:
        msg = f"placement file {path}: {exc}"
        raise ZendynError(msg) from None
    if isinstance(data, dict) and "rules" in data:
        rules = data["rules"]
        if not isinstance(rules, list) or not all(
            isinstance(r, dict) and set(r) == {"match", target} for r in rules
        ):
            msg = f"placement file {path}: each rule must be {{'match': PATTERN, '{target}': ...}}"
            raise ZendynError(msg)
        return [(str(r["match"]), r[target]) for r in rules]
    if isinstance(data, dict) and data:
        return [(str(k), v) for k, v in data.items()]
    msg = f"placement file {path}: expected 'rules' or a table of PATTERN = {target.upper()}"
    raise ZendynError(msg)


def _by_rules(
    nodes: Sequence[Node], groups: Mapping[Any, Sequence[str]], rules: list[tuple[str, Any]],
    everyone: Sequence[str], source: str,
) -> dict[NodeId, str]:  # fmt: skip
    """Nodes a rule matches go to its group of workers (balanced within the group); the rest
    are balanced over `everyone`."""
    for _, target in rules:
        if target not in groups:
            known = ", ".join(map(str, groups)) or "none"
            msg = f"{source}: {target!r} names no live worker (live: {known})"
            raise ZendynError(msg)
    chosen: dict[Any, list[Node]] = {}
    rest: list[Node] = []
    for node in nodes:
        hit = [target for pattern, target in rules if _matches(node, pattern)]
        (chosen.setdefault(hit[0], []) if hit else rest).append(node)
    out: dict[NodeId, str] = {}
    for target, group in chosen.items():
        out |= _balanced(group, groups[target])
    return out | (_balanced(rest, everyone) if rest else {})


def place(
    schema: Schema,
    workers: Sequence[str],
    policy: str = "balanced",
    version: int = 1,
    hosts: Mapping[str, str] | None = None,
) -> Placement:
    """Assign every actor of `schema` to one of `workers` (sorted) by `policy`; `hosts`
    (worker -> host name) serves the `host:FILE` policy."""
    if not workers:
        msg = "no live worker to place the actors on"
        raise ZendynError(msg)
    ws = sorted(workers)
    nodes = actors(schema)
    if policy == "replicas" or policy.startswith("lanes:"):
        count = len(ws) if policy == "replicas" else _lane_count(policy)
        every = min(count, len(ws))
        lanes = tuple(
            Placement(version, tuple(ws[at::every]), _balanced(nodes, ws[at::every]))
            for at in range(every)
        )
        return Placement(version, tuple(ws), {}, lanes) if len(lanes) > 1 else lanes[0]
    if policy == "balanced":
        assign = _balanced(nodes, ws)
    elif policy == "level":
        assign = _by_level(nodes, ws)
    elif policy.startswith("host:"):
        path = Path(policy.removeprefix("host:"))
        on: dict[Any, list[str]] = {}
        for w in ws:
            on.setdefault((hosts or {}).get(w, "?"), []).append(w)
        assign = _by_rules(nodes, on, _load_rules(path, "host"), ws, f"placement {policy}")
    else:
        path = Path(policy.removeprefix("file:"))
        if not path.is_file():
            msg = (
                f"placement {policy!r}: expected balanced, level, replicas, lanes:K, host:FILE"
                " or a placement file"
            )
            raise ZendynError(msg)
        groups = {i: [w] for i, w in enumerate(ws)}
        assign = _by_rules(nodes, groups, _load_rules(path, "worker"), ws, f"placement {policy}")
    return Placement(version, tuple(ws), assign)
