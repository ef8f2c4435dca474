"""This process's CPU time by kind of thread, from Linux's /proc: the main thread (where a
worker's kernels and bookkeeping run), Zenoh's runtime threads, and the Python threads
Zenoh's callbacks run in. What `zendyn bench` splits a batch's cost into.

A thread's time is its scheduler runtime in nanoseconds (`schedstat`), where the kernel
keeps it, else its user + system time in clock ticks (`stat`, 10 ms here: a measurement of
a tenth of a second could read a busy thread as idle); the process's total, ended threads
included, is `time.process_time`."""

from __future__ import annotations

import contextlib
import os
import time
from pathlib import Path

__all__ = ["ZENOH_THREADS", "cpu_us", "thread_times"]

# the names Zenoh gives its runtime's threads (tokio workers: rx-0, tx-0, net-0, app-0, acc-0)
ZENOH_THREADS = ("rx-", "tx-", "net-", "app-", "acc-")
_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 0.01


def _runtime(task: Path, stat: str) -> tuple[str, float]:
    """A thread's name and CPU seconds: from `schedstat` (ns) if there, else from `stat`."""
    name, seconds = _seconds(stat)
    with contextlib.suppress(OSError, ValueError, IndexError):
        seconds = int((task / "schedstat").read_text().split()[0]) * 1e-9
    return name, seconds


def _seconds(stat: str) -> tuple[str, float]:
    """A /proc stat line's name and its user + system CPU seconds."""
    fields = stat[stat.rindex(")") + 2 :].split()
    return stat[stat.index("(") + 1 : stat.rindex(")")], (
        int(fields[11]) + int(fields[12])
    ) * _TICK_S


def thread_times() -> dict[str, float]:
    """Seconds of CPU (user + system) so far of this process's threads, by kind: `main`,
    `zenoh` and `callbacks` (every other thread, Python's, where Zenoh's callbacks run,
    and the threads that ended: the process's total less the other two). Empty where
    /proc is not there (not Linux)."""
    pid = os.getpid()
    tasks = Path(f"/proc/{pid}/task")
    if not tasks.is_dir():
        return {}
    total = time.process_time()
    main = zenoh = 0.0
    for task in tasks.iterdir():
        try:
            name, seconds = _runtime(task, (task / "stat").read_text())
        except OSError:  # the thread ended meanwhile
            continue
        if task.name == str(pid):
            main = seconds
        elif name.startswith(ZENOH_THREADS):
            zenoh += seconds
    return {"main": main, "zenoh": zenoh, "callbacks": max(0.0, total - main - zenoh)}


def cpu_us(before: dict[str, float], after: dict[str, float], count: int) -> dict[str, float]:
    """µs of CPU per one of `count` (batches, round trips) between two `thread_times`, by
    kind of thread and in all (`total`)."""

    def us(seconds: float) -> float:
        return round(1e6 * seconds / count, 1)

    parts = {k: us(after[k] - before.get(k, 0.0)) for k in after}
    return {**parts, "total": us(sum(after.values()) - sum(before.values()))}
