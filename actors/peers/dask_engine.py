"""Dask distributed as a peer: a `LocalCluster` of worker processes, one task per actor
per tick batch, each batch one task graph handed to the scheduler."""

from __future__ import annotations

from typing import Any

import numpy as np
from distributed import Client, LocalCluster

from .tasks import NodeTasks, evaluate, install

__all__ = ["DaskEngine"]


class DaskEngine:
    """The schema as a Dask graph per batch, on `workers` single-threaded processes."""

    mode = "tasks"

    def __init__(self, tasks: NodeTasks, description: dict[str, Any], workers: int) -> None:
        self.tasks = tasks
        self.cluster = LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
            dashboard_address=None, worker_dashboard_address=None,
        )  # fmt: skip
        self.client = Client(self.cluster)
        digests = self.client.run(install, description)
        self.digest = install(description)
        assert set(digests.values()) == {self.digest}
        self._batch = 0

    def submit(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, fext: np.ndarray) -> Any:
        self._batch += 1
        b, t = self._batch, self.tasks
        graph: dict[Any, Any] = {(str(i), b): v for i, v in t.sources(q, dq, ddq, fext).items()}
        for node in t.nodes:
            args = [(str(i), b) for i in t.inputs(node)]
            graph[(str(node), b)] = (evaluate, self.digest, str(node), *args)
        return self.client.get(graph, [(str(i), b) for i in t.sink], sync=False)

    def result(self, handle: Any) -> np.ndarray:
        return np.stack(self.client.gather(handle), axis=-1)

    def close(self) -> None:
        self.client.close()
        self.cluster.close()
