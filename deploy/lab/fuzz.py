"""Malformed messages for every key a run's workers, driver and dashboard read, and what
each reader must count of them: the fuzz test's flood and the scenarios' `fuzz` fault.

Frames: random bytes, truncated, oversized, wrong magic, another run's, wrong shape, off
the batch grid, more ticks than a batch, non-finite values, and a well-formed frame with a
stale placement tag. Control messages: JSON of wrong types, nulls and huge numbers.
"""

from __future__ import annotations

import json
import random
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import zenoh
from zendyn.actors.core.hosting import host
from zendyn.actors.core.placement import Placement
from zendyn.actors.data.bus import matched
from zendyn.actors.data.keys import RunKeys
from zendyn.actors.data.wire import encode
from zendyn.schema import Schema

__all__ = ["Flood", "flood"]

Make = Callable[[random.Random], bytes]
Target = tuple[str, Make]  # (key, a generator of one malformed message for it)


def _frames(run: str, batch: int, shape: tuple[int, ...], ticks_last: bool) -> list[Make]:
    """Generators of malformed frames for a key that expects `shape` per tick."""

    def good(first: int = 0, count: int = batch, of: tuple[int, ...] = shape) -> bytes:
        values = np.zeros((*of, count) if ticks_last else (count, *of))
        return encode(run, first, values, ticks_last=ticks_last)

    nan = np.full((*shape, batch) if ticks_last else (batch, *shape), np.nan)
    return [
        lambda r: r.randbytes(r.randrange(0, 300)),
        lambda r: good()[: r.randrange(1, len(good()))],  # truncated
        lambda r: good() + r.randbytes(64),  # oversized
        lambda r: b"XXXX" + good()[4:],  # wrong magic
        lambda r: encode("other-run", 0, np.zeros((batch, *shape))),  # another run's
        lambda r: good(of=(*shape, 2)),  # wrong shape
        lambda r: good(first=3),  # off the batch grid
        lambda r: good(count=batch + 1),  # more ticks than a batch
        lambda r: encode(run, 0, nan, ticks_last=ticks_last),  # non-finite
    ]


def _json_garbage() -> list[Make]:
    """Generators of malformed JSON control messages."""
    values: list[object] = [None, "x", -1, 2**80, 1e308, [], {}, [1, 2], {"a": None}]
    return [
        lambda r: r.randbytes(r.randrange(0, 200)),
        lambda r: json.dumps({"version": r.choice(values), "pid": 1, "actors": 3}).encode(),
        lambda r: json.dumps({"version": 9, "workers": None, "nodes": {}}).encode(),
        lambda r: json.dumps(
            {"version": 99, "workers": ["w0"], "nodes": {"w0": ["c/9/9"]}}
        ).encode(),
        lambda r: json.dumps(r.choice(values)).encode(),
        lambda r: b'{"version": 1e999, "time": NaN}',
        lambda r: json.dumps({"time": 1.0, "frames": "many"}).encode(),
        lambda r: json.dumps({"worker": "w0", "groups": [[None]]}).encode(),
    ]


def _await_readers(session: zenoh.Session, keys: list[str], timeout: float = 10.0) -> None:
    """Return once `session` knows a subscriber of each of `keys` (at most `timeout`): a
    session opened just before a flood may not know the run's subscribers yet, and Zenoh
    drops a put with no known reader (a scenario lost 332 of 2,835 so after a fixed 0.5 s
    wait)."""
    publishers = [session.declare_publisher(key) for key in keys]
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline and not all(map(matched, publishers)):
            time.sleep(0.05)
    finally:
        for p in publishers:
            p.undeclare()


@dataclass
class Flood:
    """The malformed messages of one round, by who reads them, and what was sent so far."""

    to_workers: list[Target]  # data frames, each key read by one worker
    stale: tuple[str, bytes]  # a good source frame with placement tag 0 (a worker's input)
    to_sinks: list[Target]  # results to the driver
    to_ready: list[Target]  # ready messages to the driver
    to_all_workers: list[Target]  # @placement and @stop: every worker reads each
    to_dashboard: list[Target]  # inputs, results and telemetry a dashboard reads
    sent: dict[str, int] = field(default_factory=dict)  # by list name, and "stale"

    def round(self, dashboard: bool = True) -> list[tuple[str, str, Make]]:
        """(reader list, key, generator): one message for each, the dashboard's too if
        `dashboard`, and the stale frame last (as `stale`)."""
        names = ["to_workers", "to_sinks", "to_ready", "to_all_workers"]
        names += ["to_dashboard"] if dashboard else []
        stale: Make = lambda r: self.stale[1]  # noqa: E731
        out = [(name, key, make) for name in names for key, make in getattr(self, name)]
        return [*out, ("stale", self.stale[0], stale)]

    def send(
        self, session: zenoh.Session, rng: random.Random, count: int, dashboard: bool = True
    ) -> None:
        """Put `count` messages, round after round, each blocking until Zenoh takes it, once
        Zenoh knows a reader of every key (see `_await_readers`)."""
        block = zenoh.CongestionControl.BLOCK
        messages = self.round(dashboard)
        _await_readers(session, sorted({key for _, key, _ in messages}))
        for at in range(count):
            name, key, make = messages[at % len(messages)]
            tag = b"0" if name == "stale" else None  # placement version 0: long replaced
            session.put(key, make(rng), attachment=tag, congestion_control=block)
            self.sent[name] = self.sent.get(name, 0) + 1

    def expected(self, workers: int) -> dict[str, int]:
        """What the run's counters must have grown by: the workers' and the driver's
        malformed payloads, stale results, the driver's malformed ready messages, and each
        worker's malformed placements and stops."""
        sent = self.sent.get
        return {
            "malformed_payloads": sent("to_workers", 0) + sent("to_sinks", 0),
            "stale_results": sent("stale", 0),
            "malformed_ready": sent("to_ready", 0),
            "malformed_control_per_worker": sent("to_all_workers", 0),
            "workers": workers,
        }


def flood(schema: Schema, placement: Placement, run: str, batch: int) -> Flood:
    """The malformed messages for run `run` of `schema` under `placement` (which keys each
    worker reads) at batch size `batch`."""
    keys, n = RunKeys(run), schema.n
    to_workers = [
        (keys.channel(channel, w), make)
        for w in placement.workers
        for channel, fields in host(schema, placement, w, "link").inputs.items()
        for make in _frames(run, batch, (sum(f.width for f in fields),), ticks_last=True)
    ]
    first = placement.workers[0]
    # a source frame of placement 0, in a layout of its own: stale, never malformed
    stale = (keys.link("src", first), encode(run, 0, np.zeros((7, batch)), ticks_last=True))
    to_sinks = [
        (keys.link(w, "sink"), make)
        for w in placement.workers
        for make in _frames(run, batch, (1,), True)
    ]
    to_ready = [(keys.ready(w), make) for w in placement.workers for make in _json_garbage()]
    to_all = [(keys.placement, make) for make in _json_garbage()]
    to_all += [(keys.stop, lambda r: r.randbytes(r.randrange(0, 40)))]
    shapes = {"q": (n,), "dq": (n,), "ddq": (n,), "fext": (n, 6), "QD/1": ()}
    to_dashboard = [
        (keys.under(k), make)
        for k, shape in shapes.items()
        for make in _frames(run, batch, shape, False)
    ]
    to_dashboard += [(keys.telemetry(first), make) for make in _frames(run, batch, (5,), False)]
    to_dashboard += [
        (keys.telemetry(first, part), make)
        for part in ("counters", "layout")
        for make in _json_garbage()
    ]
    to_dashboard += [(keys.under("QD/99"), lambda r: encode(run, 0, np.zeros(batch)))]
    return Flood(to_workers, stale, to_sinks, to_ready, to_all, to_dashboard)
