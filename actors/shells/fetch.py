"""What a worker asks its run for over Zenoh queries: the description, the constants it
needs, the driver's clock. Queries, so a worker may start (or be placed) late.
"""

from __future__ import annotations

import json
import logging
import socket
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import zenoh
from zendyn.schema import NodeId, RunError, Schema, ZendynError

from ..core.control import Rejections
from ..data.description import refusal, refused_extensions, schema_from_description
from ..data.keys import RunKeys
from ..data.transport import linked
from ..data.waiting import Waiting
from ..data.wire import decode

__all__ = ["CONSTANTS_PATIENCE_S", "clock_offset", "fetch_constants", "fetch_description"]

CONSTANTS_PATIENCE_S = 20.0  # how long a worker asks for a run's constants (see below)
log = logging.getLogger("zendyn.worker")


def fetch_description(
    session: zenoh.Session, keys: RunKeys, who: str, timeout: float, transport: str,
    allow_extensions: tuple[str, ...], rejections: Rejections, stopping: Callable[[], bool],
) -> tuple[Schema, dict[str, Any]]:  # fmt: skip
    """The run's schema and description; asked every 0.2 s (saying so every few seconds)
    until `timeout`. A forged or broken answer is counted and skipped; a description naming
    extension modules the worker does not allow is refused in one line."""
    deadline = time.monotonic() + timeout
    waiting = Waiting(
        log, who, f"run {keys.run}", transport or "transport not described",
        f"check that `zendyn run --run {keys.run}` is up and that both connect to the"
        " same router (or this worker to the driver's endpoint)",
    )  # fmt: skip
    while time.monotonic() < deadline and not stopping():
        for reply in session.get(keys.description, timeout=2.0):
            if reply.ok is not None:
                try:
                    info = json.loads(reply.ok.payload.to_bytes())
                    refused = refused_extensions(info, allow_extensions)
                    schema = None if refused else schema_from_description(info)
                except (ZendynError, ValueError, KeyError, TypeError, AttributeError) as exc:
                    # not the run's description: a broken or forged answer; the next
                    # answer, or the next query, may be the run's
                    rejections.count("description", str(reply.ok.key_expr), exc)
                    continue
                if schema is None:
                    raise RunError(refusal(keys.run, refused))
                return schema, info
        waiting.poll(lambda: f"no answer on {keys.description} yet; {_seen(session, keys)}")
        time.sleep(0.2)
    msg = f"run {keys.run!r}: no description on {keys.description} within {timeout:.0f} s"
    msg += f"; {_seen(session, keys)}" + (f" ({transport})" if transport else "")
    raise RunError(msg)


def _seen(session: zenoh.Session, keys: RunKeys) -> str:
    """What a worker without its run's description sees: whether the driver's token is
    there (a driver seen but not answering is a broken route, not a driver not yet up),
    and how many Zenoh peers and routers its session is linked to."""
    token = any(r.ok is not None for r in session.liveliness().get(keys.driver, timeout=1.0))
    driver = "seen (its token is up) but does not answer" if token else "not seen (no token)"
    return f"the run's driver {driver}; {linked(session)}"


def clock_offset(session: zenoh.Session, keys: RunKeys, driver_host: str, who: str) -> float:
    """Seconds to add to our clock's times to get the driver's: 0 on the driver's own host
    (one clock: measuring would only add noise, or if the driver never answers), else NTP
    style, the reply against the midpoint of the fastest of five round trips."""
    if driver_host == socket.gethostname():
        return 0.0
    best: tuple[float, float] | None = None  # (rtt, offset)
    for _ in range(5):
        t0 = time.time()
        for reply in session.get(keys.clock, timeout=2.0):
            if reply.ok is not None:
                t1 = time.time()
                offset = float(reply.ok.payload.to_bytes()) - (t0 + t1) / 2
                if best is None or t1 - t0 < best[0]:
                    best = (t1 - t0, offset)
    if best is None:
        return 0.0
    log.info("%s: clock offset %.3f ms (rtt %.3f ms)", who, 1e3 * best[1], 1e3 * best[0])
    return best[1]


def fetch_constants(
    session: zenoh.Session, keys: RunKeys, schema: Schema, known: dict[NodeId, np.ndarray],
    ids: tuple[NodeId, ...], patience: float = CONSTANTS_PATIENCE_S,
) -> dict[NodeId, np.ndarray]:  # fmt: skip
    """The constants `ids` from the run's queryables, kept in `known`: a run's constants
    never change, so each is fetched once (a re-placement needs no query). Asked again,
    with a growing pause, for `patience` seconds: just after the network changed (a peer
    lost, a link healed) a query may find no route to the run's queryable and end at once
    with no reply (eclipse-zenoh/zenoh#2516); a worker that gave up then left its run."""
    deadline, pause = time.monotonic() + patience, 0.1
    while want := [i for i in ids if i not in known]:
        _query_constants(session, keys, schema, known, want)
        if all(i in known for i in want) or time.monotonic() > deadline:
            break
        time.sleep(pause)
        pause = min(2 * pause, 2.0)
    missing = [str(i) for i in ids if i not in known]
    if missing:
        msg = f"constants not served by the run: {missing}; {_seen(session, keys)}"
        raise RunError(msg)
    return {i: known[i] for i in ids}


def _query_constants(
    session: zenoh.Session, keys: RunKeys, schema: Schema, known: dict[NodeId, np.ndarray],
    want: list[NodeId],
) -> None:  # fmt: skip
    """Ask the run's queryables once for the constants `want` (one query per kind)."""
    for kind in sorted({i.kind for i in want}):
        indexed = any(i.index for i in want if i.kind == kind)
        for reply in session.get(keys.nodes(kind, indexed), timeout=5.0):
            if reply.ok is None:
                continue
            node_id = keys.parse(str(reply.ok.key_expr)).node
            payload = reply.ok.payload.to_bytes()
            known[node_id] = decode(payload, keys.run, schema.node(node_id).shape).values[0].copy()
