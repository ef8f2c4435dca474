"""The processes of the dora-rs peer's dataflow (zendyn.actors.peers.dora_flow), started
by `dora run`. Not meant to be started by hand.

A worker node computes its actors with zendyn's own plan, kernels and pure core
(`WorkerState` decides what an arrival makes ready, `Batches` holds the values), so the
comparison measures the runtimes, not the arithmetic. The driver node streams batches
through the dataflow with the peers' measuring protocol (zendyn.actors.peers.measure),
checks every result against the reference, and writes its rows to `--out`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from dora import Node
from zendyn.schema import NodeId, constant_values

from ..core.batches import Batches
from ..core.hosting import LOADS, pack_sources
from ..core.state import Duplicate, WorkerState
from ..data.description import schema_from_description
from .dora_flow import Flow, input_id, output_id
from .measure import measure

__all__ = ["main"]

WAIT_S = 60.0  # the longest a node waits for its next event before giving up


def _frame(event: dict[str, Any]) -> tuple[int, int, np.ndarray]:
    """An input event's batch, tick count and values (L, ticks)."""
    meta = event["metadata"]
    count = int(meta["count"])
    values = event["value"].to_numpy(zero_copy_only=False)
    return int(meta["first"]), count, values.reshape(-1, count)


def _send(node: Node, output: str, first: int, values: np.ndarray) -> None:
    """A frame (L, ticks) out on `output`."""
    flat = np.ascontiguousarray(values).ravel()
    node.send_output(output, pa.array(flat), {"first": first, "count": values.shape[-1]})


def worker(flow: Flow, name: str, window: int) -> None:
    """Host `name`'s actors until the driver's frames end."""
    hosting = flow.hosting(name)
    constants = constant_values(flow.schema)
    batches = Batches(hosting, {i: constants[i] for i in hosting.constants}, window, time.time)
    state = WorkerState(hosting.wiring)
    channel = {input_id(c): c for c in hosting.wiring.channels}
    outputs = {d: output_id(d) for d in hosting.outputs}
    node = Node()
    while (event := node.next(timeout=WAIT_S)) is not None:
        if event["type"] in ("STOP", "ERROR") or (
            event["type"] == "INPUT_CLOSED" and event["id"] == "from_src"
        ):
            break
        if event["type"] != "INPUT":
            continue
        first, count, values = _frame(event)
        now = time.time()
        c = channel[event["id"]]
        advance = state.arrived(first, c, now)
        if isinstance(advance, Duplicate):
            continue
        batches.arrive(first, count, c, values.T, now)
        if advance.fires:
            batches.fire(first, advance.fires)
        for dst in advance.sends:
            _send(node, outputs[dst], first, batches.link(first, dst))
            batches.sent(first, dst)
        if advance.release:
            batches.release(first)


class DoraDriver:
    """The peers' `Engine` over the dataflow: sources out to the worker nodes, Q_D back."""

    def __init__(self, flow: Flow, node: Node) -> None:
        self.flow, self.node = flow, node
        self.feeds = {w: flow.feeds(w) for w in flow.names}
        self.sinks = {w: [s.index[0] - 1 for s in flow.sinks(w)] for w in flow.names}
        self.batch = 0
        self.open: dict[int, tuple[np.ndarray, set[str]]] = {}  # batch -> tau, senders due

    def submit(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, fext: np.ndarray) -> int:
        first, self.batch = self.batch, self.batch + 1
        arrays = {"q": q, "dq": dq, "ddq": ddq, "fext": fext}
        loads = bool(np.count_nonzero(fext))  # zero loads left off, as zendyn's driver does
        serving = self.flow.serving(first)
        for w in serving:
            ids: list[NodeId] = [i for i in self.feeds[w] if loads or i.kind != LOADS]
            _send(self.node, f"to_{w}", first, pack_sources(arrays, ids).T)
        due = {w for w in serving if self.sinks[w]}
        self.open[first] = (np.empty((len(q), self.flow.schema.n)), due)
        return first

    def result(self, first: int) -> np.ndarray:
        due = self.open[first][1]
        while due:
            event = self.node.next(timeout=WAIT_S)
            if event is None or event["type"] != "INPUT":
                msg = f"dora driver: batch {first} incomplete, the dataflow sent {event!r}"
                raise RuntimeError(msg)
            batch, _, values = _frame(event)
            sender = event["id"].removeprefix("from_")
            got, waiting = self.open[batch]
            got[:, self.sinks[sender]] = values.T
            waiting.discard(sender)
        return self.open.pop(first)[0]


def driver(flow: Flow, batches: list[int], window: int, seconds: float, out: Path) -> None:
    """Measure every batch size through the dataflow, then write the rows."""
    started = time.time()
    engine = DoraDriver(flow, Node())
    rows = [measure(engine, flow.schema, b, window, seconds) for b in batches]
    out.write_text(json.dumps({"started": started, "rows": rows}))


def main() -> int:
    p = argparse.ArgumentParser(prog="python -m zendyn.actors.peers.dora_node")
    p.add_argument("--description", type=Path, required=True)
    p.add_argument("--mode", required=True)
    p.add_argument("--workers", type=int, required=True)
    p.add_argument("--window", type=int, default=8)
    p.add_argument("--name", help="a worker node's name; the driver without it")
    p.add_argument("--batches", default="1")
    p.add_argument("--seconds", type=float, default=2.0)
    p.add_argument("--out", type=Path)
    args = p.parse_args()
    schema = schema_from_description(json.loads(args.description.read_text()))
    flow = Flow(schema, args.workers, args.mode)
    if args.name is not None:
        worker(flow, args.name, args.window)
    else:
        assert args.out is not None
        batches = [int(b) for b in args.batches.split(",")]
        driver(flow, batches, args.window, args.seconds, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
