"""`zendyn dashboard`: subscribe to a run's telemetry and values and log them to Rerun.

A process of its own (so logging never competes with a run's driver or workers for the
GIL). It rebuilds the run's schema from the run's description, logs the graph, then the
spans, Q_D beside Pinocchio and the robot's frames as they arrive, and leaves when the
run's driver and workers are gone. Sinks: a file (`--save`), the web viewer served on
loopback by the `rerun` CLI (`--web`, `--bind` to change), or a native viewer (`--spawn`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import queue
import shutil
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import msgspec
import rerun as rr
import rerun_cli
import zenoh
from zendyn.actors.core.control import Counters, Layout, Rejections, decode_control
from zendyn.actors.core.placement import Placement
from zendyn.actors.data.description import (
    refusal,
    refused_extensions,
    schema_from_description,
)
from zendyn.actors.data.keys import RunKeys
from zendyn.actors.data.transport import free_port, zenoh_config
from zendyn.actors.data.wire import Frame, check_batch, decode
from zendyn.actors.shells.credentials import open_run_session
from zendyn.schema import MalformedPayloadError, NodeId, RunError

from .blueprint import blueprint
from .recorder import Recorder

__all__ = ["serve_dashboard"]

log = logging.getLogger("zendyn.dashboard")
# how long nothing must arrive, once the run's processes are gone, before the dashboard
# ends: a worker's last values may still be on their way when its token's end has come
QUIET_S = 1.0


def _query_json(session: zenoh.Session, key: str, timeout: float) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for reply in session.get(key, timeout=2.0):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
        time.sleep(0.2)
    msg = f"nothing answered on {key} within {timeout:.0f} s: is the run up, and --connect right?"
    raise RunError(msg)


def _control(kind: type[Counters] | type[Layout], payload: bytes) -> dict[str, Any]:
    """A counters or layout message, checked against its schema, as the recorder takes it."""
    return msgspec.structs.asdict(decode_control(kind, payload))


def _joint(keys: RunKeys, key: str, n: int) -> int:
    """The joint (or link) index of a node key `zendyn/<run>/<kind>/<k>`, 1..n."""
    try:
        (k,) = NodeId.parse("/".join(keys.parse(key).chunks)).index
    except ValueError:
        k = 0
    if not 1 <= k <= n:
        msg = f"{key} names no joint of this robot (1..{n})"
        raise MalformedPayloadError(msg)
    return k


def _grid(batch: int, driven: bool) -> Callable[[Frame], Frame]:
    """A check that a frame's ticks are one batch of the run's grid (where the run's driver
    makes the batches: with sources on their keys, an outside client chooses them)."""
    return (lambda frame: check_batch(frame, batch)) if driven else (lambda frame: frame)


class Received(NamedTuple):
    """A sample's key, payload and kind, copied in the subscriber's callback: with zenoh
    1.10 a Sample kept past its callback can find its payload overwritten once the reader
    fell behind (a paused dashboard read "bad magic" spans, 72-90 in 3,750 batches; 0-6
    copied so, see tests/test_dashboard.py)."""

    key: str
    payload: bytes
    kind: zenoh.SampleKind


def _received(put: Any, *what: Any) -> Callable[[zenoh.Sample], None]:
    """A subscriber callback that queues (*what, the sample copied, its arrival time)."""

    def on_sample(s: zenoh.Sample) -> None:
        put((*what, Received(str(s.key_expr), s.payload.to_bytes(), s.kind), time.time()))

    return on_sample


def _rerun_binary() -> str:
    """The Rerun CLI binary bundled with rerun-sdk. (The `rerun` on PATH is a Python wrapper
    that starts it as a child: ending the wrapper would leave the binary running.)"""
    bundled = Path(rerun_cli.__file__).parent / "rerun"
    exe = str(bundled) if bundled.is_file() else shutil.which("rerun")
    if exe is None:
        msg = "the rerun CLI (installed with rerun-sdk) is not found"
        raise RunError(msg)
    return exe


def _web_viewer(bind: str, port: int) -> tuple[subprocess.Popen[bytes], str]:
    """The Rerun CLI serving its web viewer on bind:port and a gRPC proxy on loopback, in a
    process group of its own (ended as a whole)."""
    grpc = free_port()
    cmd = [
        _rerun_binary(),
        "--serve-web",
        "--bind",
        bind,
        "--port",
        str(grpc),
        "--web-viewer-port",
        str(port),
    ]
    proc = subprocess.Popen(
        cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, start_new_session=True
    )
    time.sleep(1.0)
    return proc, f"rerun+http://127.0.0.1:{grpc}/proxy"


def _end_viewer(viewer: subprocess.Popen[bytes]) -> None:
    """End the viewer's process group (the one we started, nothing else), within 10 s."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(viewer.pid, signal.SIGTERM)
    try:
        viewer.wait(timeout=10)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(viewer.pid, signal.SIGKILL)
        viewer.wait()


def serve_dashboard(args: argparse.Namespace) -> int:
    # a dashboard lives long and only listens: no shared memory unless its own file says
    conf = zenoh_config(
        args.config, args.mode, args.connect, args.listen, args.cfg, shared_memory=False
    )
    keys = RunKeys(args.run)
    stop = threading.Event()
    session = open_run_session(conf, args.run, args.config is not None, bool(args.connect))
    with session, contextlib.ExitStack() as cleanup:
        info = _query_json(session, keys.description, args.timeout)
        refused = refused_extensions(info, args.allow_extension)
        if refused:
            raise RunError(refusal(args.run, refused))
        schema = schema_from_description(info)
        placement = Placement.from_json(
            json.dumps(_query_json(session, keys.placement, args.timeout))
        )
        rec = rr.RecordingStream("zendyn", recording_id=args.run)
        sinks: list[Any] = []
        if args.save:
            sinks.append(rr.FileSink(str(args.save)))
        if args.web:
            viewer, url = _web_viewer(args.bind, args.port)
            cleanup.callback(_end_viewer, viewer)  # however this ends
            sinks.append(rr.GrpcSink(url))
            print(f"web viewer: http://{args.bind}:{args.port}/?url={url}", flush=True)
        layout = blueprint(len(placement.workers))
        if args.spawn:
            rec.spawn(default_blueprint=layout)
        if sinks:
            rec.set_sinks(*sinks, default_blueprint=layout)
        urdf = None if args.no_robot or not info.get("urdf_path") else Path(info["urdf_path"])
        lanes = [lane.workers for lane in placement.lanes]
        recorder = Recorder(schema, rec, urdf=urdf, run=args.run, lanes=lanes)
        recorder.log_schema({w: [str(i) for i in placement.hosted(w)] for w in placement.workers})
        inbox: queue.SimpleQueue[tuple[Any, ...]] = queue.SimpleQueue()
        put = inbox.put
        subs = [
            session.declare_subscriber(keys.telemetry(), _received(put, "spans")),
            session.declare_subscriber(keys.telemetry("*", "counters"), _received(put, "counters")),
            session.declare_subscriber(keys.telemetry("*", "layout"), _received(put, "layout")),
            session.declare_subscriber(keys.under("QD/*"), _received(put, "QD")),
            session.liveliness().declare_subscriber(
                keys.worker(), _received(put, "worker"), history=True
            ),
            session.liveliness().declare_subscriber(
                keys.driver, _received(put, "driver"), history=True
            ),
        ]
        for kind in ("q", "dq", "ddq", "fext"):
            subs.append(
                session.declare_subscriber(keys.nodes(kind, False), _received(put, "input", kind))
            )
        if not args.no_robot:
            subs.append(session.declare_subscriber(keys.under("A/*"), _received(put, "A")))
        for reply in session.get(keys.telemetry("*", "layout"), timeout=5.0):
            if reply.ok is not None:
                with contextlib.suppress(MalformedPayloadError):
                    recorder.layout(_control(Layout, reply.ok.payload.to_bytes()))
        time.sleep(0.5)  # let the workers see these subscribers before the run streams
        # From here on SIGTERM and Ctrl-C end the loop, so the recording gets its last data;
        # before, they raise (cli.Terminated) and `cleanup` ends the viewer.
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: stop.set())
        print(f"dashboard ready for run {args.run}", flush=True)
        on_grid = _grid(int(info.get("batch", 1)), info.get("sources", "link") == "link")
        n = schema.n
        shapes = {"q": (n,), "dq": (n,), "ddq": (n,), "fext": (schema.robot.links, 6)}
        workers: set[str] = set()
        rejections = Rejections(log, f"dashboard of run {args.run}")
        driver_gone = False
        gone_at = 0.0
        last_flush = last_item = time.monotonic()
        while not stop.is_set():
            try:
                item = inbox.get(timeout=0.1)
            except queue.Empty:
                item = None
            if item is not None:
                last_item = time.monotonic()
                what = item[0]
                try:
                    if what == "spans":
                        worker = keys.parse(item[1].key).worker
                        recorder.spans(worker, decode(item[1].payload, args.run).values)
                    elif what == "counters":
                        worker = keys.parse(item[1].key).worker
                        recorder.counters_of(worker, _control(Counters, item[1].payload))
                    elif what == "layout":
                        recorder.layout(_control(Layout, item[1].payload))
                    elif what == "input":
                        frame = on_grid(decode(item[2].payload, args.run, shapes[item[1]]))
                        recorder.input_values(item[1], frame.first, frame.values, item[3])
                    elif what == "QD":
                        s = _joint(keys, item[1].key, schema.n)
                        frame = on_grid(decode(item[1].payload, args.run, ()))
                        recorder.result(s, frame.first, frame.values, item[2])
                    elif what == "A":
                        k = _joint(keys, item[1].key, schema.robot.links)
                        frame = on_grid(decode(item[1].payload, args.run, (4, 4)))
                        recorder.frame(k, frame.first, frame.values)
                    elif what == "worker":
                        worker = keys.parse(item[1].key).worker
                        up = item[1].kind == zenoh.SampleKind.PUT
                        (workers.add if up else workers.discard)(worker)
                        recorder.alive(worker, up)
                    elif what == "driver" and item[1].kind == zenoh.SampleKind.DELETE:
                        driver_gone, gone_at = True, time.monotonic()
                except MalformedPayloadError as exc:
                    key = item[2 if what == "input" else 1].key
                    rejections.count(what, key, exc)
                    continue
            if time.monotonic() - last_flush > 0.25:
                recorder.flush()
                last_flush = time.monotonic()
            now = time.monotonic()
            gone = driver_gone and (not workers or now - gone_at > 5.0)
            if gone and inbox.empty() and now - last_item > QUIET_S:
                break
        recorder.flush()
        rec.flush()
        for sub in subs:
            with contextlib.suppress(zenoh.ZError):
                sub.undeclare()
        if args.web and not stop.is_set() and args.linger:
            print("run over; serving the recording until Ctrl-C", flush=True)
            stop.wait()
    rejected = sum(rejections.by_kind.values())
    print(
        f"dashboard done: {recorder.completed_batches} batches, {rejected} malformed messages",
        flush=True,
    )
    return 0
