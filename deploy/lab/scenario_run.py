"""`zendyn scenario run|check`: run scenario files (set up, fault, verdict, tear down).

A scenario without hosts runs in this process: its workers are local processes (behind a
TLS router on loopback with `security = true`). One with hosts gets a namespace lab: the
router and the workers start on their hosts, and this command runs itself again on the
lab's driver host (`--inside`, with the lab's layout in a file) to drive the run and
inject the faults there; the lab is removed afterwards, also when the scenario fails.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from zendyn.actors.data.keys import key_chunk
from zendyn.actors.data.trajectory import Trajectory, load_trajectory, make_trajectory
from zendyn.actors.data.transport import connect_args, free_port
from zendyn.actors.measure.report import accuracy, summarize
from zendyn.actors.shells.run import Run, RunOptions
from zendyn.dashboards.launch import finish_dashboard, start_dashboard
from zendyn.deploy.inventory import router_names
from zendyn.deploy.secure import secured_folder
from zendyn.schema import RunError, Schema, build_schema, load_robot

from .faults import Injector, Routers, Worker, local_workers, popen_router
from .labrun import (
    lab_hosts,
    mesh_commands,
    router_endpoint,
    start_router,
    start_workers,
    wait_for_router,
)
from .netns import Lab
from .scenario import Host, Scenario
from .verdict import check

__all__ = ["run_inside", "run_scenario"]

CLI = [sys.executable, "-m", "zendyn.actors.cli"]


def _schema(s: Scenario) -> Schema:
    robot = load_robot(s.robot.name or str(s.resolve(s.robot.urdf or "")))
    return build_schema(robot, gravity=np.array(s.robot.gravity))


def _trajectory(s: Scenario, schema: Schema) -> Trajectory:
    t = s.trajectory
    if t.kind == "file":
        return load_trajectory(s.resolve(t.path or ""), schema.robot, t.rate_hz)
    return make_trajectory(schema.robot, t.kind, t.ticks, t.rate_hz, t.seed, t.amplitude,
                           t.frequency_hz, t.waypoints)  # fmt: skip


def _options(s: Scenario, **changes: Any) -> RunOptions:
    top = s.topology
    placement = top.placement
    if placement not in ("balanced", "level"):  # files are relative to the scenario
        prefix = "host:" if placement.startswith("host:") else ""
        placement = prefix + str(s.resolve(placement.removeprefix("host:")))
    options = RunOptions(
        workers=top.workers, batch=top.batch, window=top.window, placement=placement,
        expire_after=top.expire_after_s, rejoin_timeout=top.rejoin_timeout_s,
        cfg=(f"transport/link/tx/lease:{top.lease_ms}",), stall_timeout=120.0,
    )  # fmt: skip
    for key, value in changes.items():
        setattr(options, key, value)
    return options


@contextlib.contextmanager
def _secured(s: Scenario, schema: Schema) -> Iterator[dict[str, Any]]:
    """With `security`: TLS routers on loopback (`topology.routers`, meshed) with the run's
    access control, and the configs of every role (and `none`: no certificate); without:
    nothing."""
    if not s.topology.security:
        yield {}
        return
    with tempfile.TemporaryDirectory() as tmp:
        folder = secured_folder(Path(tmp), schema)
        names = router_names(s.topology.routers)
        endpoints = [f"tls/127.0.0.1:{free_port()}" for _ in names]
        commands = {
            r: [*CLI, "router", "--config", str(folder / "router.json5"), "--listen", endpoints[i],
                "--acl", str(folder / "acl.json"),
                *connect_args(endpoints[:i])]
            for i, r in enumerate(names)
        }  # fmt: skip
        routers = Routers({r: popen_router(cmd).pid for r, cmd in commands.items()},
                          lambda r: popen_router(commands[r]).pid)  # fmt: skip
        try:
            yield {
                "options": {
                    "config": folder / "driver.json5",
                    "connect": tuple(endpoints),
                    "worker_config": folder / "workers" / "{worker}.json5",  # one each
                },
                "sessions": {  # a rogue with worker rights is worker w0
                    r: folder / f"{r}.json5" for r in ("dashboard", "source", "none")
                }
                | {"worker": folder / "workers" / "w0.json5"},
                "router": endpoints[0],
                "routers": routers,
            }
        finally:
            for pid in routers.pids.values():
                os.kill(pid, signal.SIGTERM)
                os.waitpid(pid, 0)


def _exactly_once(run: Run, ticks: int) -> bool:
    firsts = [np.arange(f, f + len(t)) for f, t in run.results]
    delivered = np.concatenate(firsts) if firsts else np.zeros(0, int)
    return len(delivered) == ticks and bool((delivered == np.arange(ticks)).all())


def _drive(
    s: Scenario, options: RunOptions, env: dict[str, Any], save: Path | None, web: bool,
    lab: Lab | None = None, workers: list[Worker] | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Run the scenario's trajectory with its faults; the outcome (see `run_scenario`)."""
    schema = _schema(s)
    trajectory = _trajectory(s, schema)
    error = None
    summary = None
    with Run(schema, options) as run:
        known = (lambda: workers) if workers is not None else (lambda: local_workers(run))
        injector = Injector(
            run, list(s.faults), known,
            lab=lab, routers=env.get("routers"), sessions=env.get("sessions", {}),
            router=env.get("router", ""), seed=s.trajectory.seed,
        )  # fmt: skip
        dashboard = start_dashboard(run, save, web, quiet=True) if save or web else None
        try:
            for _ in run.stream(trajectory, injector):
                pass
            injector.settle()
            run.collect_stats()
        except RunError as exc:
            error = str(exc)
        except BaseException:
            finish_dashboard(dashboard, timeout=0)
            raise
        finally:
            injector.release()
    finish_dashboard(dashboard)
    if error is None:
        summary = summarize(run, trajectory, accuracy(run, trajectory))
    rows = check(s.expect, summary, error, _exactly_once(run, trajectory.ticks), injector.rogues,
                 injector.fuzzed)  # fmt: skip
    return {
        "name": s.name, "file": s.path, "passed": all(r["passed"] for r in rows),
        "expectations": rows, "summary": summary, "error": error, "faults": injector.log,
    }  # fmt: skip


def _on_lab(s: Scenario, save: Path | None) -> dict[str, Any]:
    """A scenario with hosts: make the lab, start router and workers, drive it from the
    lab's driver host (this command, `--inside`), remove the lab."""
    layout = {h.name: h.workers for h in s.topology.hosts if isinstance(h, Host)}
    run_id = f"{key_chunk(s.name)}-{os.getpid()}"
    top = s.topology
    with Lab(lab_hosts(layout, top.routers)) as lab, tempfile.TemporaryDirectory() as tmp:
        commands = mesh_commands(lab, top.routers)
        started = {r: start_router(lab, r, cmd) for r, cmd in commands.items()}
        endpoints = [router_endpoint(lab, r) for r in commands]
        procs = start_workers(lab, run_id, layout, endpoints, top.mode)
        topology = {
            "tag": lab.tag, "hosts": lab.hosts, "run": run_id, "mode": top.mode,
            "routers": [
                {"name": r, "endpoint": router_endpoint(lab, r), "pid": started[r].pid,
                 "command": commands[r]} for r in commands
            ],
            "driver": lab.address("driver"),
            "workers": [
                {"id": w, "host": w.rsplit("-w", 1)[0], "pid": p.pid} for w, p in procs.items()
            ],
        }  # fmt: skip
        (Path(tmp) / "topology.json").write_text(json.dumps(topology))
        out = Path(tmp) / "outcome.json"
        cmd = ["ip", "netns", "exec", lab.namespace("driver"), *CLI, "scenario", "run", s.path,
               "--inside", str(Path(tmp) / "topology.json"), "--json", str(out)]  # fmt: skip
        cmd += ["--rerun-save", str(save)] if save else []
        log = Path(tmp) / "driver.log"
        with log.open("w") as stderr:
            subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=stderr, timeout=1800, check=False)
        if not out.exists():
            why = log.read_text().strip()[-1500:]
            msg = f"scenario {s.name}: the driver on the lab failed: {why}"
            raise RunError(msg)
        return dict(json.loads(out.read_text())["scenarios"][0])


def run_inside(s: Scenario, topology_file: Path, save: Path | None) -> dict[str, Any]:
    """The driver side of a lab scenario, on the lab's driver host."""
    topo = json.loads(topology_file.read_text())
    lab = Lab.attach(topo["tag"], topo["hosts"])
    commands = {r["name"]: r["command"] for r in topo["routers"]}

    def start(name: str) -> int:
        # its own output only: an inherited pipe of ours would keep our caller waiting
        proc = lab.popen(name, commands[name], stdout=subprocess.PIPE,
                         stderr=subprocess.DEVNULL, text=True)  # fmt: skip
        wait_for_router(proc)
        return proc.pid

    routers = Routers({r["name"]: r["pid"] for r in topo["routers"]}, start)
    endpoints = tuple(r["endpoint"] for r in topo["routers"])
    peer = topo["mode"] == "peer"
    options = _options(
        s, workers=0, expect_workers=len(topo["workers"]), run_id=topo["run"], mode=topo["mode"],
        connect=endpoints, listen=(f"tcp/{topo['driver']}:0",) if peer else (),
    )  # fmt: skip
    workers = [Worker(**w) for w in topo["workers"]]
    return _drive(s, options, {"routers": routers, "router": endpoints[0]}, save, False,
                  lab=lab, workers=workers)  # fmt: skip


def run_scenario(s: Scenario, save: Path | None = None, web: bool = False) -> dict[str, Any]:
    """Run one scenario: `{"name", "file", "passed", "expectations": [{"name", "budget",
    "measured", "passed"}], "summary", "error", "faults"}`."""
    if s.topology.hosts:
        return _on_lab(s, save)
    schema = _schema(s)
    with _secured(s, schema) as env:
        return _drive(s, _options(s, **env.get("options", {})), env, save, web)
