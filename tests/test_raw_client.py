"""The key space and wire format are a public interface: docs/raw_client.py, a plain
zenoh-python script that does not import zendyn, drives a served run's workers."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
from zendyn.actors.data.transport import loopback_endpoint
from zendyn.schema import Evaluator, build_schema, load_robot

ROOT = Path(__file__).resolve().parent.parent


def test_raw_zenoh_client_drives_the_workers() -> None:
    endpoint, run_id = loopback_endpoint(), "rawdemo"
    server = subprocess.Popen(
        [sys.executable, "-m", "zendyn.actors.cli", "run", "--serve", "--run", run_id, "--listen", endpoint, "--workers", "2"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert server.stdout is not None
        assert server.stdout.readline().startswith(f"serving run {run_id}")
        client = subprocess.run(
            [sys.executable, str(ROOT / "docs" / "raw_client.py"), "--run", run_id, "--ticks", "40"],
            capture_output=True, text=True, timeout=120, check=True,
        )  # fmt: skip
        assert (
            "zendyn"
            not in (ROOT / "docs" / "raw_client.py")
            .read_text()
            .split('"""', 2)[2]
            .split("import zenoh")[0]
        )
    finally:
        server.send_signal(signal.SIGINT)
        assert server.wait(timeout=30) == 0
    ticks = json.loads(client.stdout)["ticks"]
    assert len(ticks) == 40
    q, dq, ddq, tau = (np.array([t[k] for t in ticks]) for k in ("q", "dq", "ddq", "tau"))
    ref = Evaluator(build_schema(load_robot("ur5")))(q, dq, ddq).tau
    assert np.max(np.abs(tau - ref)) <= 1e-9
