"""`zendyn scenario run|check`: run scenario files (set up, fault, verdict, tear down).

A scenario without hosts runs in this process: its workers are local processes (behind a
TLS router on loopback with `security = true`). One with hosts gets a namespace lab: the
router and the workers start on their hosts, and this command runs itself again on the
lab's driver host (`--inside`, with the lab's layout in a file) to drive the run and
inject the faults there; the lab is removed afterwards, also when the scenario fails.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from zendyn.actors.commands import finish_dashboard, start_dashboard
from zendyn.actors.keys import key_chunk
from zendyn.actors.output import emit
from zendyn.actors.report import accuracy, summarize
from zendyn.actors.run import Run, RunOptions
from zendyn.actors.trajectory import Trajectory, load_trajectory, make_trajectory
from zendyn.actors.transport import free_port
from zendyn.schema import RunError, Schema, build_schema, load_robot
from zendyn.schema.commands import examples

from .faults import Injector, Worker, local_workers, popen_router
from .labrun import (
    lab_hosts,
    router_command,
    router_endpoint,
    start_router,
    start_workers,
    wait_for_router,
)
from .netns import Lab
from .scenario import Host, Scenario, ScenarioError, load_scenario
from .secure import secured_folder
from .verdict import check, table

__all__ = ["register", "run_scenario"]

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
    """With `security`: a TLS router on loopback with the run's access control, and the
    configs of every role (and `none`: no certificate); without: nothing."""
    if not s.topology.security:
        yield {}
        return
    with tempfile.TemporaryDirectory() as tmp:
        folder = secured_folder(Path(tmp), schema)
        endpoint = f"tls/127.0.0.1:{free_port()}"
        cmd = [*CLI, "router", "--config", str(folder / "router.json5"), "--listen", endpoint,
               "--acl", str(folder / "acl.json")]  # fmt: skip
        router = [popen_router(cmd)]

        def restart() -> None:
            router[-1].kill()
            router[-1].wait()
            router.append(popen_router(cmd))

        try:
            yield {
                "options": {
                    "config": folder / "driver.json5",
                    "connect": (endpoint,),
                    "worker_config": folder / "workers" / "{worker}.json5",  # one each
                },
                "sessions": {  # a rogue with worker rights is worker w0
                    r: folder / f"{r}.json5" for r in ("dashboard", "source", "none")
                }
                | {"worker": folder / "workers" / "w0.json5"},
                "router": endpoint,
                "restart": restart,
            }
        finally:
            for proc in router:
                proc.terminate()
                proc.wait(timeout=10)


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
            lab=lab, restart_router=env.get("restart"), sessions=env.get("sessions", {}),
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
    with Lab(lab_hosts(layout)) as lab, tempfile.TemporaryDirectory() as tmp:
        router = start_router(lab)
        procs = start_workers(lab, run_id, layout, router_endpoint(lab), s.topology.mode)
        topology = {
            "tag": lab.tag, "hosts": lab.hosts, "run": run_id, "mode": s.topology.mode,
            "router": router_endpoint(lab), "router_pid": router.pid,
            "router_command": router_command(lab), "driver": lab.address("driver"),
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


def _inside(s: Scenario, topology_file: Path, save: Path | None) -> dict[str, Any]:
    """The driver side of a lab scenario, on the lab's driver host."""
    topo = json.loads(topology_file.read_text())
    lab = Lab.attach(topo["tag"], topo["hosts"])
    router = {"pid": topo["router_pid"]}

    def restart() -> None:
        os.kill(router["pid"], 9)
        # its own output only: an inherited pipe of ours would keep our caller waiting
        proc = lab.popen("router", topo["router_command"], stdout=subprocess.PIPE,
                         stderr=subprocess.DEVNULL, text=True)  # fmt: skip
        wait_for_router(proc)
        router["pid"] = proc.pid

    peer = topo["mode"] == "peer"
    options = _options(
        s, workers=0, expect_workers=len(topo["workers"]), run_id=topo["run"], mode=topo["mode"],
        connect=(topo["router"],), listen=(f"tcp/{topo['driver']}:0",) if peer else (),
    )  # fmt: skip
    workers = [Worker(**w) for w in topo["workers"]]
    return _drive(s, options, {"restart": restart, "router": topo["router"]}, save, False,
                  lab=lab, workers=workers)  # fmt: skip


def run_scenario(s: Scenario, save: Path | None = None, web: bool = False) -> dict[str, Any]:
    """Run one scenario: `{"name", "file", "passed", "expectations": [{"name", "budget",
    "measured", "passed"}], "summary", "error", "faults"}`."""
    if s.topology.hosts:
        return _on_lab(s, save)
    schema = _schema(s)
    with _secured(s, schema) as env:
        return _drive(s, _options(s, **env.get("options", {})), env, save, web)


def _save_path(save: Path | None, name: str, many: bool) -> Path | None:
    if save is None or not many:
        return save
    return save.with_name(f"{save.stem}-{key_chunk(name)}{save.suffix}")


def _load_all(files: list[Path]) -> list[Scenario]:
    scenarios, problems = [], []
    for path in files:
        try:
            scenarios.append(load_scenario(path))
        except ScenarioError as exc:
            problems.append(str(exc))
    if problems:
        raise ScenarioError("\n".join(problems) if len(problems) > 1 else problems[0])
    return scenarios


def _run_command(args: argparse.Namespace) -> int:
    scenarios = _load_all(args.files)
    if args.inside:
        outcomes = [_inside(scenarios[0], args.inside, args.rerun_save)]
    else:
        outcomes = []
        for s in scenarios:
            save = _save_path(args.rerun_save, s.name, len(scenarios) > 1)
            outcomes.append(run_scenario(s, save, args.dashboard))
            if args.json != "-" and not args.inside:
                print(table(s.name, outcomes[-1]["expectations"]), flush=True)
    result = {"scenarios": outcomes}
    emit(result, args.json, None)
    return 0 if all(o["passed"] for o in outcomes) else 1


def _check_command(args: argparse.Namespace) -> int:
    for s in _load_all(args.files):
        ticks = (
            "ticks from its file" if s.trajectory.kind == "file" else f"{s.trajectory.ticks} ticks"
        )
        print(f"{s.path}: valid ({s.name}: {len(s.faults)} faults, {ticks})")
    return 0


def register(commands: argparse._SubParsersAction) -> None:
    """Add `scenario run` and `scenario check` to the CLI."""
    run_examples = (
        "zendyn scenario run tests/scenarios/ur5-kill-one-worker.toml",
        "zendyn scenario run tests/scenarios/ur5-baseline.toml --json - --rerun-save run.rrd",
    )
    check_examples = (
        "zendyn scenario check tests/scenarios/*.toml",
        "zendyn scenario check tests/scenarios/ur5-baseline.toml tests/scenarios/z1-min-jerk.toml",
    )
    p = commands.add_parser(
        "scenario", help="run or check scenario files (TOML)",
        **examples(*run_examples, check_examples[0]),
    )  # fmt: skip
    sub = p.add_subparsers(dest="scenario_command", required=True, metavar="ACTION")
    r = sub.add_parser(
        "run", help="run scenarios and check their expectations", **examples(*run_examples)
    )
    r.add_argument("files", nargs="+", type=Path, metavar="FILE")
    r.add_argument("--json", help="write the outcomes as JSON to FILE, or - for stdout")
    r.add_argument("--dashboard", action="store_true", help="serve each run's live dashboard")
    r.add_argument("--rerun-save", type=Path, metavar="FILE.rrd", help="record each run")
    r.add_argument("--inside", type=Path, help=argparse.SUPPRESS)  # the lab's driver side
    r.set_defaults(func=_run_command)
    c = sub.add_parser("check", help="validate scenario files only", **examples(*check_examples))
    c.add_argument("files", nargs="+", type=Path, metavar="FILE")
    c.set_defaults(func=_check_command)
