"""How zendyn's own processes manage memory: numpy temporaries kept in glibc's heap, and
a long job's set-up kept out of the cyclic garbage collector's full passes.

glibc serves every allocation above its mmap threshold (128 KiB at start) with a fresh
mmap, so each batched temporary pays page faults on first touch and an munmap on free:
about a third of the reference evaluator's time at batch 1024. Raising the mmap and trim
thresholds lets freed blocks be reused. Called by zendyn's entry points (CLI, workers,
benchmarks), never on import, since it changes the whole process.

A set-up run leaves about 150,000 long-lived objects (modules, the compiled kernels, the
schema, the placement's structures), and each full pass of the collector walks them all:
50-110 ms on this project's VM, about once a second in a driver or a worker streaming at
batch 1, the data plane stalled each time. Frozen once a run (or a worker's first
placement) is set up (`Frozen`, `gc.freeze`), they are skipped; thawed when the last holder
of the process stops, and collected in one full pass before the next holder freezes, so
whatever they left as cyclic garbage (a replaced placement's, an ended run's) is freed as
before. Process-wide, and a hint only: nothing's result depends on it.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import threading
from typing import Any

__all__ = ["Frozen", "keep_temporaries_in_heap", "release_free_memory"]

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3


def keep_temporaries_in_heap(threshold: int = 256 << 20) -> bool:
    """Raise glibc's mmap threshold to `threshold` bytes (trim at twice it).

    Returns False, changing nothing, where the C library is not glibc.
    """
    mallopt = _glibc("mallopt")
    if mallopt is None:
        return False
    ok = mallopt(_M_MMAP_THRESHOLD, threshold) == 1
    return ok and mallopt(_M_TRIM_THRESHOLD, 2 * threshold) == 1


def release_free_memory() -> bool:
    """Give the heap's free blocks back to the system (glibc's malloc_trim): with the high
    trim threshold above, a worker whose placement changed would otherwise keep the old
    placement's buffers resident for good. False where the C library is not glibc."""
    trim = _glibc("malloc_trim")
    return trim is not None and bool(trim(0))


def _glibc(function: str) -> Any:
    name = ctypes.util.find_library("c")
    try:
        return getattr(ctypes.CDLL(name or "libc.so.6"), function)
    except (OSError, AttributeError):
        return None


_lock = threading.Lock()
_holders = 0  # runs and workers of this process between their freeze and their thaw
_thawed = False  # objects were given back since the last full pass


class Frozen:
    """One holder's part: `freeze()` once set up (again: a no-op), `thaw()` when it stops;
    the objects stay frozen while any holder of the process has frozen and not thawed."""

    def __init__(self) -> None:
        self.held = False

    def freeze(self) -> None:
        """Every object of the process so far out of the full passes (this holder's first
        call); the first holder after a thaw collects what the thawed left as garbage."""
        global _holders, _thawed
        with _lock:
            if not self.held:
                self.held = True
                _holders += 1
                if _holders == 1 and _thawed:
                    gc.collect()
                    _thawed = False
                gc.freeze()

    def thaw(self) -> None:
        """This holder is done; the last one's thaw gives the frozen objects back."""
        global _holders, _thawed
        with _lock:
            if self.held:
                self.held = False
                _holders -= 1
                if _holders == 0:
                    gc.unfreeze()
                    _thawed = True
