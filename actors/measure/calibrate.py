"""`zendyn calibrate`: measure this machine's costs for the model (zendyn.actors.core.model).

1. Kernels, in this process: the robot's whole schema fired at batches 1, 16, 256 and 4096
   in one compiled call, as workers fire the groups an arrival makes ready (a batch longer
   than the plan's chunk on one chunk, times the chunks), each group's share of the call
   from the kernels' cycle counter; per kind, a least-squares fit of seconds per call and
   per node and tick.
2. The runtime, one batch alone: five short runs at window 1 (1 and N local workers,
   batches 1 to 4096). Each worker's main-thread time per message (its `busy_s`: receive,
   pack, put) is fitted per message and byte, its firings beyond their kernels give
   `fire_s`, and the rest of its CPU (`cpu_s` before and after: Zenoh's threads, the loop)
   is fitted per batch, message and byte; the driver's CPU per batch and per message.
3. With batches in flight: twelve runs at window 8 (`zendyn run`'s and `zendyn bench`'s),
   `balanced`, `level` and `replicas` on N workers at batches 1 to 4096 (the pipelines'
   links of a few MiB and of tens of MiB, and none); each worker's kernel CPU
   per batch it computed over its modelled kernels, per batch size (`kernel_load`; apart,
   `kernel_load_whole`, for the workers of `replicas`, which host the whole schema), the
   rest fitted per batch, message received and sent and byte (`loaded_worker`), the
   driver's the same way (`loaded_driver`).
4. Hops: the latency a message adds, fixed and per byte, is what makes the model's
   single-tick latency of the one-worker runs at window 1 (two hops: sources in, results
   out) what they measured. (A link's send time against its arrival at the next worker
   counts the receiver's wait for the GIL when it is busy, which the model counts apart.)
5. With `--hosts FILE` (an inventory), the hop between hosts the same way: one-worker runs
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
from zendyn.schema.compute.plan import Values
from zendyn.schema.compute.reference import chunk_ticks

from ..core.hosting import SINK, host
from ..core.model import (
    Costs,
    KernelCost,
    Overheads,
    Profile,
    batch_costs,
    frame_bytes,
    input_bytes,
    kernel_seconds,
)
from ..core.placement import Placement
from ..core.state import Dest
from ..data.trajectory import make_trajectory
from ..shells.run import Run, RunOptions
from .report import percentiles

__all__ = ["HOST_BATCHES", "End", "Remote", "calibrate", "host_hops", "remote_ends"]

BATCHES = (1, 16, 256, 4096)  # the kernels', as `zendyn bench` measures them
HOST_BATCHES = (1, 256)  # of the one-worker runs that measure the hop between hosts
COLD_BYTES = 128 << 20  # more than this machine's caches hold (the kernels' buffers in turn)
LOADED_WINDOW = 8  # `zendyn run`'s default, and `zendyn bench`'s
LEAST_BATCHES = 40  # a measured run's batches at least
MOST_BATCHES_PER_S = 20_000  # more than any run here streams: a trajectory it never ends
# (workers, batch, window, placement): one worker and N, batches 1, 256 and 4096, alone; N
# with batches in flight, node and data parallelism, at every batch `zendyn bench` measures
RUNS = (
    (1, 1, 1, "balanced"), (1, 256, 1, "balanced"), (1, 4096, 1, "balanced"),
    (3, 1, 1, "balanced"), (3, 256, 1, "balanced"),
    *((3, b, LOADED_WINDOW, p) for p in ("balanced", "level", "replicas") for b in BATCHES),
)  # fmt: skip


def _group_seconds(plan: Plan, buffers: Sequence[Values], repeat: int) -> dict[int, float]:
    """Each per-tick group's seconds (median of `repeat`, the buffers in turn): the compiled
    ones in one call, split by the kernels' cycle counter (timed alone where the CPU has
    none), the others alone."""
    compiled = [i for i, g in enumerate(plan.groups) if not g.kind.constant and g.kind.lower]
    shares: list[np.ndarray] = []
    for at in range(repeat):
        t0 = time.perf_counter()
        cycles = np.diff(plan.run_groups(buffers[at % len(buffers)], compiled))
        wall = time.perf_counter() - t0
        if cycles.sum() <= 0:
            break
        shares.append(wall * cycles / cycles.sum())
    out = dict(zip(compiled, np.median(shares, axis=0).tolist(), strict=True)) if shares else {}
    for i, group in enumerate(plan.groups):
        if not group.kind.constant and i not in out:
            times = []
            for at in range(repeat):
                t0 = time.perf_counter()
                group.run(buffers[at % len(buffers)])
                times.append(time.perf_counter() - t0)
            out[i] = float(np.median(times))
    return out


def _kernels(schema: Schema, repeat: int = 20) -> tuple[dict[str, KernelCost], dict[int, float]]:
    """Per kind, seconds per call and per node-tick, from the groups fired as workers fire
    them (`_group_seconds`), fitted on the relative error; and per batch, the whole
    schema's measured seconds over the fits' (`Profile.kernel_scale`)."""
    plan = Plan(schema)
    constants = plan.constants()
    rng = np.random.default_rng(0)
    chunk = chunk_ticks(plan)
    points: dict[str, list[tuple[int, float]]] = {}  # kind -> (node-ticks, seconds)
    totals: dict[int, float] = {}  # batch -> seconds of all groups
    for batch in BATCHES:
        # a batch longer than the plan's chunk fires chunk by chunk in a buffer that stays
        # in cache (as workers and the reference do): timed on one chunk, times the chunks;
        # a shorter one in its own buffer, cold when it fires: timed on buffers in turn that
        # the caches cannot hold together
        ticks = batch if chunk is None else min(batch, chunk)
        size = plan.height * ticks * 8
        count = 1 if ticks < batch else int(np.clip(COLD_BYTES // size, 1, 64))
        buffers = [plan.fill(plan.allocate(ticks), constants) for _ in range(count)]
        for values in buffers:
            for kind in ("q", "dq", "ddq", "fext"):
                if kind in values:
                    values[kind][...] = rng.uniform(-1, 1, values[kind].shape)
            plan.run(values)
        for i, seconds in _group_seconds(plan, buffers, max(repeat, count)).items():
            group, whole = plan.groups[i], seconds * batch / ticks
            points.setdefault(group.kind.name, []).append((len(group.ids) * batch, whole))
            totals[batch] = totals.get(batch, 0.0) + whole
    out = {}
    for kind, pts in points.items():
        x, y = [[1.0, float(n)] for n, _ in pts], [t for _, t in pts]
        call, per = _relative(x, y)  # batches 1 to 4096: on the relative error
        if per <= 0:  # noise hid the growth with work: at most the cheapest point's rate
            per = min(t / n for n, t in pts)
        out[kind] = KernelCost(call, per)
    fitted = Profile(kernels=out)
    return out, {b: t / kernel_seconds(plan, b, fitted)[0] for b, t in totals.items()}


def _nonnegative(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Least squares with every coefficient >= 0 (drop the negative ones and fit again)."""
    keep = np.ones(x.shape[1], bool)
    while True:
        coef = np.zeros(x.shape[1])
        coef[keep] = np.linalg.lstsq(x[:, keep], y, rcond=None)[0]
        if (coef >= 0).all():
            return coef
        keep &= coef > 0


def _features(schema: Schema, run: Run, measured: Profile, batch: int) -> dict[str, Any]:
    """Per worker its parts per batch in the model's simulation of one (kernel seconds,
    firings, messages sent and received, bytes out and in), and the driver's messages and
    bytes; `measured`: the kernels'."""
    assert run.placement is not None
    costs = batch_costs(schema, run.placement, batch, measured)
    workers: dict[str, list[float]] = {}
    for w in run.placement.workers:
        t = costs.traffic[w]
        workers[w] = [costs.kernel[w], costs.calls.get(w, 1), t.sent, t.received,
                      t.sent_bytes, t.received_bytes]  # fmt: skip
    driver = costs.traffic["driver"]
    return {"workers": workers, "driver": [driver.received + driver.sent, driver.bytes]}


def _measured_run(
    schema: Schema, options: RunOptions, seconds: float
) -> tuple[Run, float, list[dict[str, Any]], list[dict[str, Any]], int]:
    """A run that streams for `seconds` (and LEAST_BATCHES at least: a link's first frames
    wait for Zenoh's buffers): (the run, the driver's CPU seconds while streaming, the
    workers' stats before and after, batches). Bounded by time, not by a count guessed from
    the batch size: a guess that fitted slower kernels made the runs 0.3 s long, and those
    of batch 4096 (40 batches) were slowed by their start by a quarter."""
    batch = options.batch
    ticks = batch * max(LEAST_BATCHES, int(seconds * MOST_BATCHES_PER_S))  # a lazy trajectory
    traj = make_trajectory(schema.robot, "sinusoid", ticks)
    batches = 0
    with Run(schema, options) as run:
        before = run.collect_stats()
        cpu0, t0 = time.process_time(), time.perf_counter()

        def enough() -> bool:
            return batches >= LEAST_BATCHES and time.perf_counter() - t0 >= seconds

        for _ in run.stream(traj, stop=enough):
            batches += 1
        driver = time.process_time() - cpu0
        after = run.collect_stats()
    return run, driver, before, after, batches


def _busy(after: dict[str, Any], before: dict[str, Any], batches: int) -> dict[str, float]:
    """A worker's main-thread seconds per batch, by phase, while streaming."""
    return {k: (v - before["busy_s"].get(k, 0.0)) / batches for k, v in after["busy_s"].items()}


def calibrate(
    schema: Schema, workers: int = 3, seconds: float = 1.5, say: Callable[[str], None] = print
) -> Profile:
    """Measure `schema`'s kernels and the runtime on this machine (see the module doc)."""
    started = time.monotonic()
    say("calibrating kernels ...")
    kernels, scale = _kernels(schema)
    measured = Profile(kernels=kernels, kernel_default=KernelCost(0.0, 0.0), kernel_scale=scale)
    fire: list[float] = []  # main-thread seconds of firings beyond their kernels, per firing
    path: dict[str, tuple[list[list[float]], list[float]]] = {"recv": ([], []), "send": ([], [])}
    rest: tuple[list[list[float]], list[float]] = ([], [])  # CPU beyond the main thread's
    driver: tuple[list[list[float]], list[float]] = ([], [])
    ends: list[End] = []  # one worker at window 1
    loaded: list[Loaded] = []  # window > 1
    for count, batch, window, placement in RUNS:
        count = workers if count > 1 else 1
        say(f"calibrating the runtime: {count} worker(s), batch {batch}, window {window},"
            f" {placement} ...")  # fmt: skip
        options = RunOptions(workers=count, batch=batch, window=window, placement=placement)
        run, driver_cpu, before, after, batches = _measured_run(schema, options, seconds)
        if window > 1:
            loaded.append(Loaded(run, batch, driver_cpu / batches, before, after))
            continue
        f = _features(schema, run, measured, batch)
        earlier = {s["id"]: s for s in before}
        for s in after:
            kernel, fires, sends, recvs, out_bytes, in_bytes = f["workers"][s["id"]]
            cpu = (s["cpu_s"] - earlier[s["id"]]["cpu_s"]) / batches
            busy = _busy(s, earlier[s["id"]], batches)
            fired = sum(v for k, v in busy.items() if k.startswith("fire:"))
            fire.append(max(0.0, (fired - kernel) / max(fires, 1)))
            path["recv"][0].append([recvs, in_bytes])
            path["recv"][1].append(busy.get("receive", 0.0))
            path["send"][0].append([sends, out_bytes])
            path["send"][1].append(busy.get("pack", 0.0) + busy.get("put", 0.0))
            rest[0].append([1.0, sends + recvs, out_bytes + in_bytes])
            rest[1].append(max(0.0, cpu - sum(busy.values())))
        driver[0].append([1.0, *f["driver"]])
        driver[1].append(driver_cpu / batches)
        if count == 1:
            ends.append(_end(run, batch))
    recv_path = _nonnegative(np.array(path["recv"][0]), np.array(path["recv"][1]))
    send_path = _nonnegative(np.array(path["send"][0]), np.array(path["send"][1]))
    batch_s, msg_s, byte_s = _nonnegative(np.array(rest[0]), np.array(rest[1]))
    d_batch, d_msg, _ = _nonnegative(np.array(driver[0]), np.array(driver[1]))  # bytes: byte_s
    profile = Profile(
        cores=os.cpu_count() or 1, kernels=kernels, kernel_scale=scale,
        fire_s=float(np.median(fire)),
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


@dataclasses.dataclass(frozen=True)
class Loaded:
    """A run with batches in flight: its batch, the driver's CPU per batch, and the workers'
    stats before and after streaming."""

    run: Run
    batch: int
    driver_s: float
    before: list[dict[str, Any]]
    after: list[dict[str, Any]]


def _loads(schema: Schema, profile: Profile, loaded: Sequence[Loaded]) -> dict[str, Any]:
    """With batches in flight: per batch, the workers' kernel CPU over their modelled
    kernels (`kernel_load`; `kernel_load_whole` of those that host the whole schema); the
    rest of a worker's CPU per batch it computed fitted per batch, message received and
    sent and byte (`loaded_worker`), and the driver's
    (`loaded_driver`), by non-negative least squares on the relative error (the runs' CPU
    per batch spans four orders of magnitude)."""
    kernels: dict[bool, dict[int, list[float]]] = {False: {}, True: {}}  # whole: batch: sums
    worker: tuple[list[list[float]], list[float]] = ([], [])
    driver: tuple[list[list[float]], list[float]] = ([], [])
    for one in loaded:
        assert one.run.placement is not None
        lanes = one.run.placement.lanes or (one.run.placement,)
        modelled = [batch_costs(schema, lane, one.batch, profile) for lane in lanes]
        earlier = {s["id"]: s for s in one.before}
        for s in one.after:
            costs = next(c for c in modelled if s["id"] in c.kernel)
            was, w = earlier[s["id"]], s["id"]
            own = s["batches"] - was["batches"]
            if own <= 0:  # a lane the driver never needed
                continue
            cpu, kernel = ((s[k] - was[k]) / own for k in ("cpu_s", "kernel_cpu_s"))
            sums = kernels[costs.whole].setdefault(one.batch, [0.0, 0.0])
            sums[0] += kernel
            sums[1] += costs.kernel[w]
            worker[0].append(_traffic(costs, w))
            worker[1].append(cpu - kernel)
        driver[0].append(_traffic(modelled[0], "driver"))
        driver[1].append(one.driver_s)
    if len(driver[1]) < 3:
        return {}
    load = {
        whole: {b: got / max(model, 1e-12) for b, (got, model) in sums.items()}
        for whole, sums in kernels.items()
    }
    return {
        "kernel_load": load[False] or load[True],
        "kernel_load_whole": load[True],
        "loaded_worker": Overheads(*_relative(*worker)),
        "loaded_driver": Overheads(*_relative(*driver)),
    }


def _traffic(costs: Costs, process: str) -> list[float]:
    """A process's features of `Overheads` in a modelled batch: 1, messages received and
    sent, bytes, large bytes."""
    t = costs.traffic[process]
    return [1.0, t.received, t.sent, t.bytes, t.large]


def _relative(x: list[list[float]], y: list[float]) -> list[float]:
    """Non-negative least squares of `y` on `x` (its first column the fixed part, all
    ones), each row weighted by 1 / y; a later column constant over the rows is left at 0
    (the fixed part has its share: the driver receives one message a batch in every run)."""
    rows, weight = np.array(x), 1.0 / np.maximum(np.array(y), 1e-9)
    varies = np.ptp(rows, axis=0) > 0
    varies[0] = True
    coef = np.zeros(rows.shape[1])
    coef[varies] = _nonnegative(rows[:, varies] * weight[:, None], np.array(y) * weight)
    return [float(c) for c in coef]
