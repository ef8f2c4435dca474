"""`zendyn calibrate`: measure this machine's costs for the model (zendyn.actors.core.model).

1. Kernels, in this process: every group of the robot's whole schema fired alone at
   batches 1, 16, 256 and 4096 (a batch longer than the plan's chunk on one chunk, times
   the chunks, as workers fire it); per kind, a least-squares fit of seconds per call and
   per node and tick.
2. The runtime: eight short runs (1 and N local workers, batches 1 to 4096). At window 1,
   each worker's main-thread time per message (its `busy_s`: receive, pack, put) is
   fitted per message and byte, its firings beyond their kernels give `fire_s`, and the
   rest of its CPU (`cpu_s` before and after: Zenoh's threads, the loop) is fitted per
   batch, message and byte; the driver's CPU per batch and per message. With batches in
   flight, the CPU all processes used against the model gives the two load factors.
3. Hops: the latency a message adds, fixed and per byte, is what makes the model's
   single-tick latency of the one-worker runs at window 1 (two hops: sources in, results
   out) what they measured. (A link's send time against its arrival at the next worker
   counts the receiver's wait for the GIL when it is busy, which the model counts apart.)
4. With `--hosts FILE` (an inventory), the hop between hosts the same way: one-worker runs
   whose worker `zendyn spawn`'s code starts on the inventory's first host.

It writes a profile (JSON, `Profile`'s fields; the user cache directory by default).
"""

from __future__ import annotations

import dataclasses
import os
import platform
import time
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager
from typing import Any

import msgspec
import numpy as np
from zendyn.schema import Plan, Schema
from zendyn.schema.compute.reference import chunk_ticks

from ..core.hosting import SINK, SOURCE, host
from ..core.model import (
    KernelCost,
    Profile,
    batch_costs,
    frame_bytes,
    input_bytes,
    kernel_seconds,
)
from ..core.placement import Placement
from ..core.state import Channel, Dest
from ..data.trajectory import make_trajectory
from ..shells.run import Run, RunOptions
from .report import percentiles

__all__ = ["HOST_BATCHES", "End", "Remote", "calibrate", "host_hops", "remote_ends"]

BATCHES = (1, 16, 256, 4096)  # the kernels', as `zendyn bench` measures them
HOST_BATCHES = (1, 256)  # of the one-worker runs that measure the hop between hosts
# (workers, batch, window): one worker and N, batches 1, 256 and 4096, alone; N with batches
# in flight
RUNS = (
    (1, 1, 1), (1, 256, 1), (1, 4096, 1), (3, 1, 1), (3, 256, 1), (3, 16, 4), (3, 256, 4),
    (3, 4096, 4),
)  # fmt: skip


def _kernels(schema: Schema, repeat: int = 20) -> dict[str, KernelCost]:
    """Per kind, seconds per call and per node-tick, from its groups fired alone."""
    plan = Plan(schema)
    constants = plan.constants()
    rng = np.random.default_rng(0)
    chunk = chunk_ticks(plan)
    points: dict[str, list[tuple[int, float]]] = {}  # kind -> (node-ticks, seconds)
    for batch in BATCHES:
        # a batch longer than the plan's chunk fires chunk by chunk in a buffer that stays
        # in cache (as workers and the reference do): timed on one chunk, times the chunks
        ticks = batch if chunk is None else min(batch, chunk)
        values = plan.fill(plan.allocate(ticks), constants)
        for kind in ("q", "dq", "ddq", "fext"):
            if kind in values:
                values[kind][...] = rng.uniform(-1, 1, values[kind].shape)
        plan.run(values)
        for group in plan.groups:
            if group.kind.constant:
                continue
            times = []
            for _ in range(repeat):
                t0 = time.perf_counter()
                group.run(values)
                times.append(time.perf_counter() - t0)
            points.setdefault(group.kind.name, []).append(
                (len(group.ids) * batch, float(np.median(times)) * batch / ticks)
            )
    out = {}
    for kind, pts in points.items():
        x = np.array([[1.0, n] for n, _ in pts])
        y = np.array([t for _, t in pts])
        call, per = _nonnegative(x, y)
        if per <= 0:  # noise hid the growth with work: at most the cheapest point's rate
            per = float(np.min(y / x[:, 1]))
        out[kind] = KernelCost(float(call), float(per))
    return out


def _nonnegative(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Least squares with every coefficient >= 0 (drop the negative ones and fit again)."""
    keep = np.ones(x.shape[1], bool)
    while True:
        coef = np.zeros(x.shape[1])
        coef[keep] = np.linalg.lstsq(x[:, keep], y, rcond=None)[0]
        if (coef >= 0).all():
            return coef
        keep &= coef > 0


def _features(
    schema: Schema, run: Run, kernels: dict[str, KernelCost], batch: int
) -> dict[str, Any]:
    """Per worker its parts per batch (kernel seconds, firings, messages sent and received,
    bytes out and in), and the driver's messages and bytes."""
    assert run.placement is not None
    measured = Profile(kernels=kernels, kernel_default=KernelCost(0.0, 0.0))
    workers: dict[str, list[float]] = {}
    driver = [0.0, 0.0]  # messages, bytes
    calls = batch_costs(schema, run.placement, batch, measured).calls  # firing calls a batch
    for w in run.placement.workers:
        h = host(schema, run.placement, w, "link")
        kernel = kernel_seconds(h.plan, batch, measured)[0]
        fires = calls.get(w, 1)
        ins = input_bytes(h, batch)
        outs = {d: frame_bytes(segs, batch) for d, segs in h.outputs.items()}
        workers[w] = [kernel, fires, len(outs), len(ins), sum(outs.values()), sum(ins.values())]
        src, sink = ins.get(Channel(SOURCE)), outs.get(Dest(SINK))
        driver[0] += (src is not None) + (sink is not None)
        driver[1] += (src or 0) + (sink or 0)
    return {"workers": workers, "driver": driver}


def _measured_run(
    schema: Schema, options: RunOptions, seconds: float
) -> tuple[Run, float, list[dict[str, Any]], list[dict[str, Any]], int]:
    """A run of about `seconds`: (the run, the driver's CPU seconds while streaming, the
    workers' stats before and after, batches)."""
    batch, window = options.batch, options.window
    rate = (500 if window == 1 else 1500) / (1 + batch / 64)  # batches per second, roughly
    ticks = batch * max(40, int(seconds * rate))
    traj = make_trajectory(schema.robot, "sinusoid", ticks)
    with Run(schema, options) as run:
        before = run.collect_stats()
        cpu0 = time.process_time()
        for _ in run.stream(traj):
            pass
        driver = time.process_time() - cpu0
        after = run.collect_stats()
    return run, driver, before, after, -(-ticks // batch)


def _busy(after: dict[str, Any], before: dict[str, Any], batches: int) -> dict[str, float]:
    """A worker's main-thread seconds per batch, by phase, while streaming."""
    return {k: (v - before["busy_s"].get(k, 0.0)) / batches for k, v in after["busy_s"].items()}


def calibrate(
    schema: Schema, workers: int = 3, seconds: float = 1.5, say: Callable[[str], None] = print
) -> Profile:
    """Measure `schema`'s kernels and the runtime on this machine (see the module doc)."""
    started = time.monotonic()
    say("calibrating kernels ...")
    kernels = _kernels(schema)
    fire: list[float] = []  # main-thread seconds of firings beyond their kernels, per firing
    path: dict[str, tuple[list[list[float]], list[float]]] = {"recv": ([], []), "send": ([], [])}
    rest: tuple[list[list[float]], list[float]] = ([], [])  # CPU beyond the main thread's
    driver: tuple[list[list[float]], list[float]] = ([], [])
    ends: list[End] = []  # one worker at window 1
    loaded: list[tuple[Run, float, int, float]] = []  # window > 1: (run, CPU, batches, batch)
    for count, batch, window in RUNS:
        count = workers if count > 1 else 1
        say(f"calibrating the runtime: {count} worker(s), batch {batch}, window {window} ...")
        run, driver_cpu, before, after, batches = _measured_run(
            schema, RunOptions(workers=count, batch=batch, window=window), seconds
        )
        f = _features(schema, run, kernels, batch)
        earlier = {s["id"]: s for s in before}
        used = driver_cpu
        for s in after:
            kernel, fires, sends, recvs, out_bytes, in_bytes = f["workers"][s["id"]]
            cpu = (s["cpu_s"] - earlier[s["id"]]["cpu_s"]) / batches
            used += cpu * batches
            if window > 1:
                continue
            busy = _busy(s, earlier[s["id"]], batches)
            fired = sum(v for k, v in busy.items() if k.startswith("fire:"))
            fire.append(max(0.0, (fired - kernel) / max(fires, 1)))
            path["recv"][0].append([recvs, in_bytes])
            path["recv"][1].append(busy.get("receive", 0.0))
            path["send"][0].append([sends, out_bytes])
            path["send"][1].append(busy.get("pack", 0.0) + busy.get("put", 0.0))
            rest[0].append([1.0, sends + recvs, out_bytes + in_bytes])
            rest[1].append(max(0.0, cpu - sum(busy.values())))
        if window == 1:
            driver[0].append([1.0, *f["driver"]])
            driver[1].append(driver_cpu / batches)
            if count == 1:
                ends.append(_end(run, batch))
        else:
            loaded.append((run, used, batches, batch))
    recv_path = _nonnegative(np.array(path["recv"][0]), np.array(path["recv"][1]))
    send_path = _nonnegative(np.array(path["send"][0]), np.array(path["send"][1]))
    batch_s, msg_s, byte_s = _nonnegative(np.array(rest[0]), np.array(rest[1]))
    d_batch, d_msg, _ = _nonnegative(np.array(driver[0]), np.array(driver[1]))  # bytes: byte_s
    profile = Profile(
        cores=os.cpu_count() or 1, kernels=kernels, fire_s=float(np.median(fire)),
        batch_s=float(batch_s), send_s=float(send_path[0] + msg_s),
        recv_s=float(recv_path[0] + msg_s),
        byte_s=float(byte_s + (recv_path[1] + send_path[1]) / 2), hop_s=0.0, hop_byte_s=0.0,
        driver_batch_s=float(d_batch), driver_msg_s=float(d_msg),
        recv_path_s=float(recv_path[0]), recv_path_byte_s=float(recv_path[1]),
        send_path_s=float(send_path[0]), send_path_byte_s=float(send_path[1]),
    )  # fmt: skip
    hop_s, hop_byte_s = _fit_hops(schema, profile, ends, across=False)
    profile = msgspec.structs.replace(profile, hop_s=hop_s, hop_byte_s=hop_byte_s)
    loads = _loads(schema, profile, loaded)
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    say(f"calibrated in {time.monotonic() - started:.1f} s")
    return msgspec.structs.replace(
        profile, **loads,
        measured=f"{when}, {platform.node()}, {os.cpu_count()} CPUs, robot {schema.robot.name}",
    )  # fmt: skip


@dataclasses.dataclass(frozen=True)
class End:
    """A one-worker run at window 1: its batch, placement and single-tick latency (p50)."""

    batch: int
    placement: Placement
    latency_s: float


def _end(run: Run, batch: int) -> End:
    assert run.placement is not None
    return End(batch, run.placement, percentiles([t for *_, t in run.latencies])["p50"] / 1e3)


def _fit_hops(
    schema: Schema, profile: Profile, ends: Sequence[End], across: bool
) -> tuple[float, float]:
    """The hop latency, fixed and per byte, that makes the model's single-tick latency of
    one-worker runs what they measured: two hops per batch (sources in, results out),
    within this host or (`across`) between the driver's host and the worker's; the
    profile's hops of that kind are taken as zero."""
    zero = (
        {"host_hop_s": 0.0, "host_hop_byte_s": 0.0} if across else {"hop_s": 0.0, "hop_byte_s": 0.0}
    )
    profile = msgspec.structs.replace(profile, **zero)
    rows, y = [], []
    for end in ends:
        batch, measured, placement = end.batch, end.latency_s, end.placement
        hosts = dict.fromkeys(placement.workers, "there") | {"driver": "here"} if across else None
        modelled = batch_costs(schema, placement, batch, profile, hosts)
        h = host(schema, placement, placement.workers[0], "link")
        size = sum(input_bytes(h, batch).values())
        size += frame_bytes(h.outputs[Dest(SINK)], batch)
        rows.append([2.0, float(size)])
        y.append(max(0.0, measured - modelled.latency_s))
    hop_s, hop_byte_s = _nonnegative(np.array(rows), np.array(y))
    return float(hop_s), float(hop_byte_s)


Remote = Callable[[RunOptions], AbstractContextManager[RunOptions]]


def remote_ends(
    schema: Schema, remote: Remote, seconds: float = 1.5, say: Callable[[str], None] = print
) -> list[End]:
    """One-worker runs at window 1 (batches 1 and 256) whose worker is on another host than
    this driver: `remote(options)` starts such a worker for a run of `options` (no local
    workers) and gives the options that reach it (run id, transport); the worker ends
    with the context."""
    ends = []
    for batch in HOST_BATCHES:
        say(f"calibrating the hop between hosts: batch {batch} ...")
        options = RunOptions(workers=0, expect_workers=1, batch=batch, window=1,
                             placement="balanced")  # fmt: skip
        with remote(options) as reaching:
            run = _measured_run(schema, reaching, seconds)[0]
        ends.append(_end(run, batch))
    return ends


def host_hops(schema: Schema, profile: Profile, ends: Sequence[End]) -> Profile:
    """`profile` with the hop between two hosts fitted to `ends`, one-worker runs whose
    worker is on another host than the driver (`remote_ends`, or the namespace hosts of
    benchmarks/bench_hosts.py)."""
    hop_s, hop_byte_s = _fit_hops(schema, profile, ends, across=True)
    return msgspec.structs.replace(profile, host_hop_s=hop_s, host_hop_byte_s=hop_byte_s)


def _loads(
    schema: Schema, profile: Profile, loaded: list[tuple[Run, float, int, float]]
) -> dict[str, float]:
    """The CPU the processes used with batches in flight (all busy at once: sharing cores
    and caches, but not waking up for every message) against the model of one batch alone,
    as a factor on the kernels and one on the rest (least squares over the loaded runs)."""
    rows, y = [], []
    for run, used, batches, batch in loaded:
        assert run.placement is not None
        modelled = batch_costs(schema, run.placement, int(batch), profile)
        rows.append([sum(modelled.kernel.values()), sum(modelled.cpu.values())])
        y.append(used / batches)
    if len(rows) < 2:
        return {}
    kernel, other = np.clip(_nonnegative(np.array(rows), np.array(y)), 0.25, 4.0)
    return {"kernel_load": float(kernel), "overhead_load": float(other)}
