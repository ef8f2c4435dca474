"""`zendyn dashboard`: the live Rerun dashboard of a run."""

from __future__ import annotations

import argparse
from pathlib import Path

from zendyn.actors.cli.words import examples
from zendyn.actors.data.description import (
    add_allow_extension,
)
from zendyn.actors.data.transport import add_transport_options


def register(commands: argparse._SubParsersAction) -> None:
    """Add `dashboard` to the CLI."""
    p = commands.add_parser(
        "dashboard", help="log a run's telemetry and values to Rerun",
        **examples(
            "zendyn dashboard --run lab-1 --connect tcp/10.77.0.1:7447 --web",
            "zendyn dashboard --run r1 --connect tcp/127.0.0.1:7447 --save run.rrd",
        ),
    )  # fmt: skip
    p.add_argument("--run", required=True, help="the run id")
    p.add_argument("--save", type=Path, help="write the recording to this .rrd file")
    p.add_argument("--web", action="store_true", help="serve Rerun's web viewer")
    p.add_argument("--port", type=int, default=9090, help="web viewer port (default 9090)")
    p.add_argument("--bind", default="127.0.0.1", help="web viewer address (default 127.0.0.1)")
    p.add_argument("--spawn", action="store_true", help="open the native viewer (needs a display)")
    p.add_argument("--no-robot", action="store_true", help="do not subscribe to the A_0k keys")
    p.add_argument("--linger", action="store_true", help="with --web: keep serving after the run")
    p.add_argument("--timeout", type=float, default=60.0, help="wait this long for the run")
    add_allow_extension(p)
    add_transport_options(p)
    p.set_defaults(func=_serve)


def _serve(args: argparse.Namespace) -> int:
    """`zendyn dashboard`: Rerun is imported here, not by every other command (0.3 s a
    process: the driver and each worker)."""
    from zendyn.dashboards.app import serve_dashboard

    return serve_dashboard(args)
