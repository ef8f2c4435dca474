"""`zendyn run --sources ros2`: a run that answers a live ROS 2 topic (rmw_zenoh).

The run's own session keeps its credentials and its loopback listener for its workers;
a second session joins the ROS 2 graph: `--connect` names its router (rmw_zenohd listens
on tcp/localhost:7447), or `ZENOH_SESSION_CONFIG_URI` its config, as for a ROS 2 node.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
from pathlib import Path

import zenoh
from zendyn.actors.data.output import emit
from zendyn.actors.data.transport import SWITCH_INTERVAL_S, open_session, zenoh_config
from zendyn.actors.shells.ros2_live import Ros2Bridge
from zendyn.actors.shells.run import Run, RunOptions
from zendyn.schema import InputError, Schema

__all__ = ["ROS_ROUTER", "run_bridge"]

ROS_ROUTER = "tcp/127.0.0.1:7447"  # rmw_zenohd's default endpoint


def _ros_config(connect: list[str]) -> zenoh.Config:
    """A ROS 2 node's session: the config `ZENOH_SESSION_CONFIG_URI` names, else a peer
    that connects to the router (`--connect`, else rmw_zenohd's default), without shared
    memory: it may serve for days, and would map the pool of every ROS 2 publisher that
    sends it one (eclipse-zenoh/zenoh#2787)."""
    uri = os.environ.get("ZENOH_SESSION_CONFIG_URI")
    config, mode = (Path(uri), None) if uri else (None, "peer")
    return zenoh_config(config, mode, connect or [ROS_ROUTER], shared_memory=False)


def _table(summary: dict) -> str:
    lat = summary["bridge_latency_ms"]
    skipped = ", ".join(f"{k} {v}" for k, v in summary["skipped"].items()) or "none"
    return "\n".join([
        f"zendyn run {summary['run']}: {summary['robot']}, {summary['topic']} (domain"
        f" {summary['domain']}) answered {summary['answered']}/{summary['received']} messages"
        f" in {summary['seconds']:.1f} s",
        f"  skipped      {skipped}",
        f"  stopped      {summary['stopped']} (came at or after the stop, not sent)",
        f"  in bridge    p50 {lat['p50']:.2f} ms, p99 {lat['p99']:.2f} ms"
        " (message in to effort out)",
    ])  # fmt: skip


def run_bridge(args: argparse.Namespace, schema: Schema, options: RunOptions) -> int:
    """Serve the run to the topic until SIGTERM/SIGINT, or `--ticks` messages if given
    explicitly; then answer those in flight and print the summary."""
    if args.domain < 0:
        msg = f"--domain must be 0 or more, got {args.domain}"
        raise InputError(msg)
    # the topic's thread hands each message to the driver's thread, whose answer goes out
    # from there: hand the GIL over within 0.5 ms, not Python's 5 ms (as a worker does)
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    with Run(schema, options) as run, open_session(_ros_config(list(args.connect))) as ros:
        bridge = Ros2Bridge(run, ros, args.topic, args.domain, limit=args.ticks)
        started = time.monotonic()
        bridge.start()
        if not args.quiet:
            print(f"run {run.id}: answering {args.topic} (domain {args.domain}) on"
                  f" /zendyn/joint_effort", flush=True)  # fmt: skip
        try:
            bridge.serve(stop.is_set)
        finally:
            bridge.close()
        summary = {
            "run": run.id, "robot": schema.robot.name, "sources": "ros2",
            "seconds": time.monotonic() - started, **bridge.summary(),
        }  # fmt: skip
    emit(summary, args.json, None if args.quiet else _table(summary))
    unanswered = summary["received"] - sum(summary["skipped"].values()) - summary["stopped"]
    return 0 if summary["answered"] == unanswered else 1
