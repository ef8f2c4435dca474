"""Zenoh shared memory for a process's large data frames to the workers of its host: one pool
per process, made for the first such frame and kept for the process's life, and only where
the processes can lock what they map.

Zenoh's own use of shared memory (every message over 3 KB, through a pool per session) stays
off: a receiver maps and locks each sender's pool for the rest of its life
(eclipse-zenoh/zenoh#2787), and a driver that had run 300 runs lost replies. Here only links
to workers, which live one run, carry shared frames; what goes to a driver, a dashboard or
any other long-lived process is copied as before. A receiver that cannot lock a segment
drops the frame without a word (eclipse-zenoh/zenoh#2788), so a process takes part only if
its locked memory is not limited (CAP_IPC_LOCK, or `ulimit -l unlimited`); the processes of
a local run inherit the driver's limits, and a process that does not take part gets copies.
"""

from __future__ import annotations

import logging
import resource
import threading
from pathlib import Path

import zenoh
from zenoh import shm

__all__ = ["MIN_SHARED_BYTES", "POOL_BYTES", "can_lock", "in_shared_memory"]

# frames from this size on go through the pool: 1-process-to-1 A/B here (2026-12-25, 8 in
# flight) 64 KiB: no faster; 256 KiB: 2.0x the frames a second, 1 MiB: 3.4x, 8 MiB: 5.7x
MIN_SHARED_BYTES = 128 << 10
POOL_BYTES = 64 << 20  # a process's pool: 8 batches in flight of a 4096-tick UR5 source frame
log = logging.getLogger("zendyn.shared_memory")
_IPC_LOCK = 14  # the capability's bit in /proc/self/status's CapEff
_pool: list[shm.ShmProvider | None] = []  # made once (`_provider`); None: it could not be
_making = threading.Lock()


def can_lock() -> bool:
    """Whether this process may lock every pool it maps: CAP_IPC_LOCK, or no RLIMIT_MEMLOCK."""
    if resource.getrlimit(resource.RLIMIT_MEMLOCK)[0] == resource.RLIM_INFINITY:
        return True
    try:
        status = Path("/proc/self/status").read_text()
    except OSError:
        return False
    caps = [line.split()[1] for line in status.splitlines() if line.startswith("CapEff:")]
    return bool(caps) and bool(int(caps[0], 16) >> _IPC_LOCK & 1)


def _provider() -> shm.ShmProvider | None:
    with _making:
        if not _pool:
            try:
                _pool.append(shm.ShmProvider.default_backend(POOL_BYTES))
            except zenoh.ZError as exc:  # no room in /dev/shm: frames are copied
                log.warning("no shared memory for large frames (%s): they are copied", exc)
                _pool.append(None)
        return _pool[0]


def in_shared_memory(payload: bytes) -> bytes | shm.ZShmMut:
    """`payload` copied into this process's pool (made now if not yet), or `payload` itself
    when the pool has no room for it (frames in flight not yet read): a put never waits."""
    provider = _provider()
    if provider is None:
        return payload
    try:
        buf = provider.alloc(len(payload), shm.GarbageCollect())
    except zenoh.ZError:
        return payload
    buf[0 : len(payload)] = payload
    return buf
