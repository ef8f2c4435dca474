"""Starting a run's dashboard in its own process (`zendyn dashboard`), and letting it finish."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from zendyn.actors.data.description import extension_modules
from zendyn.actors.data.transport import connect_args
from zendyn.actors.shells.processes import end_process
from zendyn.actors.shells.run import Run
from zendyn.schema import RunError

__all__ = ["finish_dashboard", "start_dashboard"]


def start_dashboard(
    run: Run, save: Path | None = None, web: bool = False, bind: str = "127.0.0.1",
    port: int = 9090, quiet: bool = False,
) -> subprocess.Popen[str]:  # fmt: skip
    """`zendyn dashboard` for this run, in its own process; returns once it is subscribed."""
    cmd = [sys.executable, "-m", "zendyn.actors.cli", "dashboard", "--run", run.id,
           *connect_args(run.endpoints)]  # fmt: skip
    cmd += [a for m in extension_modules(run.schema) for a in ("--allow-extension", m)]
    if save:
        cmd += ["--save", str(save)]
    if web:
        cmd += ["--web", "--bind", bind, "--port", str(port)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    for line in proc.stdout:
        if not quiet:
            print(line.rstrip(), file=sys.stderr)
        if line.startswith("dashboard ready"):
            return proc
    msg = f"the dashboard exited (code {proc.wait()}) before it was ready"
    raise RunError(msg)


def finish_dashboard(proc: subprocess.Popen[str] | None, timeout: float = 60.0) -> None:
    """Let the dashboard write its last data and leave (it does when the run stops); after
    `timeout` s (at once with 0, when the run failed), SIGTERM it: it then ends its viewer."""
    if proc is not None:
        end_process(proc, timeout, grace_s=10.0)
