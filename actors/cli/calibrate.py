"""`zendyn calibrate`: measure this machine's costs for the model and write its profile."""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import msgspec
from zendyn.actors.cli.schema import add_robot_options, schema_from_args
from zendyn.actors.cli.words import examples
from zendyn.actors.core.model import (
    default_profile_path,
)
from zendyn.actors.core.options import new_run_id
from zendyn.actors.data.output import emit
from zendyn.actors.data.transport import add_transport_options, zenoh_config
from zendyn.actors.measure.calibrate import Remote, calibrate, host_hops, remote_ends
from zendyn.actors.shells.run import RunOptions
from zendyn.schema import InputError


def _inventory_remote(args: argparse.Namespace) -> Remote:
    """With `--hosts FILE`: a worker on the inventory's first host, started over SSH by
    `zendyn spawn`'s code (with the inventory's router, if it has one) for each run."""
    from zendyn.deploy.inventory import load_inventory  # the deployment layer, above
    from zendyn.deploy.spawn import spawned

    inventory = load_inventory(args.hosts)
    first = dataclasses.replace(inventory.hosts[0], workers=1)
    one = dataclasses.replace(inventory, hosts=(first,))
    connect = tuple(args.connect or inventory.connect)
    conf = zenoh_config(args.config, args.mode or "client", connect, args.listen, args.cfg)

    @contextmanager
    def remote(options: RunOptions) -> Iterator[RunOptions]:
        run = new_run_id()
        with spawned(one, run, conf):
            yield dataclasses.replace(
                options, run_id=run, connect=connect, listen=tuple(args.listen),
                mode=args.mode, config=args.config, cfg=tuple(args.cfg),
            )  # fmt: skip

    return remote


def _command(args: argparse.Namespace) -> int:
    if args.workers < 2:
        msg = (
            f"--workers: the calibration needs links between workers: 2 or more, got {args.workers}"
        )
        raise InputError(msg)
    quiet: Callable[[str], None] = lambda m: None  # noqa: E731
    say = quiet if args.quiet else lambda m: print(m, flush=True)
    if not 0 < args.seconds <= 10:
        msg = f"--seconds: expected a time in (0, 10] per run, got {args.seconds}"
        raise InputError(msg)
    schema = schema_from_args(args)
    remote = _inventory_remote(args) if args.hosts else None
    profile = calibrate(schema, args.workers, args.seconds, say=say)
    if remote is not None:
        profile = host_hops(schema, profile, remote_ends(schema, remote, args.seconds, say))
    out = args.out or default_profile_path()
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(msgspec.json.format(msgspec.json.encode(profile)) + b"\n")
    text = f"zendyn calibrate: profile written to {out} ({profile.measured})"
    emit(msgspec.to_builtins(profile), args.json, text)
    return 0


def register(commands: argparse._SubParsersAction) -> None:
    """Add `calibrate` to the CLI."""
    p = commands.add_parser(
        "calibrate", help="measure this machine's costs for the model (analyze, --placement auto)",
        **examples("zendyn calibrate", "zendyn calibrate --robot panda --out profile.json"),
    )  # fmt: skip
    add_robot_options(p)
    p.add_argument(
        "--out", type=Path, help=f"where to write the profile (default: {default_profile_path()})"
    )
    p.add_argument("--workers", type=int, default=3, help="local workers of the runs it measures")
    p.add_argument("--seconds", type=float, default=1.5, help="time per measured run (about)")
    p.add_argument(
        "--hosts", type=Path, metavar="FILE",
        help="an inventory (deploy/hosts.toml): also measure the hop between this host and"
        " its first host (a worker started there over SSH, as by `zendyn spawn`)",
    )  # fmt: skip
    add_transport_options(p)
    p.add_argument("--json", help="also print the profile as JSON to FILE, or - for stdout")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=_command)
