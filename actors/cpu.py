"""This process's CPU time by kind of thread, from Linux's /proc: the main thread (where a
worker's kernels and bookkeeping run), Zenoh's runtime threads, and the Python threads
Zenoh's callbacks run in. What `zendyn bench` splits a batch's cost into."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["ZENOH_THREADS", "thread_times"]

# the names Zenoh gives its runtime's threads (tokio workers: rx-0, tx-0, net-0, app-0, acc-0)
ZENOH_THREADS = ("rx-", "tx-", "net-", "app-", "acc-")
_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 0.01


def thread_times() -> dict[str, float]:
    """Seconds of CPU (user + system) so far of this process's threads, by kind: `main`,
    `zenoh` and `callbacks` (every other thread: Python's, Zenoh's callbacks run there).
    Empty where /proc is not there (not Linux)."""
    tasks = Path(f"/proc/{os.getpid()}/task")
    out = {"main": 0.0, "zenoh": 0.0, "callbacks": 0.0}
    if not tasks.is_dir():
        return {}
    for task in tasks.iterdir():
        try:
            stat = (task / "stat").read_text()
        except OSError:  # the thread ended meanwhile
            continue
        name = stat[stat.index("(") + 1 : stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2 :].split()
        seconds = (int(fields[11]) + int(fields[12])) * _TICK_S  # utime, stime
        if task.name == str(os.getpid()):
            out["main"] += seconds
        elif name.startswith(ZENOH_THREADS):
            out["zenoh"] += seconds
        else:
            out["callbacks"] += seconds
    return out
