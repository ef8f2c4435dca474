"""Keep large numpy temporaries in the heap of zendyn's own processes.

glibc serves every allocation above its mmap threshold (128 KiB at start) with a fresh
mmap, so each batched temporary pays page faults on first touch and an munmap on free:
about a third of the reference evaluator's time at batch 1024. Raising the mmap and trim
thresholds lets freed blocks be reused. Called by zendyn's entry points (CLI, workers,
benchmarks), never on import, since it changes the whole process.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from typing import Any

__all__ = ["keep_temporaries_in_heap", "release_free_memory"]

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
