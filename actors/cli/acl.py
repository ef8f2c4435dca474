"""`zendyn acl`: the access control of a secured router, for a schema's kinds and a run's
roles and workers (the same block serves every router of a deployment)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from zendyn.actors.cli.schema import add_robot_options, schema_from_args
from zendyn.actors.cli.words import examples
from zendyn.actors.shells.acl import access_control, worker_ids
from zendyn.schema import InputError

__all__ = ["register"]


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
    """Add `acl` to the CLI."""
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
