"""Telling a user that a step is slow while it runs: a line once the step has taken a while
(compiling the kernels on a machine's first run, building a hundred-joint tree's schema)."""

from __future__ import annotations

import contextlib
import sys
import threading
from collections.abc import Callable, Iterator

__all__ = ["Say", "stderr", "told_if_slow"]

Say = Callable[[str], None]


def stderr(text: str) -> None:
    """The default listener: a `zendyn: ...` line on stderr."""
    print(f"zendyn: {text}", file=sys.stderr, flush=True)


@contextlib.contextmanager
def told_if_slow(after_s: float, text: str, say: Say = stderr) -> Iterator[threading.Event]:
    """Say `text` if the block still runs `after_s` seconds after it began; the event it
    yields is set once that was said (the caller may then say how it ended)."""
    done, told = threading.Event(), threading.Event()

    def notice() -> None:
        if not done.wait(after_s):
            say(text)
            told.set()

    watcher = threading.Thread(target=notice, daemon=True)
    watcher.start()
    try:
        yield told
    finally:
        done.set()
        watcher.join()
