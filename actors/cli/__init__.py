"""The `zendyn` command: one CLI with subcommands, one module each in this package (the
command line: the top layer, which may import every other; docs/architecture.md).

Every `ZendynError` becomes one line on stderr and exit code 2. SIGTERM (a service manager,
a closing terminal) is raised like Ctrl-C, as `Terminated`, so that every `with` block ends
what it started (workers, viewers, routers) on the way out; exit code 143 (130 for Ctrl-C).
"""

from __future__ import annotations

import argparse
import signal
import sys
from collections.abc import Sequence

from zendyn.schema import ZendynError
from zendyn.schema.allocator import keep_temporaries_in_heap

from . import analyze, bench, calibrate, dashboard, router, runtime, scenarios, schema, spawn

__all__ = ["Terminated", "main"]


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like Ctrl-C (commands that wait on a stop event of
    their own, such as `zendyn worker`, replace this handler)."""


def _terminate(signum: int, frame: object) -> None:
    raise Terminated


def _join_values(argv: list[str]) -> list[str]:
    """Let `--q -0.5,0.1` mean `--q=-0.5,0.1` (argparse would read -0.5,... as an option)."""
    out: list[str] = []
    it = iter(argv)
    for arg in it:
        if arg in schema.VECTOR_OPTIONS:
            value = next(it, None)
            out.append(arg if value is None else f"{arg}={value}")
        else:
            out.append(arg)
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="zendyn",
        description="The Lagrange-Euler model of a manipulator as an object schema of actors.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for command in (
        schema,
        runtime,
        bench,
        router,
        analyze,
        calibrate,
        spawn,
        scenarios,
        dashboard,
    ):
        command.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(_join_values(list(sys.argv[1:] if argv is None else argv)))
    keep_temporaries_in_heap()
    signal.signal(signal.SIGTERM, _terminate)
    try:
        return int(args.func(args))
    except ZendynError as exc:
        print(f"zendyn: error: {exc}", file=sys.stderr)
        return 2
    except Terminated:
        print("zendyn: terminated", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print("zendyn: interrupted", file=sys.stderr)
        return 130
