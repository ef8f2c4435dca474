"""`zendyn router`: a Zenoh router for workers on many hosts.

The router is a zenoh-python session in router mode: it ships with zendyn, so it always
speaks the clients' protocol version, and it reads the same json5 configs as `zenohd`
(which the deploy configs also suit, for sites that run zenohd with plugins). It imports
only Zenoh and skips Zenoh's scouting delay, so a router restarted by a service manager
listens again within a tenth of a second, and its sessions are back within 100 ms of that
(zendyn's reconnection period). `--connect` meshes it with other routers, for no single
point of failure (deploy/README.md, Redundant routers).
"""

from __future__ import annotations

import argparse
import json
import signal
import threading
import time
from pathlib import Path

from zendyn.actors.cli.words import examples
from zendyn.actors.data.transport import (
    add_transport_options,
    config_value,
    open_session,
    zenoh_config,
)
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


def register(commands: argparse._SubParsersAction) -> None:
    """Add `router` to the CLI."""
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
