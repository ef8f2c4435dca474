"""`zendyn router` (a Zenoh router for workers on many hosts) and `zendyn acl`.

The router is a zenoh-python session in router mode: it ships with zendyn, so it always
speaks the clients' protocol version, and it reads the same json5 configs as `zenohd`
(which the deploy configs also suit, for sites that run zenohd with plugins).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from pathlib import Path

from zendyn.actors.acl import access_control, worker_ids
from zendyn.actors.cli.schema import add_robot_options, examples, schema_from_args
from zendyn.actors.transport import add_transport_options, config_value, open_session, zenoh_config
from zendyn.schema import InputError

__all__ = ["register"]

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def _router(args: argparse.Namespace) -> int:
    listen = args.listen or ([] if args.config else [DEFAULT_LISTEN])
    conf = zenoh_config(args.config, args.mode or "router", args.connect, listen, args.cfg)
    if args.acl is not None:
        try:
            block = json.loads(args.acl.read_text())
        except (OSError, ValueError) as exc:
            msg = f"--acl {args.acl}: {exc}"
            raise InputError(msg) from None
        conf.insert_json5("access_control", json.dumps(block.get("access_control", block)))
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    with open_session(conf) as session:
        endpoints = config_value(conf, "listen/endpoints") or []
        print(f"zendyn router {session.zid()} listening on {', '.join(endpoints)}", flush=True)
        deadline = time.monotonic() + args.seconds if args.seconds else float("inf")
        while not stop.wait(0.2) and time.monotonic() < deadline:
            pass
    print("zendyn router stopped", flush=True)
    return 0


def _acl(args: argparse.Namespace) -> int:
    if any("=" not in u for u in args.user):
        msg = f"--user expects ROLE=NAME, got {args.user}"
        raise InputError(msg)
    users = dict(u.split("=", 1) for u in args.user)
    workers = worker_ids(args.workers) if args.workers else ()
    block = access_control(schema_from_args(args), args.run, users, args.match, workers)
    text = json.dumps({"access_control": block}, indent=2)
    if args.out:
        Path(args.out).write_text(text + "\n")
    else:
        sys.stdout.write(text + "\n")
    return 0


def register(commands: argparse._SubParsersAction) -> None:
    """Add `router` and `acl` to the CLI."""
    p = commands.add_parser(
        "router", help="a Zenoh router for workers on several hosts",
        **examples(
            "zendyn router --listen tcp/0.0.0.0:7447",
            "zendyn router --config /etc/zendyn/router.json5 --acl /etc/zendyn/acl.json",
        ),
    )  # fmt: skip
    p.add_argument(
        "--acl", type=Path, metavar="FILE", help="access control JSON (from `zendyn acl`)"
    )
    p.add_argument("--seconds", type=float, help="stop after this long (default: until signalled)")
    add_transport_options(p)
    p.set_defaults(func=_router)

    p = commands.add_parser(
        "acl", help="print the access control of a secured router",
        **examples(
            "zendyn acl --out acl.json",
            "zendyn acl --run lab-1 --match cert_common_names",
            "zendyn acl --workers lab2-w0,lab2-w1,lab3-w0,lab3-w1 --out acl.json",
        ),
    )  # fmt: skip
    add_robot_options(p)
    p.add_argument("--run", default="*", help="restrict to this run id (default: every run)")
    p.add_argument(
        "--user", action="append", default=[], metavar="ROLE=NAME",
        help="the user (or certificate) name of a role (default: the role's name)",
    )  # fmt: skip
    p.add_argument(
        "--match", choices=("usernames", "cert_common_names"), default="usernames",
        help="identify roles by user name (user/password) or certificate common name",
    )  # fmt: skip
    p.add_argument(
        "--workers", metavar="N|ID,ID,...",
        help="one identity per worker (N: w0 ... w<N-1>), named by its id: each may put only"
        " its own links and control keys (default: one shared worker role)",
    )  # fmt: skip
    p.add_argument("--out", help="write to FILE instead of stdout")
    p.set_defaults(func=_acl)
