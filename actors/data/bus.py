"""The transport seam of the data plane: links between the driver and workers, as one small
protocol with two implementations, Zenoh (`ZenohBus`) and memory (`MemoryBus`), and Zenoh
with the frames between shells of one process handed over in the publisher's thread
(`LocalBus`, for workers in the driver's process).

A link is a publisher on a key; a frame is its payload with an optional tag (the placement
version, a Zenoh attachment). The runtime's shells publish and subscribe through a `Bus`
only, so the same cores run over Zenoh across processes and hosts, or in one process over
`MemoryBus`, whose deliveries a seeded runner orders, delays, repeats or drops
(zendyn.actors.core.local).
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

import zenoh

from .shared_memory import MIN_SHARED_BYTES, in_shared_memory

__all__ = [
    "Bus", "Link", "LocalBus", "MemoryBus", "Message", "Subscription", "ZenohBus", "matched",
    "matches",
]  # fmt: skip

log = logging.getLogger("zendyn.bus")
BLOCK = zenoh.CongestionControl.BLOCK


class Message(NamedTuple):
    """A frame as it arrives: its key, payload and tag (None: untagged)."""

    key: str
    payload: bytes
    tag: bytes | None = None


def matched(publisher: zenoh.Publisher) -> bool:
    """Whether Zenoh knows a subscriber of the publisher's key now. eclipse-zenoh 1.10's
    stub types `matching_status` as a bool; it is a MatchingStatus, and always true."""
    status: object = publisher.matching_status
    return bool(getattr(status, "matching", status))


class Link(Protocol):
    """A declared publisher on one key."""

    def put(self, payload: bytes, tag: bytes | None = None) -> None: ...

    def undeclare(self) -> None: ...


class Subscription(Protocol):
    def undeclare(self) -> None: ...


class Bus(Protocol):
    """Publishers and subscribers on keys (key expressions, wildcards too, for subscribers);
    a `shared` publisher's readers are workers, which may get its large frames in shared
    memory (zendyn.actors.data.shared_memory)."""

    def publisher(self, key: str, shared: bool = False) -> Link: ...

    def subscribe(self, key: str, callback: Callable[[Message], None]) -> Subscription: ...


class _ZenohLink:
    def __init__(self, publisher: zenoh.Publisher, shared: bool) -> None:
        self._pub, self._shared = publisher, shared

    def put(self, payload: bytes, tag: bytes | None = None) -> None:
        if self._shared and len(payload) >= MIN_SHARED_BYTES:
            self._pub.put(in_shared_memory(payload), attachment=tag)
        else:
            self._pub.put(payload, attachment=tag)

    def undeclare(self) -> None:
        self._pub.undeclare()


class ZenohBus:
    """The bus over a Zenoh session: data links block when congested (no frame is dropped
    by Zenoh; losses come from the network and are redriven). `shares`: the session puts
    its shared publishers' large frames in shared memory (transport.frames_shared)."""

    def __init__(self, session: zenoh.Session, shares: bool = False) -> None:
        self.session, self.shares = session, shares

    def publisher(self, key: str, shared: bool = False) -> Link:
        pub = self.session.declare_publisher(key, congestion_control=BLOCK)
        return _ZenohLink(pub, shared and self.shares)

    def held(self, lock: threading.Lock) -> AbstractContextManager[object]:
        """`lock`, held by a shell while it works on its core and puts what that calls for
        (`LocalBus` hands those frames over once it lets go)."""
        return lock

    def subscribe(self, key: str, callback: Callable[[Message], None]) -> Subscription:
        def on_sample(sample: zenoh.Sample) -> None:
            tag = None if sample.attachment is None else sample.attachment.to_bytes()
            callback(Message(str(sample.key_expr), sample.payload.to_bytes(), tag))

        subscriber: Subscription = self.session.declare_subscriber(key, on_sample)
        return subscriber


class _Thread(threading.local):
    """A thread's part in a `LocalBus`: how many turns it holds, the frames it put meanwhile
    (subscriber, message), and whether it is handing them over now."""

    def __init__(self) -> None:
        self.depth = 0
        self.pending: deque[tuple[Callable[[Message], None], Message]] = deque()
        self.handing = False


class LocalBus(ZenohBus):
    """The bus of the shells of one process on one session (the driver and its workers
    `--in-process`): a link's frame goes to this process's subscribers in the publisher's
    thread, with no hop to Zenoh's threads (two of them on a tick's path otherwise), and
    through Zenoh to other processes only (REMOTE destinations, put only while one
    subscribes). A frame put while its thread holds a shell's turn (`held`) is handed over
    once the thread lets go of it, so that the subscriber can take its own turn; a failing
    subscriber is logged, as Zenoh logs one, and the others still get theirs."""

    def __init__(self, session: zenoh.Session, shares: bool = False) -> None:
        super().__init__(session, shares)
        self.subscribers: list[_LocalSubscription] = []  # replaced whole, under `changing`
        self.version = 0  # changes with the subscribers (links keep their matches per version)
        self.changing = threading.Lock()  # workers of the process subscribe from their threads
        self._thread = _Thread()

    def publisher(self, key: str, shared: bool = False) -> Link:
        remote = zenoh.Locality.REMOTE
        pub = self.session.declare_publisher(
            key, congestion_control=BLOCK, allowed_destination=remote
        )
        return _LocalLink(self, key, _ZenohLink(pub, shared and self.shares), pub)

    def subscribe(self, key: str, callback: Callable[[Message], None]) -> Subscription:
        # other processes' frames come through Zenoh; this one's links put none locally
        sub = _LocalSubscription(self, key, callback, super().subscribe(key, callback))
        with self.changing:
            self.subscribers = [*self.subscribers, sub]
            self.version += 1
        return sub

    def targets(self, key: str) -> list[Callable[[Message], None]]:
        """The callbacks of this process's subscribers to `key`."""
        return [s.callback for s in self.subscribers if matches(s.key, key)]

    def held(self, lock: threading.Lock) -> AbstractContextManager[object]:
        return _Held(self, lock)

    def deliver(self, callbacks: list[Callable[[Message], None]], message: Message) -> None:
        """Hand `message` to `callbacks` in this thread: now, or once it holds no turn."""
        self._thread.pending.extend((c, message) for c in callbacks)
        self._hand_over()

    def _hand_over(self) -> None:
        thread = self._thread
        if thread.depth or thread.handing:
            return  # the thread's outermost turn, or hand-over, does it (no recursion)
        thread.handing = True
        try:
            while thread.pending:
                callback, message = thread.pending.popleft()
                try:
                    callback(message)
                except Exception:
                    log.exception("a subscriber to %s failed", message.key)
        finally:
            thread.handing = False


class _Held:
    """`LocalBus.held`: `lock` held, the thread's turn counted; once the outermost turn lets
    go without an exception, the frames put meanwhile are handed over (a class: a
    generator's context manager cost twice as much, four times a batch)."""

    __slots__ = ("bus", "lock", "thread")

    def __init__(self, bus: LocalBus, lock: threading.Lock) -> None:
        self.bus, self.lock, self.thread = bus, lock, bus._thread

    def __enter__(self) -> threading.Lock:
        self.lock.acquire()
        self.thread.depth += 1
        return self.lock

    def __exit__(self, kind: type[BaseException] | None, *_: object) -> None:
        thread = self.thread
        thread.depth -= 1
        self.lock.release()
        if kind is None and thread.pending:  # else nothing to hand over
            self.bus._hand_over()


@dataclass
class _LocalSubscription:
    bus: LocalBus
    key: str
    callback: Callable[[Message], None]
    remote: Subscription

    def undeclare(self) -> None:
        bus = self.bus
        with bus.changing:
            bus.subscribers = [s for s in bus.subscribers if s is not self]
            bus.version += 1
        self.remote.undeclare()


class _LocalLink:
    """A `LocalBus` link: to other processes through `remote` while one subscribes, to this
    process's subscribers in the publisher's thread."""

    def __init__(
        self, bus: LocalBus, key: str, remote: _ZenohLink, publisher: zenoh.Publisher
    ) -> None:
        self.bus, self.key, self._out, self._pub = bus, key, remote, publisher
        self._listener = publisher.declare_matching_listener(self._on_matching)
        self._remote = matched(publisher)  # another process subscribes
        self._version = -1
        self._targets: list[Callable[[Message], None]] = []

    def _on_matching(self, status: zenoh.MatchingStatus) -> None:
        self._remote = status.matching

    def put(self, payload: bytes, tag: bytes | None = None) -> None:
        if self._remote:
            self._out.put(payload, tag)
        if self._version != self.bus.version:
            self._version, self._targets = self.bus.version, self.bus.targets(self.key)
        if self._targets:
            self.bus.deliver(self._targets, Message(self.key, payload, tag))

    def undeclare(self) -> None:
        self._listener.undeclare()
        self._pub.undeclare()


def matches(pattern: str, key: str) -> bool:
    """Whether `key` falls under the key expression `pattern` (Zenoh's own matching)."""
    return zenoh.KeyExpr(pattern).intersects(zenoh.KeyExpr(key))


@dataclass
class _MemorySubscription:
    bus: MemoryBus
    key: str
    callback: Callable[[Message], None]

    def undeclare(self) -> None:
        if self in self.bus.subscribers:
            self.bus.subscribers.remove(self)


@dataclass
class _MemoryLink:
    bus: MemoryBus
    key: str

    def put(self, payload: bytes, tag: bytes | None = None) -> None:
        self.bus.put(self.key, payload, tag)

    def undeclare(self) -> None:
        """Nothing to release in memory."""


@dataclass
class MemoryBus:
    """The bus in one process: a put queues one delivery per matching subscriber in
    `pending` (subscribers are matched when the frame is put, as Zenoh does); `deliver`
    hands one over. Whoever drives the bus chooses the order (zendyn.actors.core.local)."""

    subscribers: list[_MemorySubscription] = field(default_factory=list)
    pending: list[tuple[Callable[[Message], None], Message]] = field(default_factory=list)

    def publisher(self, key: str, shared: bool = False) -> Link:
        return _MemoryLink(self, key)

    def subscribe(self, key: str, callback: Callable[[Message], None]) -> Subscription:
        sub = _MemorySubscription(self, key, callback)
        self.subscribers.append(sub)
        return sub

    def put(self, key: str, payload: bytes, tag: bytes | None = None) -> None:
        message = Message(key, payload, tag)
        self.pending += [(s.callback, message) for s in self.subscribers if matches(s.key, key)]

    def deliver(self, at: int) -> Message:
        """Hand pending delivery `at` to its subscriber; the message."""
        callback, message = self.pending.pop(at)
        callback(message)
        return message
