"""Zenoh access control generated from a run's roles, for a secured router.

A router enforces it on every session that connects to it (all sessions of a secured
deployment are its clients, and its meshed routers). Default deny. Each role may *inject*
only what its job needs; what a session may *receive* is not restricted (every role may be
sent anything of the run):

- driver: the inputs, its source links (@link/src/*) and the control keys (@placement,
  @stop), the queryables of the run's description, clock and constants, the @driver token;
- worker: the computed nodes' keys and its own @link, @ready, @telemetry, @stats and
  liveliness keys; never an input, a constant or a control key;
- source: only the input keys (q, dq, ddq, fext), as an outside client that drives a run
  (one started with `--sources keys` or `--serve`, whose workers read those keys);
- dashboard: nothing; it subscribes and queries;
- router: everything of the run, as a redundant router meshed with this one, which
  forwards what its own sessions may send (it checked them against this same block).
  Matched by its certificate's common name whatever `match` says: on the link a router
  dialled, the other router presented a certificate but no user name.

Roles are matched by user name (user/password authentication) or by the common name of
the client certificate (mTLS), one of them, as `match` says. Given worker ids, each worker
is an identity of its own (its id is its user or common name) and may put only its own
links, ready message, telemetry, stats and tokens: no worker can speak for another.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from zendyn.schema import InputError, Schema

from ..core.hosting import SOURCE, SOURCE_KINDS
from ..data.keys import RunKeys

__all__ = ["ROLES", "access_control", "identity_config", "worker_ids"]

ROLES = ("driver", "worker", "source", "dashboard", "router")
ALL_MESSAGES = (
    "put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
    "liveliness_token", "declare_liveliness_subscriber", "liveliness_query",
)  # fmt: skip
_LISTEN = ("declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query")


Grants = list[tuple[tuple[str, ...], list[str]]]  # (messages, key expressions) allowed


def worker_ids(text: str) -> tuple[str, ...]:
    """`3` is w0, w1, w2; `a,b` is a and b: the worker identities of `--workers`."""
    if text.isdigit():
        return tuple(f"w{i}" for i in range(int(text)))
    ids = tuple(w.strip() for w in text.split(","))
    if not all(ids) or len(set(ids)) != len(ids) or any(c in w for w in ids for c in "/*$#?"):
        msg = f"--workers expects a count or distinct names without / * $ # ?, got {text!r}"
        raise InputError(msg)
    return ids


def identity_config(template: str, worker: str) -> str:
    """A worker's own Zenoh config from a path template: `{worker}` becomes its id."""
    return template.replace("{worker}", worker)


def _worker_rules(schema: Schema, k: RunKeys, worker: str) -> Grants:
    """What worker `worker` (`*`: any worker) may send: the computed nodes' keys, and its
    own links, ready message, telemetry, stats, layout and liveliness tokens."""
    computed = sorted(
        {
            n.kind.name
            for n in schema.nodes
            if n.kind.computed and not n.kind.constant and n.id.kind not in SOURCE_KINDS
        }
    )
    own = [k.link(worker, "*"), k.ready(worker), k.telemetry(worker), k.telemetry(worker, "*")]
    return [
        (_LISTEN, [k.under("**"), *k.control()]),
        (("put",), [*_kind_keys(k, computed), *own]),
        (("declare_queryable", "reply"), [k.stats(worker), k.telemetry(worker, "layout")]),
        (("liveliness_token",), [k.worker(worker), k.host("*", worker)]),
    ]


def _kind_keys(k: RunKeys, kinds: Sequence[str]) -> list[str]:
    return [e for kind in kinds for e in (k.nodes(kind, indexed=False), k.nodes(kind))]


def _role_rules(schema: Schema, k: RunKeys) -> dict[str, Grants]:
    """Per role, the (messages, key expressions) it may send to the router."""
    constants = sorted({n.kind.name for n in schema.nodes if n.kind.constant})
    inputs = _kind_keys(k, SOURCE_KINDS)
    listen = (_LISTEN, [k.under("**"), *k.control()])
    served = [k.description, k.placement, k.clock, *_kind_keys(k, constants)]
    return {
        "driver": [
            listen,
            (("put", "delete"), [*inputs, k.link(SOURCE, "*"), k.placement, k.stop]),
            (("declare_queryable", "reply"), served),
            (("liveliness_token",), [k.driver]),
        ],
        "worker": _worker_rules(schema, k, "*"),
        "source": [listen, (("put",), inputs)],
        "dashboard": [listen],
        "router": [(ALL_MESSAGES, [k.under("**"), *k.control()])],
    }


def access_control(
    schema: Schema,
    run: str = "*",
    users: Mapping[str, str] | None = None,
    match: str = "usernames",
    workers: Sequence[str] = (),
) -> dict[str, Any]:
    """The `access_control` block of a router's Zenoh config for runs `run` of `schema`'s
    kinds (extensions included); `users` renames roles (role -> user or common name).
    With `workers`, each of those worker ids is an identity with rights of its own
    instead of the shared worker role."""
    if match not in ("usernames", "cert_common_names"):
        msg = f"match must be usernames or cert_common_names, got {match!r}"
        raise ValueError(msg)
    if clash := sorted(set(workers) & set(ROLES)):
        msg = f"a worker identity may not be named as a role: {', '.join(clash)}"
        raise InputError(msg)
    k = RunKeys(run)
    names = {role: role for role in ROLES} | {w: w for w in workers} | dict(users or {})
    grants = _role_rules(schema, k)
    if workers:  # one identity per worker replaces the shared role
        del grants["worker"]
        grants |= {w: _worker_rules(schema, k, w) for w in workers}
    rules: list[dict[str, Any]] = [
        {
            "id": "receive",
            "permission": "allow",
            "flows": ["egress"],
            "messages": list(ALL_MESSAGES),
            "key_exprs": [k.under("**"), *k.control()],
        }
    ]
    policies = []
    for subject, allowed in grants.items():
        ids = [f"{subject}-{at}" for at in range(len(allowed))]
        rules += [
            {
                "id": rule,
                "permission": "allow",
                "flows": ["ingress"],
                "messages": list(messages),
                "key_exprs": exprs,
            }
            for rule, (messages, exprs) in zip(ids, allowed, strict=True)
        ]
        policies.append({"rules": ["receive", *ids], "subjects": [subject]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": [
            # a router is its certificate: a router that dialled another knows no user name
            {"id": subject, "cert_common_names" if subject == "router" else match: [names[subject]]}
            for subject in grants
        ],
        "policies": policies,
    }
