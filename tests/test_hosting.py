"""A whole run simulated in one process: every worker's hosting and state machine, real
link layouts and the real wire format, messages delivered in random order. No network:
this checks the protocol itself reproduces the reference evaluator exactly."""

from __future__ import annotations

import numpy as np
import pytest
from zendyn.actors.hosting import (
    SINK,
    SOURCE,
    SOURCE_KINDS,
    cycle_links,
    host,
    link_nodes,
    pack,
    pack_sources,
    unpack,
)
from zendyn.actors.placement import place
from zendyn.actors.state import Channel, Duplicate, Fire, Release, Send, WorkerState
from zendyn.actors.wire import decode, encode
from zendyn.schema import Evaluator, Plan, build_schema, load_robot


def simulate(
    robot: str, workers: int, policy: str, batch: int, ticks: int, seed: int,
    cyclic: bool = False, sources: str = "link",
) -> None:  # fmt: skip
    schema = build_schema(load_robot(robot))
    placement = place(schema, [f"w{i}" for i in range(workers)], policy)
    assert bool(cycle_links(schema, placement)) == cyclic
    consts = Plan(schema, [n.id for n in schema.nodes if n.kind.constant])
    cvals = consts.constants()
    rng = np.random.default_rng(seed)
    q, dq, ddq = (rng.uniform(-2, 2, (ticks, schema.n)) for _ in range(3))
    fext = rng.normal(size=(ticks, schema.n, 6))
    sides = {}
    for w in placement.workers:
        h = host(schema, placement, w, sources)
        const = h.plan.constant_arrays({i: cvals[i.kind][consts.slots[i]] for i in h.constants})
        sides[w] = (h, WorkerState(h.wiring), const, {})
    inbox = []
    feeds = link_nodes(schema, placement, SOURCE)  # what the driver sends each worker
    assert all(Channel(SOURCE) in sides[w][0].wiring.channels for w in feeds) == (sources == "link")
    for first in range(0, ticks, batch):
        part = slice(first, first + batch)
        arrays = {k: a[part] for k, a in zip(SOURCE_KINDS, (q, dq, ddq, fext), strict=True)}
        if sources == "link":
            for w, ids in feeds.items():
                frame = pack_sources(arrays, ids)
                inbox.append((w, Channel(SOURCE), encode("r", first, frame)))
            continue
        for kind, arr in arrays.items():
            for w, (h, *_rest) in sides.items():
                if Channel(kind, key=True) in h.wiring.channels:
                    inbox.append((w, Channel(kind, key=True), encode("r", first, arr)))
    tau = np.full((ticks, schema.n), np.nan)
    while inbox:
        w, channel, payload = inbox.pop(rng.integers(len(inbox)))
        if w == SINK:
            frame = decode(payload, "r")
            cols = [
                i.index[0] - 1
                for i in sorted(
                    n for n, o in placement.assign.items() if o == channel.sender and n.kind == "QD"
                )
            ]
            tau[frame.first : frame.first + frame.count, cols] = frame.values
            continue
        h, state, const, batches = sides[w]
        frame = decode(payload, "r")
        todo = state.arrived(frame.first, channel, 0.0)
        assert not any(isinstance(t, Duplicate) for t in todo)
        if frame.first not in batches:
            batches[frame.first] = h.plan.fill(h.plan.allocate(frame.count), const)
        values = batches[frame.first]
        unpack(values, h.inputs[channel], frame.values)
        for ins in todo:
            if isinstance(ins, Fire):
                h.plan.groups[ins.group].run(values)
            elif isinstance(ins, Send):
                data = pack(values, h.outputs[ins.dst], frame.count)
                channel = Channel(w, ins.dst.depth)  # with a depth: a part, in a worker cycle
                inbox.append(
                    (ins.dst.receiver, channel, encode("r", ins.batch, data, ticks_last=True))
                )
            elif isinstance(ins, Release):
                del batches[ins.batch]
    assert all(not s[3] and not s[1].pending for s in sides.values())
    ref = Evaluator(schema)(q, dq, ddq, fext).tau
    assert not np.isnan(tau).any()
    assert np.max(np.abs(tau - ref) / np.maximum(1, np.abs(ref))) <= 1e-12


@pytest.mark.parametrize(
    ("robot", "workers", "policy", "batch", "sources"),
    [
        ("ur5", 3, "balanced", 1, "link"),
        ("ur5", 3, "level", 4, "keys"),
        ("panda", 2, "balanced", 7, "keys"),
        ("panda", 5, "balanced", 130, "link"),
    ],
)
def test_simulated_run_equals_the_reference(
    robot: str, workers: int, policy: str, batch: int, sources: str
) -> None:
    simulate(robot, workers, policy, batch, ticks=3 * batch + 2, seed=workers, sources=sources)


@pytest.mark.parametrize(("workers", "batch"), [(2, 1), (2, 5), (2, 130)])
def test_a_placement_with_a_cycle_of_workers_completes(workers: int, batch: int) -> None:
    """`level` on 2 workers puts II and IV on w0, III on w1: w0 -> w1 -> w0. The links of
    the cycle go in parts by depth, the workers fire depth by depth, and nothing waits
    for itself (one message per link would deadlock here)."""
    simulate("panda", workers, "level", batch, ticks=2 * batch + 1, seed=batch, cyclic=True)
