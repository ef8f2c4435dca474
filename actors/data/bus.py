"""The transport seam of the data plane: links between the driver and workers, as one small
protocol with two implementations, Zenoh (`ZenohBus`) and memory (`MemoryBus`).

A link is a publisher on a key; a frame is its payload with an optional tag (the placement
version, a Zenoh attachment). The runtime's shells publish and subscribe through a `Bus`
only, so the same cores run over Zenoh across processes and hosts, or in one process over
`MemoryBus`, whose deliveries a seeded runner orders, delays, repeats or drops
(zendyn.actors.core.local).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

import zenoh

__all__ = ["Bus", "Link", "MemoryBus", "Message", "Subscription", "ZenohBus", "matches"]


class Message(NamedTuple):
    """A frame as it arrives: its key, payload and tag (None: untagged)."""

    key: str
    payload: bytes
    tag: bytes | None = None


class Link(Protocol):
    """A declared publisher on one key."""

    def put(self, payload: bytes, tag: bytes | None = None) -> None: ...

    def undeclare(self) -> None: ...


class Subscription(Protocol):
    def undeclare(self) -> None: ...


class Bus(Protocol):
    """Publishers and subscribers on keys (key expressions, wildcards too, for subscribers)."""

    def publisher(self, key: str) -> Link: ...

    def subscribe(self, key: str, callback: Callable[[Message], None]) -> Subscription: ...


class _ZenohLink:
    def __init__(self, publisher: zenoh.Publisher) -> None:
        self._pub = publisher

    def put(self, payload: bytes, tag: bytes | None = None) -> None:
        self._pub.put(payload, attachment=tag)

    def undeclare(self) -> None:
        self._pub.undeclare()


class ZenohBus:
    """The bus over a Zenoh session: data links block when congested (no frame is dropped
    by Zenoh; losses come from the network and are redriven)."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session

    def publisher(self, key: str) -> Link:
        block = zenoh.CongestionControl.BLOCK
        return _ZenohLink(self.session.declare_publisher(key, congestion_control=block))

    def subscribe(self, key: str, callback: Callable[[Message], None]) -> Subscription:
        def on_sample(sample: zenoh.Sample) -> None:
            tag = None if sample.attachment is None else sample.attachment.to_bytes()
            callback(Message(str(sample.key_expr), sample.payload.to_bytes(), tag))

        subscriber: Subscription = self.session.declare_subscriber(key, on_sample)
        return subscriber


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

    def publisher(self, key: str) -> Link:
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
