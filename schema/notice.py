"""Telling a user that a step is slow while it runs: a line once the step has taken a while
(compiling the kernels on a machine's first run, building a hundred-joint tree's schema)."""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

__all__ = ["Say", "SlowStep", "stderr", "told_if_slow"]

Say = Callable[[str], None]


def stderr(text: str) -> None:
    """The default listener: a `zendyn: ...` line on stderr."""
    print(f"zendyn: {text}", file=sys.stderr, flush=True)


@dataclass
class SlowStep:
    """A step `told_if_slow` watched, read once its block has ended: whether the user was
    told it is slow (then the caller says how it ended), and the seconds it took."""

    told: bool = False
    seconds: float = 0.0


@contextlib.contextmanager
def told_if_slow(after_s: float, text: str, say: Say = stderr) -> Iterator[SlowStep]:
    """Say `text` if the block still runs `after_s` seconds after it began; the step it
    yields says whether that was said and, once the block ends, how long it took."""
    done, step, started = threading.Event(), SlowStep(), time.monotonic()

    def notice() -> None:
        if not done.wait(after_s):
            say(text)
            step.told = True

    watcher = threading.Thread(target=notice, daemon=True)
    watcher.start()
    try:
        yield step
    finally:
        done.set()
        watcher.join()
        step.seconds = time.monotonic() - started
