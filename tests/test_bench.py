"""`zendyn bench` produces every figure of its contract (values are measured, not asserted)."""

from __future__ import annotations

import threading
import time

import pytest
from conftest import zendyn_json
from zendyn.actors.core.model import candidates
from zendyn.actors.shells.cpu import thread_times


@pytest.mark.long
def test_bench_json_contract() -> None:
    r = zendyn_json(
        "bench", "--workers", "2", "--batches", "1,16", "--seconds", "0.4",
        "--placement", "balanced,auto", "--telemetry-pairs", "1", "--repeats", "2", "--json", "-",
    )  # fmt: skip
    for key in ("reference_ticks_per_s", "zendyn_ticks_per_s", "ratio_vs_reference", "latency_ms",
                "latency_in_process_ms", "zenoh_msgs_per_s", "zendyn_msgs_per_s", "pinocchio_ticks_per_s",
                "pinocchio_rnea_ticks_per_s", "reference_vs_pinocchio"):  # fmt: skip
        assert r[key] if not key.startswith("latency") else {"p50", "p99"} <= set(r[key]), key
    # raw Zenoh round trips, one at a time and a window in flight (8, the default), each
    # side's CPU by thread: the floors the runtime's cpu_us_per_batch is read against
    trips = r["zenoh_round_trips"]
    assert [t["window"] for t in trips] == [1, 8], trips
    for t in trips:
        assert t["round_trips"] > 0 and t["round_trips_per_s"] > 0, t
        for side in ("sender", "echo"):
            cpu = t["cpu_us_per_round_trip"][side]
            assert {"main", "zenoh", "callbacks", "total"} <= set(cpu) and cpu["zenoh"] > 0, cpu
    # Pinocchio computes four algorithms per tick where rnea alone is one of them
    assert r["pinocchio_rnea_ticks_per_s"] > r["pinocchio_ticks_per_s"]
    ratio = r["reference_ticks_per_s"] / r["pinocchio_ticks_per_s"]
    assert abs(r["reference_vs_pinocchio"] - ratio) <= 1e-12 * ratio
    # every runtime result was checked against the reference, and equals it
    assert 0.0 <= r["max_abs_diff_reference"] <= 1e-9
    assert all(
        0.0 <= row["max_abs_diff_reference"] <= 1e-9
        for p in r["placements"]
        for row in p["by_batch"]
    )
    assert [row["batch"] for row in r["by_batch"]] == [1, 16]
    # telemetry's cost at every batch, each of medians over alternated runs
    tel = r["telemetry"]
    assert [t["batch"] for t in tel["by_batch"]] == [1, 16]
    assert tel["batch"] == r["best_batch"] and tel in [{**t, "by_batch": tel["by_batch"]}
                                                       for t in tel["by_batch"]]  # fmt: skip
    for t in tel["by_batch"]:
        assert len(t["pairs"]) == 1 and t["ticks_per_s_with"] > 0, t
        assert t["messages"] > 0, t  # the runs with telemetry had their spans read
        assert t["overhead"] == 1.0 - t["ticks_per_s_with"] / t["ticks_per_s_without"]
    assert [p["placement"] for p in r["placements"]] == ["balanced", "auto"]  # as asked
    # each row's policy: a named one's own, `auto`'s choice among its candidates
    balanced, auto = r["placements"]
    assert {row["policy"] for row in balanced["by_batch"]} == {"balanced"}
    assert all(row["policy"] in candidates(2) for row in auto["by_batch"]), auto["by_batch"]
    # the model's prediction beside every measurement, and of every single-tick latency
    assert all(row["predicted_ticks_per_s"] > 0 for p in r["placements"] for row in p["by_batch"])
    assert all(p["predicted_latency_ms"] > 0 for p in r["placements"])
    # each row measured twice, in rounds: the row is its lower try's (of two), whole
    assert r["repeats"] == 2
    for p in r["placements"]:
        for row in p["by_batch"]:
            assert len(row["ratios"]) == 2 and row["ratio_vs_reference"] == pytest.approx(
                min(row["ratios"]), abs=1e-4
            ), row
    # and the model's record over those rows, counted from them
    over = [row["predicted_ticks_per_s"] / row["zendyn_ticks_per_s"]
            for p in r["placements"] for row in p["by_batch"]]  # fmt: skip
    model = r["model"]
    assert model["rows"] == 4 and model["tolerance"] == 0.25, model
    assert model["within"] == sum(abs(o - 1) <= 0.25 for o in over), (model, over)
    assert model["predicted_over_measured"] == [round(min(over), 3), round(max(over), 3)]
    lead = max(r["placements"], key=lambda p: p["ratio_vs_reference"])
    assert (
        r["placement"] == lead["placement"]
        and r["ratio_vs_reference"] == lead["ratio_vs_reference"]
    )
    assert all(
        row["zendyn_ticks_per_s"] > 0 and row["reference_ticks_per_s"] > 0 for row in r["by_batch"]
    )
    # each process's CPU per batch, by thread: the driver's, and each worker's kernels apart
    for p in r["placements"]:
        for row in p["by_batch"]:
            cpu = row["cpu_us_per_batch"]
            assert {"rest", "zenoh", "callbacks", "total"} <= set(cpu["driver"]), cpu
            assert cpu["driver"]["total"] > 0 and len(cpu["workers"]) == 2, cpu
            for w in cpu["workers"].values():
                assert {"batches", "kernels", "rest", "zenoh", "callbacks", "total"} <= set(w), w
                assert w["kernels"] >= 0 and w["total"] >= 0, w
            assert any(w["kernels"] > 0 for w in cpu["workers"].values()), cpu


def test_a_thread_s_cpu_is_read_finer_than_a_clock_tick() -> None:
    """`cpu_us_per_batch`'s split (zendyn.actors.shells.cpu): 5 ms of CPU, less than the
    10 ms clock tick of /proc's stat, spent in the main thread and in another, each read
    as spent, where the bench's short windows (a tenth of a second for the raw round
    trips) read a busy thread as idle before."""

    def spin(seconds: float) -> None:
        start = time.thread_time()
        while time.thread_time() - start < seconds:
            pass

    before = thread_times()
    spin(0.005)
    other = threading.Thread(target=spin, args=(0.005,))
    other.start()
    other.join()
    after = thread_times()
    # the 5 ms and the reading's own work: a count of 10 ms ticks is never in between
    assert 0.0049 <= after["main"] - before["main"] < 0.0095, (before, after)
    assert after["callbacks"] - before["callbacks"] >= 0.0049, (before, after)
