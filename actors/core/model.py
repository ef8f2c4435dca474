"""A cost model of a run: from the schema's groups and links under a placement, and a
calibrated profile of this machine (`zendyn calibrate`), the throughput, the single-tick
latency, the critical path and the bottleneck. docs/model.md gives the equations.

Every process's CPU per batch is the sum of its parts (each firing call, each message
sent or received, a fixed part per batch); a batch's latency comes from simulating one
batch through the workers, each firing what its arrived inputs allow, one thing at a
time, with a hop latency per message. With W batches in flight, a process's CPU is its
kernels scaled by `kernel_load` at its batch and its loaded overheads (per batch, message and byte,
measured that way), and the period per batch is the largest of: a process's CPU, all
processes' CPU over the cores, and the latency / W.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
from zendyn.schema import InputError, Plan, Schema
from zendyn.schema.compute.plan import Group
from zendyn.schema.compute.stored import cache_dir

from .hosting import SINK, SOURCE, Hosting, Segment, host, without_loads
from .placement import Placement, place
from .state import Advance, Channel, WorkerState

__all__ = [
    "LARGE_BYTES",
    "Costs",
    "Overheads",
    "Prediction",
    "Profile",
    "RunConfig",
    "RunPolicy",
    "Traffic",
    "batch_costs",
    "choose",
    "default_profile_path",
    "frame_bytes",
    "input_bytes",
    "kernel_seconds",
    "load_profile",
    "predict",
    "prediction",
    "reference_seconds_per_tick",
    "worker_ids",
]  # fmt: skip

HEADER_BYTES = 40  # about a data frame's header (zendyn.actors.data.wire: 22 + shape + run id)
# a message's bytes beyond this cost a loaded process more (`Overheads.large_byte_s`): here
# frames of a few MiB cost about 0.5 ns a byte, those of tens of MiB twice that
LARGE_BYTES = 4 << 20
SHIPPED = Path(__file__).with_name("profile.json")  # measured on this project's machine


def default_profile_path() -> Path:
    """Where `zendyn calibrate` writes and the model reads: the user cache directory."""
    return cache_dir() / "profile.json"


_FELL_BACK: set[Path] = set()  # missing calibrations already told of, once per process


def load_profile(path: Path | None, say: Callable[[str], None] | None = print) -> Profile:
    """The profile at `path`, else the user's calibrated one, else the shipped default
    (saying so, once per process: its figures are another machine's)."""
    chosen = path or default_profile_path()
    if path is None and not chosen.is_file():
        if say is not None and chosen not in _FELL_BACK:
            _FELL_BACK.add(chosen)
            say(f"zendyn: no calibration at {chosen}: using the shipped profile ({SHIPPED.name});"
                " `zendyn calibrate` measures this machine")  # fmt: skip
        chosen = SHIPPED
    try:
        return msgspec.json.decode(chosen.read_bytes(), type=Profile)
    except (OSError, msgspec.ValidationError, msgspec.DecodeError) as exc:
        msg = f"profile {chosen}: {exc}"
        raise InputError(msg) from None


class KernelCost(msgspec.Struct, frozen=True):
    """One kind's kernel: seconds per group call, and per node and tick."""

    call_s: float
    node_tick_s: float

    def seconds(self, nodes: int, batch: int) -> float:
        """One call of a group of `nodes` nodes on `batch` ticks."""
        return self.call_s + self.node_tick_s * nodes * batch


def _at_batch(table: Mapping[int, float], batch: int) -> float:
    """A per-batch figure at `batch`: linear in log(batch) between the batches of `table`,
    the nearest one's beyond them (1 for an empty table)."""
    at = sorted(table)
    if not at:
        return 1.0
    x = math.log(min(max(batch, at[0]), at[-1]))
    return float(np.interp(x, [math.log(b) for b in at], [table[b] for b in at]))


@dataclass
class Traffic:
    """A process's messages in one batch: received and sent, their bytes each way, and
    their bytes beyond `LARGE_BYTES` of each message."""

    received: int = 0
    sent: int = 0
    received_bytes: int = 0
    sent_bytes: int = 0
    large: int = 0

    @property
    def bytes(self) -> int:
        return self.received_bytes + self.sent_bytes

    def add(self, size: int, received: bool) -> None:
        if received:
            self.received, self.received_bytes = self.received + 1, self.received_bytes + size
        else:
            self.sent, self.sent_bytes = self.sent + 1, self.sent_bytes + size
        self.large += max(0, size - LARGE_BYTES)


class Overheads(msgspec.Struct, frozen=True):
    """A process's CPU besides its kernels with batches in flight (every process busy at
    once, sharing cores and caches, not woken for each message): per batch, per message
    received and sent, per byte of them, and per byte of a message beyond `LARGE_BYTES`."""

    batch_s: float
    recv_s: float
    send_s: float
    byte_s: float
    large_byte_s: float = 0.0

    def seconds(self, t: Traffic) -> float:
        """One batch of a process with traffic `t`."""
        return (self.batch_s + self.recv_s * t.received + self.send_s * t.sent
                + self.byte_s * t.bytes + self.large_byte_s * t.large)  # fmt: skip


class Profile(msgspec.Struct, frozen=True, kw_only=True):
    """What `zendyn calibrate` measured on the machines at hand (docs/model.md)."""

    version: int = 1
    measured: str = ""  # when, on what
    cores: int = 2  # CPUs the processes share
    kernels: dict[str, KernelCost] = msgspec.field(default_factory=dict)
    kernel_default: KernelCost = KernelCost(5e-6, 1e-8)  # a kind not measured
    # at the batches calibrated, the whole schema's kernels measured over the fits' (which
    # are linear in node-ticks, and a batch's buffer in or out of the caches bends that)
    kernel_scale: dict[int, float] = msgspec.field(default_factory=dict)
    fire_s: float = 5e-6  # a worker's own cost per firing call (besides the kernels)
    batch_s: float = 20e-6  # a worker's fixed cost per batch
    send_s: float = 20e-6  # CPU per message sent (pack, encode, put)
    recv_s: float = 30e-6  # CPU per message received (decode, queue, unpack)
    byte_s: float = 1e-9  # CPU per byte sent or received
    hop_s: float = 150e-6  # latency of a message from put to the receiver's handling
    hop_byte_s: float = 1e-9  # latency per byte
    # the same between processes of two hosts (`zendyn calibrate --hosts`; unset: as within
    # one host)
    host_hop_s: float | None = None
    host_hop_byte_s: float | None = None
    driver_batch_s: float = 60e-6  # the driver's fixed CPU per batch
    driver_msg_s: float = 25e-6  # the driver's CPU per source or sink message
    # on a batch's path, a worker's main thread per message (Zenoh's threads do the rest,
    # inside the hop): receive (unpack) and send (pack, encode, put), fixed and per byte
    recv_path_s: float = 10e-6
    recv_path_byte_s: float = 0.0
    send_path_s: float = 10e-6
    send_path_byte_s: float = 0.0
    # with batches in flight: the kernels' CPU over one batch alone's (one factor, or one
    # per batch calibrated, as `kernel_scale`), and the rest of a worker's and the driver's
    kernel_load: float | dict[int, float] = 1.0
    # the same for a worker that hosts the whole schema (a lane of one worker, `replicas`):
    # one call a batch, none of a pipeline's copies in and out of its chunks, so at 4096
    # 1.5-1.75 where a pipeline's worker measured 2.6-3.1 (empty: `kernel_load`)
    kernel_load_whole: dict[int, float] = msgspec.field(default_factory=dict)
    loaded_worker: Overheads = Overheads(150e-6, 80e-6, 0.0, 1e-9)
    loaded_driver: Overheads = Overheads(100e-6, 40e-6, 40e-6, 1e-9)

    def kernel_scale_at(self, batch: int) -> float:
        return _at_batch(self.kernel_scale, batch)

    def kernel_load_at(self, batch: int, whole: bool = False) -> float:
        """`kernel_load` at `batch`; `whole`: of a worker that hosts the whole schema."""
        if whole and self.kernel_load_whole:
            return _at_batch(self.kernel_load_whole, batch)
        load = self.kernel_load
        return load if isinstance(load, float | int) else _at_batch(load, batch)

    def hop(self, size: int, across: bool) -> float:
        """A message's latency: `size` bytes, `across` two hosts or within one."""
        if across and self.host_hop_s is not None:
            return self.host_hop_s + (self.host_hop_byte_s or 0.0) * size
        return self.hop_s + self.hop_byte_s * size


@dataclass(frozen=True)
class RunConfig:
    """What a user chooses for a run: placement, local workers, batch, window."""

    placement: str
    workers: int
    batch: int
    window: int

    def to_json(self) -> dict[str, object]:
        return {"placement": self.placement, "workers": self.workers, "batch": self.batch,
                "window": self.window}  # fmt: skip


@dataclass(frozen=True)
class Costs:
    """One batch under a placement: CPU seconds per process, and the latency."""

    cpu: dict[str, float]  # worker id, or "driver": everything but the kernels
    kernel: dict[str, float]  # worker id: its kernels
    latency_s: float
    critical_path: list[str]  # what the last result waited for, first to last
    calls: dict[str, int] = field(default_factory=dict)  # worker id: its firing calls
    traffic: dict[str, Traffic] = field(default_factory=dict)  # process: its messages
    batch: int = 1  # ticks
    whole: bool = False  # one worker hosts the whole schema (`Profile.kernel_load_whole`)

    def load(self, profile: Profile, loaded: bool) -> dict[str, float]:
        """CPU per process; `loaded`: with batches in flight (the profile's `loaded_*`)."""
        if not loaded:
            return {w: c + self.kernel.get(w, 0.0) for w, c in self.cpu.items()}
        out = {}
        for w in self.cpu:
            t = self.traffic.get(w, Traffic())
            if w == "driver":
                out[w] = profile.loaded_driver.seconds(t)
            else:
                out[w] = profile.loaded_worker.seconds(t)
                load = profile.kernel_load_at(self.batch, self.whole)
                out[w] += load * self.kernel.get(w, 0.0)
        return out


@dataclass(frozen=True)
class Prediction:
    ticks_per_s: float
    latency_ms: float  # single-tick latency at this batch (one batch, alone)
    bottleneck: str
    critical_path: list[str]
    cpu_ms: dict[str, float]  # per batch, per process (lanes: averaged over the lanes)

    def to_json(self) -> dict[str, object]:
        return {
            "ticks_per_s": self.ticks_per_s, "latency_ms": self.latency_ms,
            "bottleneck": self.bottleneck, "critical_path": self.critical_path,
            "cpu_ms_per_batch": self.cpu_ms,
        }  # fmt: skip


def _groups_seconds(profile: Profile, groups: Sequence[Group], batch: int) -> float:
    """The kernels of `groups` on `batch` ticks: each kind's fit, times the profile's
    `kernel_scale` at `batch`."""
    fits = (profile.kernels.get(g.kind.name, profile.kernel_default) for g in groups)
    return profile.kernel_scale_at(batch) * sum(
        f.seconds(len(g.ids), batch) for f, g in zip(fits, groups, strict=True)
    )


def kernel_seconds(plan: Plan, batch: int, profile: Profile) -> tuple[float, int]:
    """A plan's per-tick groups on `batch` ticks: their kernels' seconds, and how many."""
    groups = [g for g in plan.groups if not g.kind.constant]
    return _groups_seconds(profile, groups, batch), len(groups)


def reference_seconds_per_tick(schema: Schema, batch: int, profile: Profile) -> float:
    """One process evaluating the whole schema (the reference evaluator), per tick."""
    return kernel_seconds(Plan(schema), batch, profile)[0] / batch


def frame_bytes(segments: Iterable[Segment], batch: int) -> int:
    """About the size of a data frame carrying `segments` for `batch` ticks."""
    return HEADER_BYTES + 8 * batch * sum(s.width for s in segments)


def input_bytes(h: Hosting, batch: int) -> dict[Channel, int]:
    """Per input channel of `h`, the size of its frame of `batch` ticks: the driver's source
    link without the loads, which it leaves off when they are zero (every built-in
    trajectory, the calibration's runs)."""
    return {
        c: frame_bytes(without_loads(segs) if c == Channel(SOURCE) else segs, batch)
        for c, segs in h.inputs.items()
    }


def batch_costs(
    schema: Schema, lane: Placement, batch: int, profile: Profile,
    hosts: Mapping[str, str] | None = None,
) -> Costs:  # fmt: skip
    """Simulate one batch through the workers of `lane` (a placement without lanes): each
    worker handles its arrivals in time order, one at a time, and does what its own state
    machine (`WorkerState`, the runtime's) says they allow: fire groups, send links.
    `hosts`: each process's host ("driver" too); a message between two hosts takes the
    profile's hop between hosts (none given: all on one host)."""
    p = profile
    where = hosts or {}
    hostings = {w: host(schema, lane, w, "link") for w in lane.workers}
    states = {w: WorkerState(h.wiring) for w, h in hostings.items()}
    cpu = {w: p.batch_s for w in lane.workers} | {"driver": p.driver_batch_s}
    free = dict.fromkeys(cpu, 0.0)
    kernels = dict.fromkeys(lane.workers, 0.0)
    calls: dict[str, int] = {}
    traffic = {w: Traffic() for w in cpu}
    events: list[tuple[float, int, str, Channel, int, str]] = []  # t, seq, to, channel, bytes, why
    seq = 0

    def post(at: float, src: str, dst: str, channel: Channel, size: int, why: str) -> None:
        nonlocal seq
        seq += 1
        receiver = "driver" if dst == SINK else dst
        traffic[src].add(size, received=False)
        traffic[receiver].add(size, received=True)
        across = where.get(src, "") != where.get(receiver, "")
        heapq.heappush(events, (at + p.hop(size, across), seq, dst, channel, size, why))

    t = 0.0
    for w, h in hostings.items():  # the driver's source links, one after the other
        if Channel(SOURCE) in h.inputs:
            size = input_bytes(h, batch)[Channel(SOURCE)]
            t += p.driver_msg_s + p.byte_s * size
            post(t, "driver", w, Channel(SOURCE), size, f"{SOURCE}->{w}")
    cpu["driver"] += t
    done, path = 0.0, []
    why_of: dict[str, list[str]] = {}
    while events:
        at, _, w, channel, size, why = heapq.heappop(events)
        if w == SINK:
            free["driver"] = max(free["driver"], at) + p.driver_msg_s + p.byte_s * size
            cpu["driver"] += p.driver_msg_s + p.byte_s * size
            if free["driver"] >= done:
                done, path = free["driver"], [*why_of.get(why, []), why]
            continue
        h = hostings[w]
        now = max(free[w], at) + p.recv_path_s + p.recv_path_byte_s * size
        cpu[w] += p.recv_s + p.byte_s * size
        trail = [*why_of.get(why, []), why]
        step = states[w].arrived(0, channel, 0.0)
        assert isinstance(step, Advance)  # each channel arrives once in a prediction
        if step.fires:  # the ready groups, in one call (as a worker fires)
            kernel = _groups_seconds(p, [h.plan.groups[g] for g in step.fires], batch)
            now += p.fire_s + kernel
            cpu[w] += p.fire_s
            kernels[w] += kernel
            calls[w] = calls.get(w, 0) + 1
        for dst in step.sends:
            size_out = frame_bytes(h.outputs[dst], batch)
            now += p.send_path_s + p.send_path_byte_s * size_out
            cpu[w] += p.send_s + p.byte_s * size_out
            label = f"{w}->{dst.receiver}"
            why_of[label] = trail
            post(now, w, dst.receiver, Channel(w, dst.depth), size_out, label)
        free[w] = now
    return Costs(cpu, kernels, done, path, calls, traffic, batch, len(lane.workers) == 1)


def predict(
    schema: Schema, placement: Placement, batch: int, window: int, profile: Profile,
    hosts: Mapping[str, str] | None = None,
) -> Prediction:  # fmt: skip
    """Throughput and latency of a run of `schema` under `placement` at `batch` and
    `window`, from `profile`; `hosts` as for `batch_costs`."""
    lanes: Sequence[Placement] = placement.lanes or (placement,)
    runs = [batch_costs(schema, lane, batch, profile, hosts) for lane in lanes]
    busy = min(len(lanes), window)  # the driver sends a batch to the least busy lane
    share = 1.0 / busy  # so each of `busy` lanes computes every busy-th batch
    loads = [r.load(profile, loaded=window > 1) for r in runs[:busy]]
    cpu = {"driver": sum(c["driver"] for c in loads) * share}
    for c in loads:
        cpu |= {w: v * share for w, v in c.items() if w != "driver"}
    latency = max(r.latency_s for r in runs[:busy])
    bounds = {f"cpu of {w}": c for w, c in cpu.items()}
    bounds[f"{len(cpu)} processes on {profile.cores} cores"] = sum(cpu.values()) / profile.cores
    bounds[f"latency, window {window}"] = latency / window  # W batches in flight in all
    bottleneck = max(bounds, key=bounds.__getitem__)
    worst = max(runs[:busy], key=lambda r: r.latency_s)
    return Prediction(
        batch / bounds[bottleneck], latency * 1e3, bottleneck, worst.critical_path,
        {k: v * 1e3 for k, v in cpu.items()},
    )  # fmt: skip


def worker_ids(count: int) -> list[str]:
    """The ids a run gives its `count` local workers."""
    return [f"w{i}" for i in range(count)]


def prediction(schema: Schema, config: RunConfig, profile: Profile) -> dict[str, Any]:
    """The model's `prediction` of one run configuration, with the configuration (and for
    `auto`, the `policy` it chooses)."""
    workers, policy = worker_ids(config.workers), config.placement
    if policy == "auto":
        policy, p = choose(schema, workers, config.batch, config.window, profile)
    else:
        p = predict(schema, place(schema, workers, policy), config.batch, config.window, profile)
    return {**p.to_json(), **config.to_json(), "policy": policy}


def candidates(workers: int) -> list[str]:
    """The placements `auto` chooses from on `workers` workers."""
    lanes = [f"lanes:{k}" for k in range(2, workers)]
    return ["balanced", "level", "replicas", *lanes] if workers > 1 else ["balanced"]


def choose(
    schema: Schema, workers: Sequence[str], batch: int, window: int, profile: Profile,
    hosts: Mapping[str, str] | None = None,
) -> tuple[str, Prediction]:  # fmt: skip
    """`--placement auto`: the candidate the model predicts best on these workers (on
    `hosts`, as for `batch_costs`): the lowest latency at window 1, else the highest
    throughput (ties: the first)."""
    scored = [
        (policy, predict(schema, place(schema, workers, policy), batch, window, profile, hosts))
        for policy in candidates(len(workers))
    ]
    if window == 1:
        return min(scored, key=lambda c: c[1].latency_ms)
    return max(scored, key=lambda c: c[1].ticks_per_s)


@dataclass
class RunPolicy:
    """A run's placement policy over the live workers: a named one, or `auto`, the model's
    choice over them and their hosts (the profile loaded when first needed; `chosen` says
    what it chose, on which prediction)."""

    schema: Schema
    name: str
    batch: int
    window: int
    driver_host: str
    profile_path: Path | None = None
    say: Callable[[str], None] | None = print
    profile: Profile | None = None
    chosen: dict[str, Any] | None = None

    def __call__(self, workers: list[str], version: int, hosts: dict[str, str]) -> Placement:
        policy = self.name
        if policy == "auto":
            if self.profile is None:
                self.profile = load_profile(self.profile_path, say=self.say)
            on = {**hosts, "driver": self.driver_host}
            policy, predicted = choose(
                self.schema, workers, self.batch, self.window, self.profile, on
            )
            self.chosen = {"policy": policy, "prediction": predicted.to_json()}
        return place(self.schema, workers, policy, version, hosts)
