"""The one place that builds a Zenoh configuration: a file plus command-line overrides.

Defaults are the embedded loopback set-up: peer mode, multicast scouting off, explicit
endpoints. Every zendyn command takes the same options (`add_transport_options`).
"""

from __future__ import annotations

import argparse
import json
import socket
from collections.abc import Sequence
from pathlib import Path

import zenoh
from zendyn.schema import ZendynError

__all__ = ["add_transport_options", "free_port", "loopback_endpoint", "zenoh_config"]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now (the OS picks it)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def loopback_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def add_transport_options(parser: argparse.ArgumentParser) -> None:
    """--mode, --connect, --listen, --config and --cfg KEY:VALUE, as zenoh's examples."""
    parser.add_argument("--mode", choices=("peer", "client", "router"), default=None)
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT")
    parser.add_argument("--config", type=Path, help="a Zenoh json5 configuration file")
    parser.add_argument(
        "--cfg", action="append", default=[], metavar="KEY:VALUE",
        help="a Zenoh config entry as json5, e.g. 'transport/link/tx/lease:2000'",
    )  # fmt: skip


def zenoh_config(
    config: Path | None = None,
    mode: str | None = None,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    cfg: Sequence[str] = (),
) -> zenoh.Config:
    """A Zenoh config: the file (if any), else the loopback defaults (peer mode, multicast
    scouting off, listening only where `listen` says), then the overrides."""
    if config is not None:
        try:
            conf = zenoh.Config.from_file(str(config))
        except (OSError, zenoh.ZError) as exc:
            msg = f"cannot read Zenoh config {config}: {exc}"
            raise ZendynError(msg) from None
    else:
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(mode or "peer"))
        conf.insert_json5("scouting/multicast/enabled", "false")
        # Zenoh's own default for a peer is tcp/[::]:0, every interface. Listen on loopback
        # (an ephemeral port, which gossip tells the other peers) unless told otherwise.
        default = [] if mode == "client" else ["tcp/127.0.0.1:0"]
        conf.insert_json5("listen/endpoints", json.dumps(list(listen) or default))
    if mode and config is not None:
        conf.insert_json5("mode", json.dumps(mode))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    for entry in cfg:
        key, sep, value = entry.partition(":")
        if not sep:
            msg = f"--cfg {entry!r}: expected KEY:VALUE"
            raise ZendynError(msg)
        try:
            conf.insert_json5(key, value)
        except zenoh.ZError as exc:
            msg = f"--cfg {entry!r}: {exc}"
            raise ZendynError(msg) from None
    return conf
