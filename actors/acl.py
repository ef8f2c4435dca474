"""Zenoh access control generated from a run's roles, for a secured router.

A router enforces it on every session that connects to it (all sessions of a secured
deployment are its clients). Default deny. Each role may *inject* only what its job needs;
what a session may *receive* is not restricted (every role may be sent anything of the run):

- driver: the inputs, its source links (@link/src/*) and the control keys (@placement,
  @stop), the queryables of the run's description, clock and constants, the @driver token;
- worker: the computed nodes' keys and its own @link, @ready, @telemetry, @stats and
  liveliness keys; never an input, a constant or a control key;
- source: only the input keys (q, dq, ddq, fext), as an outside client that drives a run
  (one started with `--sources keys` or `--serve`, whose workers read those keys);
- dashboard: nothing; it subscribes and queries.

Roles are matched by user name (user/password authentication) or by the common name of
the client certificate (mTLS), one of them, as `match` says.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from zendyn.schema import Schema

from .hosting import SOURCE, SOURCE_KINDS
from .keys import RunKeys

__all__ = ["ROLES", "access_control"]

ROLES = ("driver", "worker", "source", "dashboard")
ALL_MESSAGES = (
    "put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
    "liveliness_token", "declare_liveliness_subscriber", "liveliness_query",
)  # fmt: skip
_LISTEN = ("declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query")


def _role_rules(schema: Schema, k: RunKeys) -> dict[str, list[tuple[tuple[str, ...], list[str]]]]:
    """Per role, the (messages, key expressions) it may send to the router."""
    root = k.root

    def keys(kinds: Sequence[str]) -> list[str]:
        return [k for kind in kinds for k in (f"{root}/{kind}", f"{root}/{kind}/**")]

    constants = sorted({n.kind.name for n in schema.nodes if n.kind.constant})
    computed = sorted(
        {
            n.kind.name
            for n in schema.nodes
            if n.kind.computed and not n.kind.constant and n.id.kind not in SOURCE_KINDS
        }
    )
    inputs = keys(SOURCE_KINDS)
    listen = (_LISTEN, [f"{root}/**", *k.control()])
    served = [k.description, k.placement, k.clock, *keys(constants)]
    worker_own = [k.stats(), k.telemetry("*", "layout")]
    return {
        "driver": [
            listen,
            (("put", "delete"), [*inputs, k.link(SOURCE, "*"), k.placement, k.stop]),
            (("declare_queryable", "reply"), served),
            (("liveliness_token",), [k.driver]),
        ],
        "worker": [
            listen,
            (
                ("put",),
                [
                    *keys(computed),
                    k.link("*", "*"),
                    k.ready(),
                    k.telemetry(),
                    k.telemetry("*", "*"),
                ],
            ),
            (("declare_queryable", "reply"), worker_own),
            (("liveliness_token",), [k.worker(), k.host()]),
        ],
        "source": [listen, (("put",), inputs)],
        "dashboard": [listen],
    }


def access_control(
    schema: Schema,
    run: str = "*",
    users: Mapping[str, str] | None = None,
    match: str = "usernames",
) -> dict[str, Any]:
    """The `access_control` block of a router's Zenoh config for runs `run` of `schema`'s
    kinds (extensions included); `users` renames roles (role -> user or common name)."""
    if match not in ("usernames", "cert_common_names"):
        msg = f"match must be usernames or cert_common_names, got {match!r}"
        raise ValueError(msg)
    k = RunKeys(run)
    names = {role: role for role in ROLES} | dict(users or {})
    rules: list[dict[str, Any]] = [
        {
            "id": "receive",
            "permission": "allow",
            "flows": ["egress"],
            "messages": list(ALL_MESSAGES),
            "key_exprs": [f"{k.root}/**", *k.control()],
        }
    ]
    policies = []
    for role, grants in _role_rules(schema, k).items():
        ids = []
        for at, (messages, exprs) in enumerate(grants):
            ids.append(f"{role}-{at}")
            rules.append(
                {
                    "id": ids[-1],
                    "permission": "allow",
                    "flows": ["ingress"],
                    "messages": list(messages),
                    "key_exprs": exprs,
                }
            )
        policies.append({"rules": ["receive", *ids], "subjects": [role]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": [{"id": role, match: [names[role]]} for role in ROLES],
        "policies": policies,
    }
