"""A dora-rs dataflow from a zendyn placement: which node feeds which, under which ids.

`balanced`: a dora node per worker of zendyn's `balanced` placement over the same workers,
hosting that worker's actors; every zendyn link (one message per batch, or a part per
emerged depth inside a cycle of workers) is a dora output of its sender and an input of
its receiver. `replicas`: as many nodes, each hosting the whole schema, the batches dealt
round robin. The `driver` node is the source and the sink, as zendyn's driver is.
Every frame is a flat float64 Arrow array, ticks last, with `first` and `count` metadata.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

from zendyn.schema import NodeId, Schema

from ..core.hosting import SINK, SOURCE, Hosting, host, link_nodes
from ..core.placement import Placement, place
from ..core.state import Channel, Dest

__all__ = ["DORA_MODES", "DRIVER", "Flow", "input_id", "output_id"]

DORA_MODES = ("balanced", "replicas")
DRIVER = "driver"


def output_id(dest: Dest) -> str:
    """A link's output id at its sender: `to_<receiver>[_d<depth>]`."""
    return f"to_{dest.receiver}" + ("" if dest.depth is None else f"_d{dest.depth}")


def input_id(channel: Channel) -> str:
    """A channel's input id at its receiver: `from_<sender>[_d<depth>]`."""
    return f"from_{channel.sender}" + ("" if channel.depth is None else f"_d{channel.depth}")


@dataclass(frozen=True)
class Flow:
    """The dataflow of `schema` over `workers` worker nodes in `mode` (`DORA_MODES`)."""

    schema: Schema
    workers: int
    mode: str

    @property
    def names(self) -> list[str]:
        return [f"w{k}" for k in range(self.workers)]

    @cached_property
    def placements(self) -> dict[str, Placement]:
        """Per worker node, the placement it hosts its share under."""
        if self.mode == "replicas":
            return {w: place(self.schema, [w]) for w in self.names}
        whole = place(self.schema, self.names)
        return dict.fromkeys(self.names, whole)

    def hosting(self, worker: str) -> Hosting:
        """What worker node `worker` computes, reads and sends (zendyn's own hosting)."""
        return host(self.schema, self.placements[worker], worker)

    def feeds(self, worker: str) -> list[NodeId]:
        """The sources the driver sends `worker`, in their link's order."""
        return link_nodes(self.schema, self.placements[worker], SOURCE).get(worker, [])

    def sinks(self, worker: str) -> list[NodeId]:
        """The Q_D nodes `worker` sends the driver, in their link's order."""
        return link_nodes(self.schema, self.placements[worker], worker).get(SINK, [])

    def serving(self, batch: int) -> list[str]:
        """The worker nodes that compute batch number `batch`."""
        return [self.names[batch % self.workers]] if self.mode == "replicas" else self.names

    def nodes(self) -> list[dict[str, object]]:
        """The dataflow's nodes: id, inputs (id -> `node/output`) and outputs."""
        out: list[dict[str, object]] = []
        driver_inputs = {f"from_{w}": f"{w}/to_{SINK}" for w in self.names if self.sinks(w)}
        out.append({"id": DRIVER, "inputs": driver_inputs,
                    "outputs": [f"to_{w}" for w in self.names if self.feeds(w)]})  # fmt: skip
        for w in self.names:
            h = self.hosting(w)
            inputs = {}
            for c in h.wiring.channels:
                sender = DRIVER if c.sender == SOURCE else c.sender
                inputs[input_id(c)] = f"{sender}/{output_id(Dest(w, c.depth))}"
            out.append({"id": w, "inputs": inputs, "outputs": [output_id(d) for d in h.outputs]})
        return out
