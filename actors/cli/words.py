"""How the command line's words are read and shown: the options that take a vector (whose
negative values argparse would read as options), and the examples each `--help` ends with."""

from __future__ import annotations

import argparse
from typing import Any

__all__ = ["VECTOR_OPTIONS", "examples", "join_values"]

VECTOR_OPTIONS = ("--q", "--dq", "--ddq", "--tau", "--fext", "--gravity", "--friction")


def join_values(argv: list[str]) -> list[str]:
    """Let `--q -0.5,0.1` mean `--q=-0.5,0.1` (argparse would read -0.5,... as an option)."""
    out: list[str] = []
    it = iter(argv)
    for arg in it:
        if arg in VECTOR_OPTIONS:
            value = next(it, None)
            out.append(arg if value is None else f"{arg}={value}")
        else:
            out.append(arg)
    return out


def examples(*lines: str) -> dict[str, Any]:
    """`add_parser` keywords that end a subcommand's `--help` with these example command
    lines (the docs tests check that each still parses)."""
    return {
        "epilog": "examples:\n" + "\n".join(f"  {line}" for line in lines),
        "formatter_class": argparse.RawDescriptionHelpFormatter,
    }
