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
from zendyn.schema.compute.allocator import keep_temporaries_in_heap

from .words import join_values

__all__ = ["COMMANDS", "Terminated", "build_parser", "main"]


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like Ctrl-C (commands that wait on a stop event of
    their own, such as `zendyn worker`, replace this handler)."""


def _terminate(signum: int, frame: object) -> None:
    raise Terminated


# each command, and the module of this package that adds it, in the order `--help` lists them
COMMANDS = {
    "schema": "schema", "dynamics": "schema", "run": "runtime", "worker": "runtime",
    "bench": "bench", "router": "router", "acl": "acl", "analyze": "analyze",
    "calibrate": "calibrate", "spawn": "spawn", "scenario": "scenarios", "dashboard": "dashboard",
}  # fmt: skip


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The whole command line, or only what the module of `command` adds (a command loads
    only the modules it needs: `zendyn router` starts without the schema's kernels)."""
    parser = argparse.ArgumentParser(
        prog="zendyn",
        description="The Lagrange-Euler model of a manipulator as an object schema of actors.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    modules = [COMMANDS[command]] if command in COMMANDS else dict.fromkeys(COMMANDS.values())
    for name in modules:
        importlib.import_module(f".{name}", __name__).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    words = join_values(list(sys.argv[1:] if argv is None else argv))
    args = build_parser(words[0] if words else None).parse_args(words)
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
