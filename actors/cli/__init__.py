"""The `zendyn` command: one CLI with subcommands, one module each in this package (the
command line: the top layer, which may import every other; docs/architecture.md).

Every `ZendynError` becomes one line on stderr and exit code 2. SIGTERM (a service manager,
a closing terminal) is raised like Ctrl-C, as `Terminated`, so that every `with` block ends
what it started (workers, viewers, routers) on the way out; exit code 143 (130 for Ctrl-C).
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
from collections.abc import Sequence

from zendyn.schema import ZendynError
from zendyn.schema.allocator import keep_temporaries_in_heap

from .words import join_values

__all__ = ["Terminated", "main"]


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like Ctrl-C (commands that wait on a stop event of
    their own, such as `zendyn worker`, replace this handler)."""


def _terminate(signum: int, frame: object) -> None:
    raise Terminated


# the modules of this package that add commands, in the order `--help` lists them
COMMANDS = (
    "schema", "runtime", "bench", "router", "acl", "analyze", "calibrate", "spawn", "scenarios",
    "dashboard",
)  # fmt: skip


def build_parser(only: Sequence[str] = ()) -> argparse.ArgumentParser:
    """The whole command line, or only the commands of the modules named in `only`."""
    parser = argparse.ArgumentParser(
        prog="zendyn",
        description="The Lagrange-Euler model of a manipulator as an object schema of actors.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in only or COMMANDS:
        importlib.import_module(f".{name}", __name__).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    words = join_values(list(sys.argv[1:] if argv is None else argv))
    only = [words[0]] if words[:1] == ["router"] else []  # no schema to load: start at once
    args = build_parser(only).parse_args(words)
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
