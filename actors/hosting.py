"""What one worker does under one placement: its plan, channels and link layouts. No I/O.

A worker computes the actors placed on it with one `Plan` (kinds vectorised together).
Its inputs come on channels: `src:q`, `src:dq`, `src:ddq`, `src:fext` (the run's source
keys) and `w:<worker>` (one coalesced message per batch from each worker that feeds it).
It sends one coalesced message per batch to every worker that reads its values, and to
the `sink` for Q_D. A link's layout is the sorted list of the nodes it carries, each
flattened, so sender and receiver agree on it from the placement alone.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from zendyn.schema import NodeId, Plan, Schema
from zendyn.schema.reference import SPLIT_MIN_BATCH

from .placement import Placement
from .state import Wiring, wire

__all__ = ["SINK", "SOURCE_KINDS", "Field", "Hosting", "host", "link_nodes", "pack", "unpack"]

SINK = "sink"
SOURCE_KINDS = ("q", "dq", "ddq", "fext")


@dataclass(frozen=True)
class Field:
    """One node's place in a plan's values and in a link message."""

    node: NodeId
    slot: int
    shape: tuple[int, ...]

    @property
    def size(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64))


def owner(placement: Placement, node_id: NodeId) -> str | None:
    """The worker hosting a node, `src` for sources, None for constants."""
    if node_id.kind in SOURCE_KINDS:
        return "src"
    return placement.assign.get(node_id)


def link_nodes(schema: Schema, placement: Placement, src: str) -> dict[str, list[NodeId]]:
    """Destination -> sorted nodes hosted by `src` that the destination reads."""
    consumers = schema.consumers()
    out: dict[str, set[NodeId]] = {}
    for node_id in placement.hosted(src):
        for reader in consumers[node_id]:
            dst = placement.assign.get(reader)
            if dst is not None and dst != src:
                out.setdefault(dst, set()).add(node_id)
        if node_id.kind == "QD":
            out.setdefault(SINK, set()).add(node_id)
    return {dst: sorted(ids) for dst, ids in sorted(out.items())}


@dataclass(frozen=True)
class Hosting:
    worker: str
    version: int
    plan: Plan
    wiring: Wiring
    inputs: Mapping[str, tuple[Field, ...]]  # channel -> what it fills
    outputs: Mapping[str, tuple[Field, ...]]  # destination -> what it carries
    constants: tuple[NodeId, ...]  # constant inputs, fetched once


def host(schema: Schema, placement: Placement, worker: str, batch: int = 1) -> Hosting:
    """The hosting of `worker` under `placement`, laid out for batches of `batch` ticks."""
    plan = Plan(schema, placement.hosted(worker), split=batch >= SPLIT_MIN_BATCH)
    channel_of: dict[NodeId, str | None] = {}
    inputs: dict[str, list[Field]] = {}
    for node_id in plan.external:
        who = owner(placement, node_id)
        channel = None if who is None else f"src:{node_id.kind}" if who == "src" else f"w:{who}"
        channel_of[node_id] = channel
        if channel is not None:
            field = Field(node_id, plan.slots[node_id], schema.node(node_id).shape)
            inputs.setdefault(channel, []).append(field)
    outputs = {
        dst: tuple(Field(i, plan.slots[i], schema.node(i).shape) for i in ids)
        for dst, ids in link_nodes(schema, placement, worker).items()
    }
    wiring = wire(plan, channel_of, {dst: [f.node for f in fs] for dst, fs in outputs.items()})
    constants = tuple(i for i, c in channel_of.items() if c is None)
    return Hosting(
        worker,
        placement.version,
        plan,
        wiring,
        {c: tuple(sorted(fs, key=lambda f: f.node)) for c, fs in inputs.items()},
        outputs,
        constants,
    )


def pack(values: Mapping[str, np.ndarray], fields: tuple[Field, ...], ticks: int) -> np.ndarray:
    """A link message's values, (ticks, L): each field's node flattened, in order."""
    parts = [values[f.node.kind][f.slot].reshape(f.size, ticks) for f in fields]
    return np.concatenate(parts, axis=0).T if parts else np.zeros((ticks, 0))


def unpack(values: dict[str, np.ndarray], fields: tuple[Field, ...], frame: np.ndarray) -> None:
    """Write a message's values (ticks, L) into the plan's value arrays."""
    frame = frame.reshape(len(frame), -1)
    at = 0
    for f in fields:
        block = frame[:, at : at + f.size]
        values[f.node.kind][f.slot] = block.T.reshape(*f.shape, -1)
        at += f.size
