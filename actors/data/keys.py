"""The key space of a run: node keys (the public interface) and the run's control keys.

    zendyn/<run>/<kind>/<indices>     a node's values (wire format), e.g. zendyn/r1/QD/3
    zendyn/<run>/@run                 queryable: the run's description (JSON)
    zendyn/<run>/@placement           put and queryable: which worker hosts which nodes
    zendyn/<run>/@workers/<worker>    liveliness token of a live worker
    zendyn/<run>/@hosts/<host>/<worker>  liveliness token: the host a worker runs on
    zendyn/<run>/@driver              liveliness token of the run's driver (workers leave
                                      when it goes)
    zendyn/<run>/@ready/<worker>      a worker's put once it has built its actors
    zendyn/<run>/@link/<src>/<dst>    coalesced values one worker sends another per batch
                                      (`src` = the driver: a worker's sources, per batch)
    zendyn/<run>/@stats/<worker>      a worker's counters and timings (JSON), on request
    zendyn/<run>/@telemetry/<worker>  spans of its actors' firings, batched (wire format)
    zendyn/<run>/@telemetry/<worker>/counters   its counters, with every span batch (JSON)
    zendyn/<run>/@telemetry/<worker>/layout     queryable: its groups of actors (JSON)
    zendyn/<run>/@stop                put by the driver: workers of the run leave
    zendyn/<run>/@clock               queryable: the driver's wall clock (clock offsets)

Inputs are the node keys q, dq, ddq and fext (published by the driver when something
subscribes; its workers get them on @link/src/<worker>); results are QD/<s>. Constants (H, FG, base)
answer queries on their node keys, so a late actor still gets them.
"""

from __future__ import annotations

import os
import socket
from dataclasses import dataclass

from zendyn.schema import MalformedPayloadError, NodeId, RunError

from ..core.hosting import SINK, SOURCE
from ..core.state import Channel, Dest

__all__ = [
    "Key", "RunKeys", "checked_worker_id", "default_host", "default_worker_id", "key_chunk",
]  # fmt: skip


def key_chunk(text: str) -> str:
    """`text` made fit for one chunk of a key expression (host names, worker ids)."""
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in text) or "_"


def default_host() -> str:
    """This machine's host name, fit for a key expression."""
    return key_chunk(socket.gethostname())


def default_worker_id() -> str:
    """`<host>-<pid>`, with the characters a key expression cannot hold replaced."""
    return f"{default_host()}-{os.getpid()}"


def checked_worker_id(worker_id: str | None) -> str:
    """A worker's id: the given one as a key chunk, else a fresh one; the names of the
    driver's own links are refused."""
    chosen = key_chunk(worker_id) if worker_id else default_worker_id()
    if chosen in (SOURCE, SINK):
        msg = f"worker id {chosen!r} is reserved (the driver's links); choose another"
        raise RunError(msg)
    return chosen


@dataclass(frozen=True)
class Key:
    """A key of a run taken apart (`RunKeys.parse`): its control chunk without the `@`
    (`link`, `ready`, `workers`, `hosts`, `stats`, `telemetry`, ...; "" for a node's
    key) and the chunks after it."""

    control: str
    chunks: tuple[str, ...]

    def _chunk(self, at: int) -> str:
        if len(self.chunks) <= at:
            msg = f"key @{self.control}/{'/'.join(self.chunks)} has no chunk {at + 1}"
            raise MalformedPayloadError(msg)
        return self.chunks[at]

    @property
    def worker(self) -> str:
        """The worker a control key is of (a link's: its sender)."""
        return self._chunk(1 if self.control == "hosts" else 0)

    @property
    def host(self) -> str:
        """The host of a `@hosts/<host>/<worker>` token."""
        return self._chunk(0)

    @property
    def receiver(self) -> str:
        """The receiving end of a `@link/<src>/<dst>` key."""
        return self._chunk(1)

    @property
    def kind(self) -> str:
        """The node kind of a node's key."""
        return self._chunk(0)

    @property
    def node(self) -> NodeId:
        """The node of a node's key."""
        if self.control:
            msg = f"key @{self.control}/{'/'.join(self.chunks)} is not a node's key"
            raise MalformedPayloadError(msg)
        return NodeId.parse("/".join(self.chunks))


class RunKeys:
    """Key expressions of one run id, and the one place that takes them apart (`parse`)."""

    def __init__(self, run: str) -> None:
        """Keys of run `run`; `"*"` stands for every run (patterns for access control)."""
        if not run or (run != "*" and any(ch in run for ch in "/*$?#@ ")):
            msg = f"run id {run!r} must be non-empty and contain none of / * $ ? # @ space"
            raise ValueError(msg)
        self.run = run
        self.root = f"zendyn/{run}"

    def control(self) -> list[str]:
        """Patterns of every control key. Zenoh's `*` and `**` never match a chunk that starts
        with `@` (a verbatim chunk), so `zendyn/<run>/**` covers only the node keys."""
        return [
            self.description, self.placement, self.worker(), self.host(), self.driver,
            self.ready(), self.link("*", "*"), self.stats(), self.telemetry(),
            self.telemetry("*", "*"), self.stop, self.clock,
        ]  # fmt: skip

    def node(self, node_id: NodeId) -> str:
        return node_id.key(self.run)

    def nodes(self, kind: str, indexed: bool = True) -> str:
        """The nodes of one kind: every index (`indexed`), or the kind's one node."""
        return f"{self.root}/{kind}" + ("/**" if indexed else "")

    def under(self, relative: str) -> str:
        """A key of this run named relative to it (as scenario files do: `QD/3`, `@link/...`)."""
        return f"{self.root}/{relative}"

    def parse(self, key: str) -> Key:
        """`key`, one of this run's, taken apart; another run's or none is malformed."""
        head, sep, rest = key.partition(f"{self.root}/")
        if head or not sep or not rest:
            msg = f"key {key!r} is not a key of run {self.run}"
            raise MalformedPayloadError(msg)
        chunks = tuple(rest.split("/"))
        if chunks[0].startswith("@"):
            return Key(chunks[0][1:], chunks[1:])
        return Key("", chunks)

    @property
    def description(self) -> str:
        return f"{self.root}/@run"

    @property
    def placement(self) -> str:
        return f"{self.root}/@placement"

    def worker(self, worker: str = "*") -> str:
        return f"{self.root}/@workers/{worker}"

    def host(self, host: str = "*", worker: str = "*") -> str:
        return f"{self.root}/@hosts/{host}/{worker}"

    def ready(self, worker: str = "*") -> str:
        return f"{self.root}/@ready/{worker}"

    def link(self, src: str, dst: str | Dest) -> str:
        """A link's key; a part of a link in a cycle of workers ends in `<dst>~<depth>`."""
        return f"{self.root}/@link/{src}/{dst}"

    def channel(self, channel: Channel, receiver: str) -> str:
        """The key on which worker `receiver` gets `channel`: its sender's link (or the
        part) to it, or the source's public key."""
        if channel.key:
            return self.node(NodeId(channel.sender))
        return self.link(channel.sender, Dest(receiver, channel.depth))

    def stats(self, worker: str = "*") -> str:
        return f"{self.root}/@stats/{worker}"

    def telemetry(self, worker: str = "*", part: str = "") -> str:
        return f"{self.root}/@telemetry/{worker}" + (f"/{part}" if part else "")

    @property
    def clock(self) -> str:
        return f"{self.root}/@clock"

    @property
    def driver(self) -> str:
        return f"{self.root}/@driver"

    @property
    def stop(self) -> str:
        return f"{self.root}/@stop"
