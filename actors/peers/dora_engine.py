"""dora-rs as a peer: the dataflow of a placement (zendyn.actors.peers.dora_flow) written
as dora's YAML and run with `dora run` (local mode: no coordinator, no daemon to start),
once per mode; the driver node measures and writes its rows (zendyn.actors.peers.dora_node).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from zendyn.schema import Schema, ZendynError

from .dora_flow import DORA_MODES, DRIVER, Flow

__all__ = ["DORA_MODES", "dataflow_yaml", "run_dora"]

# Frames an input holds, and reliable delivery: dora 1.1's default (`drop_oldest`, its
# direct zenoh path between nodes) lost frames here in every run (docs/peers.md), where
# `backpressure` keeps them on the daemon's path and holds the sender while the queue is full.
QUEUE = 1024
SETTLE_S = 30.0  # dora's start, the nodes' imports and each batch's warm-up, at most


def _dora() -> str:
    """The `dora` command of this Python's environment, else the one on PATH."""
    here = Path(sys.executable).with_name("dora")
    found = str(here) if here.is_file() else shutil.which("dora")
    if found is None:
        msg = "--peers dora: the dora command is missing (pip install zendyn[peers])"
        raise ZendynError(msg)
    return found


def _quoted(text: str) -> str:
    return json.dumps(text)  # a JSON string is a YAML string


def dataflow_yaml(flow: Flow, description: Path, out: Path, args: dict[str, Any]) -> str:
    """dora's YAML for `flow`: every node runs zendyn.actors.peers.dora_node."""
    common = [f"--description {description}", f"--mode {flow.mode}",
              f"--workers {flow.workers}", f"--window {args['window']}"]  # fmt: skip
    lines = [f"# zendyn's {flow.mode} placement over {flow.workers} workers, as a dora dataflow",
             "nodes:"]  # fmt: skip
    for node in flow.nodes():
        name = str(node["id"])
        if name == DRIVER:
            own = [f"--batches {args['batches']}", f"--seconds {args['seconds']}", f"--out {out}"]
        else:
            own = [f"--name {name}"]
        command = " ".join(["-m zendyn.actors.peers.dora_node", *common, *own])
        lines += [f"  - id: {name}", f"    path: {_quoted(sys.executable)}",
                  f"    args: {_quoted(command)}"]  # fmt: skip
        inputs = node["inputs"]
        assert isinstance(inputs, dict)
        if inputs:
            lines.append("    inputs:")
            policy = f"queue_size: {QUEUE}, queue_policy: backpressure"
            lines += [f"      {key}: {{source: {src}, {policy}}}" for key, src in inputs.items()]
        outputs = node["outputs"]
        assert isinstance(outputs, list)
        if outputs:
            lines.append(f"    outputs: [{', '.join(outputs)}]")
    return "\n".join(lines) + "\n"


def run_dora(
    schema: Schema, folder: Path, workers: int, batches: str, window: int, seconds: float
) -> Iterator[dict[str, Any]]:
    """Every mode's rows (engine `dora`), each dataflow bounded in time."""
    dora = _dora()
    description = folder / "description.json"
    sizes = len(batches.split(","))
    bound = SETTLE_S + sizes * (2 * seconds + 5.0)
    for mode in DORA_MODES:
        flow = Flow(schema, workers, mode)
        out = folder / f"dora-{mode}.json"
        path = folder / f"dora-{mode}.yml"
        path.write_text(dataflow_yaml(flow, description, out, {
            "window": window, "batches": batches, "seconds": seconds}))  # fmt: skip
        t0 = time.time()
        cmd = [dora, "run", str(path), "--stop-after", f"{bound:.0f}s", "--log-level", "warn"]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=bound + 30, cwd=folder,
                              check=False)  # fmt: skip
        if not out.is_file():
            lines = [ln for ln in (done.stdout + done.stderr).splitlines() if ln.strip()]
            why = lines[-1] if lines else f"exit code {done.returncode}"
            msg = f"dora {mode} dataflow gave no results: {why}"
            raise ZendynError(msg)
        result = json.loads(out.read_text())
        for row in result["rows"]:
            yield {"engine": "dora", "mode": mode, **row, "startup_s": result["started"] - t0}
