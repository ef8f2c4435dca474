"""The runtime's CLI commands: `zendyn run` (the main job) and `zendyn worker`."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from zendyn.actors.cli.ros2 import run_bridge
from zendyn.actors.cli.schema import add_robot_options, schema_from_args
from zendyn.actors.cli.words import examples
from zendyn.actors.core.driver_core import RECONNECT_GRACE
from zendyn.actors.core.hosting import SOURCES
from zendyn.actors.data.description import add_allow_extension
from zendyn.actors.data.output import emit
from zendyn.actors.data.trajectory import GENERATORS, Trajectory, load_trajectory, make_trajectory
from zendyn.actors.data.transport import (
    add_transport_options,
    zenoh_config,
)
from zendyn.actors.measure.report import accuracy, summarize
from zendyn.actors.ros2 import rosbag
from zendyn.actors.shells.run import Run, RunOptions
from zendyn.actors.shells.worker_process import WorkerSpec, serve_worker
from zendyn.dashboards.launch import finish_dashboard, start_dashboard
from zendyn.schema import InputError, RunError
from zendyn.schema.notice import stderr, told_if_slow

__all__ = ["finish_dashboard", "register", "start_dashboard"]

DEFAULT_TICKS = 3000  # of a built-in trajectory
DEFAULT_BATCH = 16
CHECK_NOTICE_S = 2.0  # say what the check after a run compares if it takes longer than this


def _trajectory(args: argparse.Namespace, robot: Any) -> Trajectory:
    path = Path(args.trajectory)
    if path.suffix in (".npz", ".csv"):
        return load_trajectory(path, robot, args.rate)
    if rosbag.is_bag(path):
        s = rosbag.read_joint_states(path, robot, args.topic, None if args.quiet else stderr)
        return Trajectory("bag", robot.n, len(s.stamps), s.rate_hz, links=robot.links,
                          data=(s.q, s.dq, s.ddq), stamps=s.stamps)  # fmt: skip
    ticks = DEFAULT_TICKS if args.ticks is None else args.ticks
    return make_trajectory(robot, args.trajectory, ticks, args.rate, args.seed)


def _write_results(path: Path, run: Run, trajectory: Trajectory, quiet: bool) -> None:
    """Q_D per delivered tick: .npz (tick, tau), .csv, or a rosbag2 .mcap of JointStates
    (`zendyn.actors.ros2.rosbag`), each with its input's stamp (a bag's, else tick / rate)."""
    robot = run.schema.robot
    ticks = (
        np.concatenate([np.arange(f, f + len(t)) for f, t in run.results])
        if run.results
        else np.zeros(0)
    )
    tau = (
        np.concatenate([t for _, t in run.results]) if run.results else np.zeros((0, trajectory.n))
    )
    if path.suffix == ".mcap":
        t = ticks.astype(np.int64)
        stamps = (
            trajectory.stamps[t]
            if trajectory.stamps is not None
            else t * round(1e9 / trajectory.rate_hz)
        )
        q, dq, _, _ = trajectory.slice(0, int(t.max(initial=-1)) + 1)  # up to the last delivered
        rosbag.write_efforts(path, robot, stamps, q[t], dq[t], tau, None if quiet else stderr)
    elif path.suffix == ".npz":
        np.savez(path, tick=ticks, tau=tau)
    elif path.suffix == ".csv":
        header = "tick," + ",".join(f"tau{s}" for s in range(1, trajectory.n + 1))
        np.savetxt(
            path,
            np.column_stack([ticks, tau]),
            delimiter=",",
            header=header,
            comments="",
            fmt="%.17g",
        )
    else:
        msg = f"--out {path}: expected a .npz, .csv or .mcap file"
        raise InputError(msg)


class _Progress:
    """A one-line progress bar on stderr, at most ten updates a second."""

    def __init__(self, enabled: bool) -> None:
        self.enabled, self.last, self.open = enabled, 0.0, False

    def __call__(self, done: int, total: int) -> None:
        now = time.monotonic()
        if self.enabled and (now - self.last > 0.1 or done == total):
            self.last = now
            bar = "#" * int(30 * done / total)
            sys.stderr.write(f"\r[{bar:<30}] {done}/{total} ticks")
            self.open = done < total
            if not self.open:
                sys.stderr.write("\n")
            sys.stderr.flush()

    def close(self) -> None:
        """End an unfinished bar's line, so what follows starts on its own."""
        if self.open:
            sys.stderr.write("\n")
            self.open = False


class _StopOnSignal:
    """While a run streams, the first Ctrl-C or SIGTERM stops it gently: no new batch, those
    in flight complete and are checked, the summary follows, then exit 130 or 143. A
    second one aborts at once, as before streaming (what was computed goes to --out)."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self.previous: dict[int, Any] = {}

    def __enter__(self) -> _StopOnSignal:
        self.previous = {
            sig: signal.signal(sig, self._on) for sig in (signal.SIGINT, signal.SIGTERM)
        }
        return self

    def __exit__(self, *_: object) -> None:
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)

    def _on(self, signum: int, frame: Any) -> None:
        if self.signum is not None and callable(self.previous[signum]):
            self.previous[signum](signum, frame)  # the second: raise, as the CLI does
        self.signum = signum
        print("\nzendyn: stopping after the batches in flight (again to abort)", file=sys.stderr)

    def __call__(self) -> bool:
        return self.signum is not None

    @property
    def exit_code(self) -> int:
        """0, or the shell's code for the signal that stopped the run (128 + its number)."""
        return 0 if self.signum is None else 128 + self.signum


def _chosen(summary: dict[str, Any]) -> str:
    """` -> replicas, predicted 91000 ticks/s` when the model chose the placement."""
    chosen = summary.get("placement_chosen")
    if not chosen:
        return ""
    p = chosen["prediction"]
    predicted = f"predicted {p['ticks_per_s']:.0f} ticks/s, {p['latency_ms']:.2f} ms"
    return f" -> {chosen['policy']}, {predicted}"


def _table(summary: dict[str, Any]) -> str:
    lat = summary["latency_ms"]
    lines = [
        f"zendyn run {summary['run']}: {summary['robot']},"
        f" {summary['completed']}/{summary['ticks']} ticks"
        f"{' (stopped)' if summary['stopped_early'] else ''} on {len(summary['workers'])} workers"
        f" (batch {summary['batch']}, window {summary['window']},"
        f" placement {summary['placement']}{_chosen(summary)})",
        f"  throughput   {summary['throughput_ticks_per_s']:.0f} ticks/s",
        f"  latency      p50 {lat['p50']:.2f} ms, p99 {lat['p99']:.2f} ms (source publish to sink)",
        f"  messages     {summary['messages']}, malformed payloads {summary['malformed_payloads']},"
        f" malformed control {sum(summary['malformed_control'].values())}",
        f"  accuracy     max |tau - reference| {summary['max_abs_diff_reference']:.2e},"
        f" max |tau - pinocchio| {summary['max_abs_diff_pinocchio']:.2e}",
        "  level  actors  p50 ms  p99 ms",
    ]
    lines += [
        f"  {lv['level']:>5}  {lv['actors']:>6}  {lv['p50_ms']:>6.3f}  {lv['p99_ms']:>6.3f}"
        for lv in summary["levels"]
    ]
    lines.append("  worker        pid  actors")
    lines += [f"  {w['id']:<10} {w['pid']:>6}  {w['actors']:>6}" for w in summary["workers"]]
    return "\n".join(lines)


def _options(args: argparse.Namespace) -> RunOptions:
    """The run's options; with `--sources ros2`, `--connect` is the ROS 2 graph's (cli.ros2)
    and the driver sends the topic's states to the workers as it sends a trajectory's."""
    ros2 = args.sources == "ros2"
    served = args.serve or args.serve_seconds
    sources = "link" if ros2 else args.sources or ("keys" if served else "link")
    batch = args.batch if args.batch is not None else DEFAULT_BATCH
    return RunOptions(
        workers=args.workers, batch=batch, window=args.window, placement=args.placement,
        run_id=args.run, connect=() if ros2 else tuple(args.connect), listen=tuple(args.listen),
        config=args.config,
        worker_config=args.worker_config,
        cfg=tuple(args.cfg), mode=args.mode, expect_workers=args.expect_workers,
        startup_timeout=args.startup_timeout, expire_after=args.expire_after,
        rejoin_timeout=args.rejoin_timeout, reconnect_grace=args.reconnect_grace,
        chaos=args.chaos, chaos_seed=args.seed,
        sources=sources, insecure=args.insecure, profile=args.profile,
        in_process=args.in_process, live=ros2,
    )  # fmt: skip


def _serve(run: Run, seconds: float | None) -> None:
    """`--serve`: print the run's id and endpoint, then keep it up until Ctrl-C or SIGTERM."""
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    deadline = time.monotonic() + seconds if seconds else float("inf")
    secured = "" if run.credentials is None else f" (client config: {run.credentials.config})"
    print(f"serving run {run.id} on {run.endpoint}{secured}", flush=True)
    done = run.serve(lambda: stop.is_set() or time.monotonic() > deadline)
    print(f"served {done} batches", flush=True)


def _run(args: argparse.Namespace) -> int:
    schema = schema_from_args(args)
    if args.sources == "ros2":
        return run_bridge(args, schema, _options(args))
    if args.serve or args.serve_seconds:
        with Run(schema, _options(args)) as run:
            _serve(run, args.serve_seconds)
        return 0
    if args.pinocchio_ticks is not None and args.pinocchio_ticks < 0:
        msg = f"--pinocchio-ticks must be 0 or more, got {args.pinocchio_ticks}"
        raise InputError(msg)
    trajectory = _trajectory(args, schema.robot)
    options = _options(args)
    progress = _Progress(args.progress or (sys.stderr.isatty() and not args.quiet))
    stopped = _StopOnSignal()
    dashboard = None
    try:
        with Run(schema, options) as run:
            if args.rerun_save or args.dashboard:
                dashboard = start_dashboard(
                    run, args.rerun_save, args.dashboard, args.bind, args.port, args.quiet
                )
            try:
                with stopped:
                    for _ in run.stream(trajectory, progress, stopped):
                        pass
                progress.close()  # a stopped run's bar ends short of its total
            except (RunError, KeyboardInterrupt):
                progress.close()
                if args.out:  # keep what was computed before the run failed or was stopped
                    _write_results(Path(args.out), run, trajectory, args.quiet)
                raise
            run.collect_stats()
    except BaseException:
        finish_dashboard(dashboard, timeout=0)
        raise
    finish_dashboard(dashboard, timeout=0 if stopped() else 60)  # stopped: it ends now
    # the check (compiled kernels, no GIL) and the file; a long run's check takes minutes
    with (
        told_if_slow(CHECK_NOTICE_S, _checking(run, args.pinocchio_ticks)) as step,
        ThreadPoolExecutor(1) as beside,
    ):
        checked = beside.submit(accuracy, run, trajectory, args.pinocchio_ticks)
        if args.out:
            _write_results(Path(args.out), run, trajectory, args.quiet)
        summary = summarize(run, trajectory, checked.result())
    if step.told:
        stderr(f"checked in {step.seconds:.1f} s")
    emit(summary, args.json, None if args.quiet else _table(summary))
    return stopped.exit_code


def _checking(run: Run, pinocchio_ticks: int | None) -> str:
    """What the check after a run compares: every delivered tick with the reference, the
    first `pinocchio_ticks` (default: all) with Pinocchio."""
    delivered = run.completed
    pin = delivered if pinocchio_ticks is None else min(delivered, pinocchio_ticks)
    return (f"checking the {delivered:,} ticks delivered against the reference and {pin:,} of"
            " them against Pinocchio (--pinocchio-ticks N checks fewer)")  # fmt: skip


def _worker(args: argparse.Namespace) -> int:
    conf = zenoh_config(args.config, args.mode, args.connect, args.listen, args.cfg)
    spec = WorkerSpec(
        args.run, args.id, args.host, args.startup_timeout, args.driver_grace,
        tuple(args.allow_extension),
    )  # fmt: skip
    listen_only = bool(args.listen and not args.connect)
    return serve_worker(spec, conf, args.config is not None, bool(args.connect), listen_only)


def register(commands: argparse._SubParsersAction) -> None:
    """Add `run` and `worker` to the CLI."""
    p = commands.add_parser(
        "run", help="run the schema's actors on workers (the main job)",
        **examples(
            "zendyn run",
            "zendyn run --robot panda --workers 2 --placement replicas --ticks 5000 --json -",
            "zendyn run --rerun-save run.rrd --ticks 1000",
        ),
    )  # fmt: skip
    add_robot_options(p)
    p.add_argument("--workers", type=int, default=3, help="local worker processes (default 3)")
    p.add_argument(
        "--expect-workers", type=int, help="wait for this many workers (default: --workers, or 1)"
    )
    p.add_argument(
        "--ticks", type=int, help=f"ticks of a built-in trajectory (default {DEFAULT_TICKS});"
        " with --sources ros2, stop after this many messages (default: at SIGTERM)",
    )  # fmt: skip
    p.add_argument(
        "--trajectory",
        default="sinusoid",
        help=f"{', '.join(GENERATORS)}, a .npz/.csv file or a ROS 2 bag (folder or .mcap)",
    )
    p.add_argument("--rate", type=float, default=1000.0, help="tick rate in Hz (default 1000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--batch", type=int,
        help=f"ticks per message (default {DEFAULT_BATCH}; with --sources ros2 at most this"
        " many: the messages waiting when the window has room, one while the run keeps up)",
    )  # fmt: skip
    p.add_argument("--window", type=int, default=8, help="batches in flight at most (default 8)")
    p.add_argument(
        "--placement",
        default="auto",
        help="auto (default: the cost model's choice, docs/model.md), balanced, level,"
        " replicas, lanes:K, host:FILE or a placement file (docs/runtime.md)",
    )
    p.add_argument(
        "--profile", type=Path, metavar="FILE",
        help="the calibration `auto` uses (default: `zendyn calibrate`'s, else the shipped one)",
    )  # fmt: skip
    p.add_argument("--run", help="run id (default: a fresh one)")
    p.add_argument(
        "--out", help="write Q_D per tick to a .npz or .csv file, or a ROS 2 bag (.mcap) of"
        f" JointState on {rosbag.EFFORT_TOPIC} (effort = Q_D)",
    )  # fmt: skip
    p.add_argument(
        "--pinocchio-ticks", type=int, default=None, metavar="N",
        help="check only the first N ticks against Pinocchio's rnea (default: every tick; the"
        " reference evaluator checks every tick whatever N): for bags of millions",
    )  # fmt: skip
    p.add_argument(
        "--topic", default="/joint_states",
        help="the bag's or live sensor_msgs/msg/JointState topic (default /joint_states)",
    )  # fmt: skip
    p.add_argument(
        "--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0") or 0),
        help="with --sources ros2: the ROS 2 domain id (default $ROS_DOMAIN_ID, else 0)",
    )  # fmt: skip
    p.add_argument("--json", help="write the summary as JSON to FILE, or - for stdout")
    p.add_argument("--startup-timeout", type=float, default=60.0)
    p.add_argument(
        "--expire-after", type=float, default=10.0, metavar="S",
        help="drive a batch again if it has not completed S seconds after it was sent",
    )  # fmt: skip
    p.add_argument(
        "--rejoin-timeout", type=float, default=10.0, metavar="S",
        help="with no live worker left, wait this long for one before giving up",
    )  # fmt: skip
    p.add_argument(
        "--reconnect-grace", type=float, default=RECONNECT_GRACE, metavar="S",
        help="with several --connect routers, or every worker lost at once, wait up to S "
        "for lost workers to come back through a router before moving their actors "
        f"(default {RECONNECT_GRACE}; 0: never)",
    )  # fmt: skip
    p.add_argument(
        "--chaos", type=int, default=0, metavar="N",
        help="soak test: SIGKILL a random local worker N times at random ticks (--seed), "
        "starting a replacement each time",
    )  # fmt: skip
    p.add_argument(
        "--progress", action="store_true", help="show the progress bar even without a tty"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar, no table")
    p.add_argument(
        "--serve",
        action="store_true",
        help="set the run up for outside clients that publish its inputs; no trajectory",
    )
    p.add_argument("--serve-seconds", type=float, help="with --serve: stop after this long")
    p.add_argument(
        "--sources", choices=(*SOURCES, "ros2"),
        help="how workers get the inputs: link (one message per batch from the driver; the "
        "default), keys (the public q, dq, ddq, fext keys; the default with --serve) or ros2 "
        "(a live JointState topic as rmw_zenoh carries it, --connect its router; docs/ros2.md)",
    )  # fmt: skip
    p.add_argument(
        "--rerun-save", type=Path, metavar="FILE.rrd", help="record the run's dashboard to a file"
    )
    p.add_argument(
        "--dashboard", action="store_true", help="serve the live dashboard (Rerun web viewer)"
    )
    p.add_argument("--bind", default="127.0.0.1", help="with --dashboard: the web viewer's address")
    p.add_argument("--port", type=int, default=9090, help="with --dashboard: the web viewer's port")
    p.add_argument(
        "--worker-config", type=Path, metavar="FILE",
        help="the local workers' Zenoh config (default: --config), e.g. their credentials;"
        " `{worker}` in FILE becomes each worker's id (one identity per worker)",
    )  # fmt: skip
    p.add_argument(
        "--insecure", action="store_true",
        help="no per-run credentials for a local run: any local process may join it",
    )  # fmt: skip
    p.add_argument(
        "--in-process", action="store_true",
        help="the --workers as threads of this process on its Zenoh session, their frames "
        "handed over within it: a third of the single-tick latency or less (a live topic's "
        "answer), but one GIL for all",
    )  # fmt: skip
    add_transport_options(p)
    p.set_defaults(func=_run)

    p = commands.add_parser(
        "worker", help="a worker process that hosts actors of a run",
        **examples(
            "zendyn worker --run lab-1 --connect tcp/10.77.0.1:7447 --host lab2",
            "zendyn worker --run lab-1 --host lab2 --config /etc/zendyn/worker.json5",
        ),
    )  # fmt: skip
    p.add_argument("--run", required=True, help="the run id to serve")
    p.add_argument("--id", help="worker id (default <host>-<pid>)")
    p.add_argument("--host", help="the host's name for placement by host (default: hostname)")
    add_allow_extension(p)
    p.add_argument(
        "--driver-grace", type=float, default=10.0,
        help="seconds to wait for a lost driver to come back (a router restart) before leaving",
    )  # fmt: skip
    p.add_argument(
        "--startup-timeout", type=float, default=60.0,
        help="seconds to wait for the run's description (workers started before the run)",
    )  # fmt: skip
    add_transport_options(p)
    p.set_defaults(func=_worker)
