"""The schema's actors as separate functions: what a general-purpose engine runs as tasks.

Each per-tick node becomes one call `evaluate(node, *input values)` of the node's own
kernel through a one-node `Plan`, the same code the reference evaluator and the workers
run, so an engine that runs one task per node per tick batch does exactly zendyn's work.
Engines' worker processes rebuild the schema once from the run description (`install`).
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

import numpy as np
from zendyn.schema import NodeId, Schema
from zendyn.schema.compute.plan import Plan

from ..core.hosting import SOURCE_KINDS
from ..core.placement import actors
from ..data.description import schema_from_description

__all__ = ["NodeTasks", "evaluate", "install"]


class NodeTasks:
    """Per-node evaluation of one schema: inputs of each actor, constants, one-node plans."""

    def __init__(self, schema: Schema) -> None:
        self.schema = schema
        placed = {n.id for n in actors(schema)}
        self.nodes = [n.id for n in schema.nodes if n.id in placed]  # topological
        self.sink = [NodeId("QD", (s,)) for s in range(1, schema.n + 1)]
        self.sources_ids = [NodeId(k) for k in SOURCE_KINDS]
        whole = Plan(schema)
        constants = whole.constants()
        self._constants = {
            n.id: constants[n.id.kind][whole.slots[n.id]] for n in schema.nodes if n.kind.constant
        }
        self._plans: dict[NodeId, Plan] = {}

    def inputs(self, node_id: NodeId) -> tuple[NodeId, ...]:
        """The per-tick values `node_id` reads (sources and actors; constants are local)."""
        ids = dict.fromkeys(self.schema.node(node_id).input_ids())
        return tuple(i for i in ids if i not in self._constants)

    def evaluate(self, node_id: NodeId, *values: np.ndarray) -> np.ndarray:
        """The node's value (*shape, B) from its `inputs` values, each (*shape, B)."""
        plan = self._plans.get(node_id)
        if plan is None:
            plan = self._plans[node_id] = Plan(self.schema, [node_id])
        slots = plan.allocate(values[0].shape[-1])
        for i, value in zip(self.inputs(node_id), values, strict=True):
            slots[i.kind][plan.slots[i]] = value
        for i in plan.external:
            if i in self._constants:
                slots[i.kind][plan.slots[i]] = self._constants[i]
        return plan.groups[0].run(slots)[0]

    @staticmethod
    def sources(q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, fext: np.ndarray) -> dict:
        """A batch's source values in the plans' layout (ticks last), by source node."""
        arrays = (q, dq, ddq, fext)
        return {
            NodeId(k): np.ascontiguousarray(np.moveaxis(a, 0, -1))
            for k, a in zip(SOURCE_KINDS, arrays, strict=True)
        }


_INSTALLED: dict[str, NodeTasks] = {}


def install(description: dict[str, Any]) -> str:
    """Build the described schema's tasks in this process (once); their digest."""
    text = json.dumps(description, sort_keys=True)
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    if digest not in _INSTALLED:
        _INSTALLED[digest] = NodeTasks(schema_from_description(description))
    return digest


def evaluate(digest: str, node: str, *values: np.ndarray) -> np.ndarray:
    """One task: node `node` (its id as text) of the installed schema `digest`."""
    return _INSTALLED[digest].evaluate(NodeId.parse(node), *values)
