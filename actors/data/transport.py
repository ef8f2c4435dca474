"""The one place that builds a Zenoh configuration: a file plus command-line overrides.

Defaults are the embedded loopback set-up: peer mode, multicast scouting off, explicit
endpoints. A session told only to `--connect` to another host (no `--mode`, `--listen` or
`--config`) is a client of it instead: a peer listening on loopback could not be reached
from there, and through a router every process reaches every other one. Every zendyn
command takes the same options (`add_transport_options`).
"""

from __future__ import annotations

import argparse
import contextlib
import ipaddress
import json
import os
import socket
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import zenoh
from zendyn.schema import ZendynError

from .shared_memory import can_lock

__all__ = [
    "PEER_AUTOCONNECT",
    "RECONNECT",
    "SWITCH_INTERVAL_S",
    "ZENOH_SHARED_MEMORY",
    "add_transport_options",
    "concrete_listen",
    "config_value",
    "connect_args",
    "describe_transport",
    "frames_shared",
    "free_port",
    "is_loopback",
    "linked",
    "loopback_endpoint",
    "open_session",
    "zenoh_config",
]

# A frame that arrives while a process's main thread computes waits for the GIL in Zenoh's
# callback thread; Python hands the GIL over every 5 ms by default. 0.5 ms cut the
# single-tick latency by 6-14% in paired runs (UR5, batch 1, window 1, 3 workers).
SWITCH_INTERVAL_S = 0.0005


def free_port(address: str = "127.0.0.1") -> int:
    """A TCP port on `address` that nothing listens on now (the OS picks it)."""
    family = socket.AF_INET6 if ":" in address else socket.AF_INET
    with socket.socket(family) as s:
        s.bind((address.strip("[]"), 0))
        return int(s.getsockname()[1])


def loopback_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def _address(endpoint: str) -> str:
    """The host part of `proto/address:port[?...]` (brackets of IPv6 removed)."""
    rest = endpoint.partition("/")[2].split("?", 1)[0].split("#", 1)[0]
    return rest.rpartition(":")[0].strip("[]") or rest


def is_loopback(endpoint: str) -> bool:
    """True if `endpoint` names this machine's loopback (127.0.0.0/8, ::1, localhost, or a
    name that resolves only to those)."""
    address = _address(endpoint)
    with contextlib.suppress(ValueError):
        return ipaddress.ip_address(address).is_loopback
    try:
        infos = socket.getaddrinfo(address, None)
    except OSError:
        return False  # an unknown name is not known to be local
    return bool(infos) and all(ipaddress.ip_address(i[4][0]).is_loopback for i in infos)


# Of two peers that learn of each other by gossip, only the one with the greater Zenoh id
# dials: with both dialling, a run's peers under user/password authentication were left
# without a link between them in 4 of 10 runs (eclipse-zenoh/zenoh#2577), 0 of 30 so.
PEER_AUTOCONNECT = {"peer": {"to_router": "always", "to_peer": "greater-zid"}}

LEASE_MS = 1500  # a hung peer is declared lost within about this long (Zenoh's own: 10 s)

# How often a session whose router (or peer) went away dials again: Zenoh's own back-off
# (1 s, doubling up to 4 s) met a router restarted 1 s later only on its third try, 3.4 s
# after the fault. Every 100 ms (a refused dial costs next to nothing): back within 100 ms.
RECONNECT = {"period_init_ms": 100, "period_max_ms": 100, "period_increase_factor": 1.0}

# Zenoh's shared memory: on only where this process can lock what it maps
# (zendyn.actors.data.shared_memory), and then only for the frames zendyn puts there itself,
# its links' to workers; off in a router (it would map the pool of every frame it routes)
# and in the other long-lived processes that only listen (`zenoh_config(shared_memory=...)`).
# Zenoh's own use of it (every message over 3 KB to a process of the same host, through a
# 16 MiB pool of the session's) stays off: a receiver maps and locks each such pool for the
# rest of its life (eclipse-zenoh/zenoh#2787), and a process that had run 300 runs held 62
# segments (477 MB locked) and then lost a session's replies over the threshold (a run's
# description) while its small messages went through.
ZENOH_SHARED_MEMORY = False  # Zenoh's own use (`transport_optimization`)

# A link's queue of data messages, in batches of up to 64 KB (Zenoh's own: 2). A frame of
# hundreds of KB (a batch of 256 or 4096 ticks) is many fragments: with 2 in the queue the
# sender waited on the link's thread for each. With 16, UR5 `balanced` at batch 256 went from
# 0.18 / 0.19 to 0.22 / 0.23 of the reference (the workers' Zenoh CPU 455-766 -> 291-504 us
# a batch) and `replicas` at 4096 from 1.09 / 1.06 to 1.23 / 1.22 (A B A B, 2026-12-25
# 02:30, load 1.3-2.7); a larger rx buffer alone (1 MiB) changed nothing.
DATA_QUEUE_BATCHES = 16

# Zenoh 1.10 reads every link of a process on a pool of 2 "rx" threads, and closing the
# transport of a peer whose link was cut holds one of them for about 10 s: a host with two
# workers cut off stalled every other link of the router that long (4 runs in 10 of
# hosts-cut-heal-link, which then failed under load). With 8, 8 runs in 8 recovered in < 1 s.
# The "acc" and "app" runtimes, whose I/O drivers watch the sockets of the links a process
# accepted or dialled, are handed over to "rx": each message woke a thread of theirs only to
# wake an rx thread, about 7 µs of CPU a message per process (docs/runtime.md). A process's
# own ZENOH_RUNTIME (read when its first session opens) is kept.
RUNTIME = "(rx: (worker_threads: 8), acc: (handover: rx), app: (handover: rx))"


class _Lease(argparse.Action):
    """`--lease-ms N` is `--cfg transport/link/tx/lease:N`."""

    def __call__(self, parser: Any, namespace: Any, value: Any, option: Any = None) -> None:
        namespace.cfg = [*namespace.cfg, f"transport/link/tx/lease:{int(value)}"]


def add_transport_options(parser: argparse.ArgumentParser) -> None:
    """--mode, --connect, --listen, --config, --cfg KEY:VALUE (as zenoh's examples) and
    --lease-ms."""
    parser.add_argument(
        "--mode", choices=("peer", "client", "router"), default=None,
        help="Zenoh mode (default: peer on loopback; client when --connect names another host)",
    )  # fmt: skip
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT")
    parser.add_argument("--config", type=Path, help="a Zenoh json5 configuration file")
    parser.add_argument(
        "--cfg", action="append", default=[], metavar="KEY:VALUE",
        help="a Zenoh config entry as json5, e.g. 'transport/link/tx/lease:2000'",
    )  # fmt: skip
    parser.add_argument(
        "--lease-ms", action=_Lease, type=int, metavar="MS",
        help=f"declare a silent peer lost after MS ms (default {LEASE_MS}; Zenoh's: 10000)",
    )  # fmt: skip


def connect_args(endpoints: Sequence[str]) -> list[str]:
    """`--connect E` for each of `endpoints`: the command line of a process to start."""
    return [a for e in endpoints for a in ("--connect", e)]


def zenoh_config(
    config: Path | None = None,
    mode: str | None = None,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    cfg: Sequence[str] = (),
    shared_memory: bool = True,
) -> zenoh.Config:
    """A Zenoh config: the file (if any), else the loopback defaults (peer mode, multicast
    scouting off, listening only where `listen` says; client mode when the only thing said
    is to connect to another host; shared memory where this process can lock it, unless
    `shared_memory` is False: a long-lived process that only listens), then the overrides.
    Sets `RUNTIME` unless set."""
    os.environ.setdefault("ZENOH_RUNTIME", RUNTIME)  # for this process and those it starts
    if config is None and mode is None and not listen and not all(map(is_loopback, connect)):
        mode = "client"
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
        # A peer retries a failed connect forever by default, so a refused peer (wrong
        # certificate or password) would wait silently. Fail after 10 s instead; a router
        # keeps dialling the routers it meshes with, which may start after it.
        if mode != "router":
            conf.insert_json5("connect/timeout_ms", "10000")
            conf.insert_json5("connect/exit_on_failure", "true")
        conf.insert_json5("transport/link/tx/lease", str(LEASE_MS))
        # a router lives long, and would map every pool of the frames it routes: copies
        shared = shared_memory and can_lock() and mode != "router"
        conf.insert_json5("transport/shared_memory/enabled", json.dumps(shared))
        optimization = "transport/shared_memory/transport_optimization/enabled"
        conf.insert_json5(optimization, json.dumps(ZENOH_SHARED_MEMORY))
        conf.insert_json5("transport/link/tx/queue/size/data", str(DATA_QUEUE_BATCHES))
        conf.insert_json5("scouting/gossip/autoconnect_strategy", json.dumps(PEER_AUTOCONNECT))
    if mode and config is not None:
        conf.insert_json5("mode", json.dumps(mode))
    if config_value(conf, "connect/retry") is None:  # a file's own back-off is kept
        conf.insert_json5("connect/retry", json.dumps(RECONNECT))
    # A router spends Zenoh's scouting delay (500 ms) in zenoh.open before it listens; with
    # multicast scouting off that buys nothing, and a restarted router is back that sooner.
    if config_value(conf, "mode") == "router" and config_value(conf, "scouting/delay") is None:
        conf.insert_json5("scouting/delay", "0")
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


def config_value(conf: zenoh.Config, key: str) -> Any:
    """A config entry; for a mode-dependent one (`{"peer": ..., ...}`), the mode's value."""
    value = json.loads(conf.get_json(key))
    if isinstance(value, dict) and {"router", "peer", "client"} & value.keys():
        return value.get(json.loads(conf.get_json("mode")) or "peer")
    return value


def frames_shared(conf: zenoh.Config) -> bool:
    """Whether a session of `conf` puts its large frames to workers in shared memory: its
    shared memory on, and this process able to lock what it maps."""
    return config_value(conf, "transport/shared_memory/enabled") is True and can_lock()


def concrete_listen(conf: zenoh.Config) -> list[str]:
    """Make the config listen on ports known in advance (an endpoint others can be told):
    `tcp/ADDR:0` gets a free port of ADDR; no endpoint at all becomes loopback."""
    listen = config_value(conf, "listen/endpoints") or []
    out = []
    for endpoint in listen or ["tcp/127.0.0.1:0"]:
        proto, _, rest = endpoint.partition("/")
        address, _, port = rest.rpartition(":")
        if port == "0" and proto in ("tcp", "tls") and address not in ("[::]", "0.0.0.0"):
            endpoint = f"{proto}/{address}:{free_port(address)}"
        out.append(endpoint)
    conf.insert_json5("listen/endpoints", json.dumps(out))
    return out


def describe_transport(conf: zenoh.Config) -> str:
    """`mode peer, listening on A, connecting to B`: what a waiting process says it does."""
    mode = config_value(conf, "mode") or "peer"
    listen = config_value(conf, "listen/endpoints") or []
    connect = config_value(conf, "connect/endpoints") or []
    parts = [f"mode {mode}"]
    if mode != "client":
        parts.append(f"listening on {', '.join(listen) or 'nothing'}")
    parts.append(f"connecting to {', '.join(connect) or 'nothing'}")
    return ", ".join(parts)


def linked(session: zenoh.Session) -> str:
    """`linked to N Zenoh peer(s) or router(s)`: what a waiting process's session has."""
    n = len(list(session.info.peers_zid())) + len(list(session.info.routers_zid()))
    return f"linked to {n} Zenoh peer(s) or router(s)"


def open_session(conf: zenoh.Config) -> zenoh.Session:
    """`zenoh.open`, with a refused or unanswered connect turned into one clear line.

    Zenoh reports a TLS handshake or authentication refusal only as a connect timeout, so
    the message names the likely causes: nothing listening, certificates or credentials.
    """
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        text = str(exc).split(" at /", 1)[0]
        if "Unable to connect" in text:
            endpoints = config_value(conf, "connect/endpoints") or []
            msg = (
                f"cannot connect to {', '.join(endpoints)}: the connection was refused or timed"
                " out; check that a router or peer listens there, and the TLS certificates"
                " (root CA, client certificate and key) and the user name and password in"
                " the Zenoh config, which a secured router checks before it answers"
            )
        else:
            msg = f"cannot open a Zenoh session: {text}"
        raise ZendynError(msg) from None
