"""What a run's driver answers on Zenoh queries: its description, its clock, the newest
placement, and the constants (H_k, F_Gk, the base frame) on their own keys, evaluated once.
Queryables, so a worker that starts or is placed late still gets them."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import zenoh
from zendyn.schema import Schema, constant_values

from ..core.placement import Placement
from ..data.keys import RunKeys
from ..data.wire import encode

__all__ = ["constants_handler", "serve_run"]


def serve_run(
    session: zenoh.Session, keys: RunKeys, schema: Schema, description: str,
    published: Callable[[], Placement | None],
) -> list[Any]:  # fmt: skip
    """Declare the run's queryables; their declarations (to undeclare at the end)."""

    def placement(query: zenoh.Query) -> None:
        if (newest := published()) is not None:
            query.reply(keys.placement, newest.to_json())

    declared = [
        session.declare_queryable(keys.clock, lambda q: q.reply(q.key_expr, repr(time.time()))),
        session.declare_queryable(keys.description, lambda q: q.reply(q.key_expr, description)),
        session.declare_queryable(keys.placement, placement),
    ]
    values = constant_values(schema)
    replies = {keys.node(i): encode(keys.run, 0, v[None]) for i, v in values.items()}
    for kind in sorted({i.kind for i in values}):
        expr = keys.nodes(kind, indexed=kind != "base")
        declared.append(session.declare_queryable(expr, constants_handler(keys, kind, replies)))
    return declared


def constants_handler(
    keys: RunKeys, kind: str, replies: dict[str, bytes]
) -> Callable[[zenoh.Query], None]:
    """A queryable callback answering with the constants of `kind` the query selects."""

    def reply(query: zenoh.Query) -> None:
        asked = zenoh.KeyExpr(str(query.key_expr))
        for key, payload in replies.items():
            if keys.parse(key).kind == kind and asked.intersects(zenoh.KeyExpr(key)):
                query.reply(key, payload)

    return reply
