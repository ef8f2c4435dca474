"""The cost model (zendyn.actors.core.model): its equations on profiles whose answer is known
by hand, the calibration on this machine, and `--placement auto` in a real run."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import msgspec
import pytest
from conftest import CLI, zendyn_json
from zendyn.actors.core.hosting import host
from zendyn.actors.core.model import (
    LARGE_BYTES,
    KernelCost,
    Overheads,
    Profile,
    RunConfig,
    batch_costs,
    candidates,
    choose,
    frame_bytes,
    input_bytes,
    kernel_seconds,
    load_profile,
    predict,
    prediction,
    reference_seconds_per_tick,
    worker_ids,
)
from zendyn.actors.core.placement import place
from zendyn.actors.measure.calibrate import LEAST_BATCHES, _measured_run, _relative
from zendyn.actors.shells.run import RunOptions
from zendyn.schema import InputError, Plan, build_schema, load_robot

UR5 = build_schema(load_robot("ur5"))
KINDS = sorted({g.kind.name for g in Plan(UR5).groups if not g.kind.constant})


def only_kernels(per_node_tick: float = 1e-6, cores: int = 64) -> Profile:
    """A machine whose messages cost nothing: every node costs `per_node_tick` per tick."""
    return Profile(
        cores=cores, kernels={k: KernelCost(0.0, per_node_tick) for k in KINDS}, fire_s=0.0,
        batch_s=0.0, send_s=0.0, recv_s=0.0, byte_s=0.0, hop_s=0.0, hop_byte_s=0.0,
        driver_batch_s=0.0, driver_msg_s=0.0, recv_path_s=0.0, send_path_s=0.0,
        loaded_worker=Overheads(0, 0, 0, 0), loaded_driver=Overheads(0, 0, 0, 0),
    )  # fmt: skip


def computed_nodes(worker: str, policy: str, workers: int) -> int:
    placement = place(UR5, worker_ids(workers), policy)
    lane = placement.lane(worker)[1]
    return sum(len(g.ids) for g in host(UR5, lane, worker).plan.groups if not g.kind.constant)


def test_one_worker_runs_at_the_speed_of_its_kernels() -> None:
    """Messages free, one worker: the period is the kernels' time, the latency too."""
    profile, batch = only_kernels(), 16
    nodes = computed_nodes("w0", "balanced", 1)
    p = predict(UR5, place(UR5, ["w0"]), batch, 8, profile)
    assert p.ticks_per_s == pytest.approx(1.0 / (1e-6 * nodes))
    assert p.latency_ms == pytest.approx(1e3 * 1e-6 * nodes * batch)
    assert p.bottleneck == "cpu of w0"
    assert reference_seconds_per_tick(UR5, batch, profile) == pytest.approx(1e-6 * nodes)


def test_a_worker_pays_one_firing_call_for_the_groups_an_arrival_makes_ready() -> None:
    """As a worker fires: one worker gets the sources in one message, so all its groups
    fire in one call (one `fire_s`); on three, each worker pays a call per arrival that
    makes groups ready, never one per group."""
    free = only_kernels(per_node_tick=0.0)
    costly = msgspec.structs.replace(free, fire_s=1e-3)
    one = batch_costs(UR5, place(UR5, ["w0"]), 16, costly)
    assert one.calls == {"w0": 1} and one.cpu["w0"] == pytest.approx(1e-3)
    lane = place(UR5, worker_ids(3), "balanced")
    three = batch_costs(UR5, lane, 16, costly)
    for w in lane.workers:
        channels = len(host(UR5, lane, w).wiring.channels)
        groups = sum(not g.kind.constant for g in host(UR5, lane, w).plan.groups)
        assert 1 <= three.calls[w] <= channels < groups
        assert three.cpu[w] == pytest.approx(1e-3 * three.calls[w])


def test_with_batches_in_flight_a_process_pays_its_loaded_overheads() -> None:
    """At window > 1 a process's CPU per batch is its `loaded_*` overheads: per batch, per
    message it receives and sends, per byte and per byte of a message beyond LARGE_BYTES
    (balanced at batch 4096 links megabytes between workers); at window 1, none of them."""
    parts = (1e-4, 1e-5, 2e-6, 1e-9, 1e-8)
    profile = msgspec.structs.replace(
        only_kernels(0.0), loaded_worker=Overheads(*parts), loaded_driver=Overheads(2e-4, 0, 0, 0)
    )
    lane = place(UR5, worker_ids(3), "balanced")
    costs = batch_costs(UR5, lane, 4096, profile)
    alone, loaded = costs.load(profile, loaded=False), costs.load(profile, loaded=True)
    assert all(v == 0.0 for v in alone.values()) and loaded["driver"] == pytest.approx(2e-4)
    for w in lane.workers:
        h = host(UR5, lane, w)
        ins = list(input_bytes(h, 4096).values())
        outs = [frame_bytes(s, 4096) for s in h.outputs.values()]
        large = sum(max(0, s - LARGE_BYTES) for s in ins + outs)
        t = costs.traffic[w]
        assert (t.received, t.sent, t.bytes, t.large) == (
            len(ins),
            len(outs),
            sum(ins + outs),
            large,
        )
        expected = parts[0] + parts[1] * len(ins) + parts[2] * len(outs) + parts[3] * t.bytes
        assert loaded[w] == pytest.approx(expected + parts[4] * large)
    assert sum(costs.traffic[w].large for w in lane.workers) > 0


def test_the_kernel_scale_is_log_linear_between_the_batches_calibrated() -> None:
    table = {1: 2.0, 256: 1.0}
    profile = msgspec.structs.replace(only_kernels(), kernel_scale=table, kernel_load=table)
    for at in (profile.kernel_scale_at, profile.kernel_load_at):
        assert (at(1), at(256), at(16), at(4096)) == (2.0, 1.0, pytest.approx(1.5), 1.0)
    assert only_kernels().kernel_scale_at(16) == 1.0
    assert msgspec.structs.replace(only_kernels(), kernel_load=1.5).kernel_load_at(16) == 1.5
    plan = Plan(UR5)
    assert kernel_seconds(plan, 16, profile)[0] == pytest.approx(
        1.5 * kernel_seconds(plan, 16, only_kernels())[0]
    )


def test_a_worker_hosting_the_whole_schema_has_its_own_kernel_load() -> None:
    """`kernel_load_whole` scales the kernels of a lane of one worker (`replicas`), where a
    pipeline's workers keep `kernel_load`; without it, both take `kernel_load`."""
    profile = msgspec.structs.replace(
        only_kernels(), kernel_load={16: 3.0}, kernel_load_whole={16: 1.5}
    )
    whole = batch_costs(UR5, place(UR5, ["w0", "w1"], "replicas").lanes[0], 16, profile)
    part = batch_costs(UR5, place(UR5, ["w0", "w1"], "balanced"), 16, profile)
    assert whole.whole and not part.whole
    plain = msgspec.structs.replace(profile, kernel_load_whole={})
    for costs, load, fallback in ((whole, 1.5, 3.0), (part, 3.0, 3.0)):
        for p, factor in ((profile, load), (plain, fallback)):
            loaded = costs.load(p, loaded=True)
            for w, kernel in costs.kernel.items():
                overheads = p.loaded_worker.seconds(costs.traffic[w])
                assert loaded[w] == pytest.approx(overheads + factor * kernel), (w, factor)


def test_the_busiest_process_or_the_cores_bound_the_throughput() -> None:
    """Replicas on 3 workers and enough cores: three times one worker. On 2 cores, the
    cores are the bottleneck: 2/3 of that."""
    one = predict(UR5, place(UR5, ["w0"]), 16, 8, only_kernels()).ticks_per_s
    three = predict(UR5, place(UR5, worker_ids(3), "replicas"), 16, 8, only_kernels())
    assert three.ticks_per_s == pytest.approx(3 * one)
    tight = predict(UR5, place(UR5, worker_ids(3), "replicas"), 16, 8, only_kernels(cores=2))
    assert tight.ticks_per_s == pytest.approx(2 * one)
    assert tight.bottleneck == "4 processes on 2 cores"


def test_a_hop_costs_its_latency_on_the_critical_path() -> None:
    """With hops of 1 ms and nothing else, a batch on one worker takes two hops (sources
    in, results out), on the balanced pipeline of three workers one more per stage; a
    window of 1 then bounds the throughput."""
    slow = msgspec.structs.replace(only_kernels(0.0), hop_s=1e-3)
    alone = predict(UR5, place(UR5, ["w0"]), 1, 1, slow)
    assert alone.latency_ms == pytest.approx(2.0)
    assert alone.critical_path == ["src->w0", "w0->sink"]
    chain = predict(UR5, place(UR5, worker_ids(3)), 1, 1, slow)
    assert chain.latency_ms == pytest.approx(1.0 * (len(chain.critical_path)))
    assert chain.critical_path[0].startswith("src->") and chain.critical_path[-1].endswith("->sink")
    assert chain.bottleneck == "latency, window 1"
    assert chain.ticks_per_s == pytest.approx(1e3 / chain.latency_ms)


def test_a_hop_between_hosts_costs_its_own_latency() -> None:
    """Hops of 1 ms between hosts and free within one: a worker on another host than the
    driver takes two (sources in, results out), one on the driver's host none; on the
    balanced pipeline, a hop costs only where it crosses hosts."""
    far = msgspec.structs.replace(only_kernels(1e-9), host_hop_s=1e-3, host_hop_byte_s=0.0)
    ms = pytest.approx  # the kernels take a few microseconds
    one = place(UR5, ["w0"])
    assert predict(UR5, one, 1, 1, far, {"w0": "a", "driver": "b"}).latency_ms == ms(2, abs=0.01)
    assert predict(UR5, one, 1, 1, far, {"w0": "a", "driver": "a"}).latency_ms == ms(0, abs=0.01)
    assert predict(UR5, one, 1, 1, far).latency_ms == ms(0, abs=0.01)  # no hosts: one host
    hosts = {"w0": "a", "w1": "a", "w2": "b", "driver": "a"}
    chain = predict(UR5, place(UR5, worker_ids(3)), 1, 1, far, hosts)
    crossing = [h for h in chain.critical_path
                if len({hosts.get(e.replace("src", "driver").replace("sink", "driver"))
                        for e in h.split("->")}) == 2]  # fmt: skip
    assert crossing and chain.latency_ms == ms(len(crossing), abs=0.01)
    policy, _ = choose(UR5, worker_ids(3), 16, 8, far, {"w0": "a", "w1": "b", "w2": "c"})
    assert policy == "replicas"  # no link between workers crosses a host


def test_auto_takes_the_best_prediction() -> None:
    """`choose` returns the candidate the model ranks first: throughput, or at window 1
    latency; with costly hops the replicas (no hops between workers) win."""
    profile = msgspec.structs.replace(only_kernels(), hop_s=5e-3)
    for window in (1, 8):
        policy, best = choose(UR5, worker_ids(3), 16, window, profile)
        scores = {
            c: predict(UR5, place(UR5, worker_ids(3), c), 16, window, profile)
            for c in candidates(3)
        }
        if window == 1:
            assert best.latency_ms == min(s.latency_ms for s in scores.values())
        else:
            assert best.ticks_per_s == max(s.ticks_per_s for s in scores.values())
        assert policy == "replicas"
    row = prediction(UR5, RunConfig("auto", 3, 16, 8), profile)
    assert row["policy"] == "replicas" and row["placement"] == "auto"


def test_without_a_calibration_the_shipped_profile_is_used_and_said(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    said: list[str] = []
    shipped = load_profile(None, say=said.append)
    assert len(said) == 1 and "shipped" in said[0] and "zendyn calibrate" in said[0]
    assert set(KINDS) <= set(shipped.kernels)
    bad = tmp_path / "p.json"
    bad.write_text('{"cores": "two"}')
    with pytest.raises(InputError, match=r"profile .*p\.json"):
        load_profile(bad)


def test_a_calibration_run_streams_for_its_seconds_whatever_its_batch() -> None:
    """`zendyn calibrate --seconds S`: each measured run streams S seconds (its trajectory
    longer than it ever gets through, stopped), and counts the batches it delivered; at
    least LEAST_BATCHES of them where S is too short for that."""
    for batch, seconds in ((1, 0.4), (256, 0.0)):
        options = RunOptions(workers=1, batch=batch, window=8, placement="replicas")
        run, _, before, after, batches = _measured_run(UR5, options, seconds)
        assert batches == len(run.results) == after[0]["batches"] - before[0]["batches"]
        assert run.stream_seconds >= seconds and batches >= LEAST_BATCHES
        last, tau = run.results[-1]
        assert last + len(tau) == batches * batch  # stopped long before its trajectory ends
        if seconds == 0.0:
            assert batches < 2 * LEAST_BATCHES, batches  # stopped at the least, window aside


@pytest.mark.long
def test_calibration_measures_this_machine_and_analyze_predicts_from_it(tmp_path: Path) -> None:
    out = tmp_path / "profile.json"
    done = subprocess.run([*CLI, "calibrate", "--seconds", "0.1", "--out", str(out), "--quiet"],
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    profile = json.loads(out.read_text())
    assert set(KINDS) <= set(profile["kernels"])
    assert all(k["node_tick_s"] > 0 for k in profile["kernels"].values())
    costs = [profile[f] for f in ("fire_s", "batch_s", "send_s", "recv_s", "byte_s", "hop_s",
                                  "driver_batch_s", "driver_msg_s")]  # fmt: skip
    assert all(math.isfinite(c) and c >= 0 for c in costs)
    assert profile["recv_path_s"] > 0 and profile["send_path_s"] > 0  # measured, never zero
    for per_batch in ("kernel_scale", "kernel_load", "kernel_load_whole"):  # bench's batches
        assert sorted(map(int, profile[per_batch])) == [1, 16, 256, 4096]
        assert all(s > 0 for s in profile[per_batch].values())
    loaded = [*profile["loaded_worker"].values(), *profile["loaded_driver"].values()]
    assert all(math.isfinite(c) and c >= 0 for c in loaded) and any(c > 0 for c in loaded)
    a = zendyn_json("analyze", "--robot", "ur5", "--placement", "lanes:2", "--workers", "3",
                    "--batch", "16", "--profile", str(out), "--processors", "1", "2", "--json", "-")  # fmt: skip
    p = a["prediction"]
    assert p["placement"] == "lanes:2" and p["ticks_per_s"] > 0 and p["latency_ms"] > 0
    assert p["bottleneck"] and p["critical_path"][-1].endswith("->sink")
    assert [r["processors"] for r in a["communication"]] == [1, 2]


def test_placement_auto_runs_and_names_its_choice() -> None:
    s = zendyn_json("run", "--robot", "ur5", "--placement", "auto", "--ticks", "400", "--json", "-")
    assert s["completed"] == 400 and s["max_abs_diff_pinocchio"] <= 1e-9
    chosen = s["placement_chosen"]
    assert s["placement"] == "auto" and chosen["policy"] in candidates(3)
    assert chosen["prediction"]["ticks_per_s"] > 0


def test_the_calibration_fits_on_the_relative_error() -> None:
    """Costs from 1e-5 to 1 s: the fit recovers the parts that made them exactly, and a
    column constant over the rows (the driver's one message received a batch) stays at 0,
    its share in the fixed part."""
    rows = [[1.0, 1.0, n] for n in (1.0, 16.0, 256.0, 4096.0, 65536.0)]
    times = [2e-5 + 1.5e-5 * n for *_, n in rows]
    fixed, constant, per = _relative(rows, times)
    assert (fixed, constant, per) == (pytest.approx(2e-5), 0.0, pytest.approx(1.5e-5))
