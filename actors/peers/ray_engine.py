"""Ray as a peer, in its two fastest modes: actor calls, and a compiled graph.

Both host the actors on `workers` Ray actors placed as zendyn places them (balanced), so
the engines differ in how messages travel, not in who computes what. `actors`: one actor
method call per node per batch, object refs as edges. `compiled`: the same calls bound
once into a Ray compiled graph (shared-memory channels, a static schedule per actor).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import ray
from ray.dag import InputNode, MultiOutputNode

from ..core.placement import place
from .tasks import NodeTasks, evaluate, install

__all__ = ["RAY_MODES", "RayEngine"]

RAY_MODES = ("actors", "compiled")


@ray.remote(num_cpus=0)
class _Host:
    """One Ray actor hosting a share of the schema's actors."""

    def __init__(self, description: dict[str, Any]) -> None:
        self.digest = install(description)

    def evaluate(self, node: str, *values: np.ndarray) -> np.ndarray:
        return evaluate(self.digest, node, *values)


class RayEngine:
    """The schema on `workers` Ray actors, called per node (`actors`) or compiled."""

    def __init__(
        self, tasks: NodeTasks, description: dict[str, Any], workers: int, mode: str, window: int
    ) -> None:
        self.tasks, self.mode = tasks, mode
        names = [f"w{k}" for k in range(workers)]
        hosts = {w: _Host.remote(description) for w in names}  # type: ignore[attr-defined]
        ray.get([h.__ray_ready__.remote() for h in hosts.values()])
        placement = place(tasks.schema, names)
        self.host = {i: hosts[placement.assign[i]] for i in tasks.nodes}
        self.compiled = self._compile(window) if mode == "compiled" else None

    def _compile(self, window: int) -> Any:
        t = self.tasks
        with InputNode() as given:
            nodes: dict[Any, Any] = {i: given[k] for k, i in enumerate(t.sources_ids)}
            for node in t.nodes:
                args = [nodes[i] for i in t.inputs(node)]
                nodes[node] = self.host[node].evaluate.bind(str(node), *args)
            dag = MultiOutputNode([nodes[i] for i in t.sink])
        return dag.experimental_compile(_max_inflight_executions=window)

    def submit(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, fext: np.ndarray) -> Any:
        t, values = self.tasks, self.tasks.sources(q, dq, ddq, fext)
        if self.compiled is not None:
            return self.compiled.execute(*(values[i] for i in t.sources_ids))
        refs: dict[Any, Any] = {i: ray.put(v) for i, v in values.items()}
        for node in t.nodes:
            args = (refs[i] for i in t.inputs(node))
            refs[node] = self.host[node].evaluate.remote(str(node), *args)
        return [refs[i] for i in t.sink]

    def result(self, handle: Any) -> np.ndarray:
        return np.stack(ray.get(handle), axis=-1)

    def close(self) -> None:
        if self.compiled is not None:
            self.compiled.teardown()
        for h in set(self.host.values()):
            ray.kill(h)
