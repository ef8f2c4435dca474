"""Ending a child process this process started: wait for it to leave, then SIGTERM, then
SIGKILL. Only ever by PID, on a process we hold."""

from __future__ import annotations

import subprocess
from typing import Any

__all__ = ["end_process"]


def end_process(proc: subprocess.Popen[Any], wait_s: float, grace_s: float) -> None:
    """Give `proc` `wait_s` seconds to exit by itself, then SIGTERM it and give it `grace_s`
    more, then SIGKILL it; returns once it has exited."""
    try:
        proc.wait(timeout=wait_s)
    except subprocess.TimeoutExpired:
        proc.terminate()
        try:
            proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
