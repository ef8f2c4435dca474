"""A wait that says what it sees: one line every few seconds, and the same line on giving up.

A driver waiting for workers and a worker waiting for its run otherwise look hung; the line
names what has been seen so far, how the process is connected and what to check.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

__all__ = ["Waiting"]

REPORT_EVERY_S = 5.0


class Waiting:
    """Reports `WHO: waiting for WHAT: SEEN (TRANSPORT); HINT` every `every` seconds on `log`."""

    def __init__(
        self, log: logging.Logger, who: str, what: str, transport: str, hint: str,
        every: float = REPORT_EVERY_S,
    ) -> None:  # fmt: skip
        self.log, self.who, self.what = log, who, what
        self.transport, self.hint, self.every = transport, hint, every
        self._next = time.monotonic() + every

    def line(self, seen: str) -> str:
        """The one line: what is awaited, what is seen, the transport, what to check."""
        return f"waiting for {self.what}: {seen} ({self.transport}); {self.hint}"

    def poll(self, seen: Callable[[], str]) -> None:
        """Log the line if `every` seconds passed since the last one (`seen` is only called
        then)."""
        now = time.monotonic()
        if now >= self._next:
            self._next = now + self.every
            self.log.warning("%s: %s", self.who, self.line(seen()))
