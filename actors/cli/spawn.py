"""`zendyn spawn`: start (and stop) a run's workers and routers on an inventory's hosts over SSH."""

from __future__ import annotations

import argparse
import signal
import threading
from pathlib import Path

from zendyn.actors.cli.words import examples
from zendyn.actors.data.keys import RunKeys
from zendyn.actors.data.transport import add_transport_options, open_session, zenoh_config
from zendyn.deploy.inventory import load_inventory
from zendyn.deploy.spawn import announced, spawn, state_path, stop


def _spawn_command(args: argparse.Namespace) -> int:
    inventory = load_inventory(args.hosts)
    if args.stop:
        print(f"stopped {stop(inventory, args.run, args.state)} processes", flush=True)
        return 0
    connect = args.connect or list(inventory.connect)
    conf = zenoh_config(args.config, args.mode or "client", connect, args.listen, args.cfg)
    try:
        workers = spawn(inventory, args.run, conf, args.timeout, args.state)
    except BaseException:
        if state_path(inventory, args.run, args.state).exists():
            stop(inventory, args.run, args.state)
        raise
    names = ", ".join(sorted(workers))
    print(f"spawned run {args.run}: {len(workers)} workers announced ({names})", flush=True)
    if args.detach:
        return 0
    done = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: done.set())
    with open_session(conf) as session:
        keys = RunKeys(args.run)
        while not done.wait(1.0) and announced(session, keys):
            pass  # until Ctrl-C, or until the run ends and its workers leave
    print(f"stopped {stop(inventory, args.run, args.state)} processes", flush=True)
    return 0


def register(commands: argparse._SubParsersAction) -> None:
    """Add `spawn` to the CLI."""
    p = commands.add_parser(
        "spawn", help="start a lab's router and workers over SSH",
        **examples(
            "zendyn spawn --hosts hosts.toml --run lab-1",
            "zendyn spawn --hosts hosts.toml --run lab-1 --detach",
            "zendyn spawn --hosts hosts.toml --run lab-1 --stop",
        ),
    )  # fmt: skip
    p.add_argument("--hosts", type=Path, required=True, help="the inventory (hosts.toml)")
    p.add_argument("--run", required=True, help="the run id the workers serve")
    p.add_argument("--stop", action="store_true", help="stop what a spawn of --run started")
    p.add_argument("--detach", action="store_true", help="return once every worker announced")
    p.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for workers")
    p.add_argument("--state", type=Path, help="state file (default: next to the inventory)")
    add_transport_options(p)
    p.set_defaults(func=_spawn_command)
