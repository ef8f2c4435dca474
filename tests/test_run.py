"""The actor runtime for real: worker processes, Zenoh sessions on loopback, no mocks."""

from __future__ import annotations

import json
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from conftest import CLI, run_client, until, zendyn_json
from zendyn.actors.core.hosting import SOURCE, host, link_nodes
from zendyn.actors.data.shared_memory import POOL_BYTES, can_lock
from zendyn.actors.data.trajectory import make_trajectory
from zendyn.actors.data.transport import loopback_endpoint
from zendyn.actors.data.wire import decode
from zendyn.actors.measure.report import accuracy, summarize
from zendyn.actors.shells.run import Run, RunOptions
from zendyn.schema import (
    Evaluator,
    NodeId,
    RunError,
    build_schema,
    load_robot,
    pinocchio_dynamics,
)
from zendyn.schema.model.robot import robots_root


def processes_of(run_id: str) -> list[int]:
    """PIDs of live processes whose command line names `run_id`."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                cmd = (entry / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if run_id.encode() in cmd and int(entry.name) != os.getpid():
                pids.append(int(entry.name))
    return pids


def run_schema(robot: str, batch: int, ticks: int, **kw):
    schema = build_schema(load_robot(robot))
    traj = make_trajectory(schema.robot, "random", ticks, seed=batch)
    kw.setdefault("window", 4)
    with Run(schema, RunOptions(workers=3, batch=batch, **kw)) as run:
        delivered = [first for first, _ in run.stream(traj)]
        run.collect_stats()
    return schema, traj, run, delivered


PANDA_HAND = str(robots_root() / "panda_description/urdf/panda.urdf")  # a mimic finger


@pytest.mark.parametrize(
    ("robot", "batch", "placement"),
    [("ur5", 1, "balanced"), ("ur5", 16, "balanced"), ("panda", 1, "balanced"),
     ("panda", 16, "balanced"), (PANDA_HAND, 16, "balanced"),
     ("ur5", 600, "balanced"), ("panda", 600, "replicas")],
)  # fmt: skip
def test_multi_process_run_equals_reference_and_pinocchio(
    robot: str, batch: int, placement: str
) -> None:
    """Batches of 600 ticks fire in chunks of the plan's chunk (256: three, the last short),
    and the batch of the last 300 ticks in two; node-parallel, each fire copies the rows its
    links and later groups read back into the batch."""
    ticks = {1: 120, 16: 400}.get(batch, 1500)
    schema, traj, run, delivered = run_schema(robot, batch, ticks, placement=placement)
    assert delivered == list(range(0, ticks, batch))  # every batch, in tick order
    q, dq, ddq, fext = traj.slice(0, ticks)
    tau = np.concatenate([t for _, t in run.results])
    ref = Evaluator(schema)(q, dq, ddq, fext).tau
    pin_tau = pinocchio_dynamics(schema, q, dq, ddq, fext).tau
    scale = np.maximum(1.0, np.abs(ref))
    assert np.max(np.abs(tau - ref) / scale) <= 1e-12
    assert np.max(np.abs(tau - pin_tau) / np.maximum(1.0, np.abs(pin_tau))) <= 1e-9
    summary = summarize(run, traj, accuracy(run, traj))
    assert summary["completed"] == ticks and len(summary["workers"]) == 3
    lanes = run.placement.lanes or [run.placement]  # replicas: a whole schema per worker
    assert sum(w["actors"] for w in summary["workers"]) == sum(len(p.assign) for p in lanes)
    assert not processes_of(run.id)


def test_a_slow_check_after_a_run_says_what_it_compares(tmp_path: Path) -> None:
    """After a long run the check of its ticks (all against the reference, and by default
    Pinocchio) takes minutes: once it has taken `CHECK_NOTICE_S` (here 0) it says what it
    compares, and how `--pinocchio-ticks` shortens it; the summary follows as before."""
    out = tmp_path / "s.json"
    code = (
        "import sys; from zendyn.actors.cli import main, runtime; runtime.CHECK_NOTICE_S = 0.0;"
        f" sys.exit(main(['run', '--workers', '1', '--in-process', '--pinocchio-ticks', '2000',"
        f" '--quiet', '--json', {str(out)!r}]))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    said = "checking the 3,000 ticks delivered against the reference and 2,000 of them against"
    assert said in done.stderr and "--pinocchio-ticks N checks fewer" in done.stderr
    assert re.search(r"zendyn: checked in \d+\.\d s\n", done.stderr)
    summary = json.loads(out.read_text())
    assert summary["pinocchio_checked_ticks"] == 2000 and summary["max_abs_diff_reference"] == 0


def test_in_process_workers_are_threads_of_the_run_and_stay_exact() -> None:
    """`in_process`: the workers are threads of this process on the run's session (no
    worker process, each worker's PID this one's); node-parallel over three of them, every
    frame between them and the driver in-process, the results equal the reference's."""
    schema = build_schema(load_robot("panda"))
    traj = make_trajectory(schema.robot, "random", 240, seed=3)
    opt = RunOptions(workers=3, batch=4, window=4, placement="balanced", in_process=True)
    with Run(schema, opt) as run:
        delivered = [first for first, _ in run.stream(traj)]
        assert not processes_of(run.id) and run.local_workers() == {}
        stats = run.collect_stats()
        callbacks = [t for t in threading.enumerate() if "pyo3-closure" in t.name]
    assert delivered == list(range(0, 240, 4))
    # the exit waits for Zenoh's callback threads: a daemon one aborts it if it wakes late
    assert callbacks and not any(t.daemon for t in callbacks)
    assert sorted(w["id"] for w in stats) == ["w0", "w1", "w2"]
    assert {w["pid"] for w in stats} == {os.getpid()} and all(w["frames"] for w in stats)
    q, dq, ddq, fext = traj.slice(0, 240)
    tau = np.concatenate([t for _, t in run.results])
    ref = Evaluator(schema)(q, dq, ddq, fext).tau
    assert np.max(np.abs(tau - ref) / np.maximum(1.0, np.abs(ref))) <= 1e-12
    assert all(not p.worker._kernels.is_alive() and p.poll() == 0 for p in run.local.values())


def test_an_in_process_worker_and_a_worker_process_share_a_placement(tmp_path: Path) -> None:
    """Links between a thread of the run and a worker process go through Zenoh, those
    between the driver and its thread do not (`LocalBus`): node-parallel over the two,
    every tick completes equal to Pinocchio."""
    run_id, endpoint = f"mixed{os.getpid()}", loopback_endpoint()
    out = tmp_path / "s.json"
    driver = subprocess.Popen(
        [*CLI, "run", "--run", run_id, "--workers", "1", "--in-process", "--expect-workers", "2",
         "--placement", "balanced", "--listen", endpoint, "--ticks", "200", "--batch", "8",
         "--json", str(out), "--quiet"],
    )  # fmt: skip
    far = subprocess.Popen([*CLI, "worker", "--run", run_id, "--id", "far0", "--connect", endpoint])
    assert driver.wait(timeout=120) == 0
    assert far.wait(timeout=30) == 0
    summary = json.loads(out.read_text())
    assert summary["completed"] == 200 and summary["max_abs_diff_pinocchio"] < 1e-9
    workers = {w["id"]: w for w in summary["workers"]}
    assert sorted(workers) == ["far0", "w0"] and all(w["actors"] > 0 for w in workers.values())
    assert workers["w0"]["pid"] == driver.pid != workers["far0"]["pid"]


def test_an_in_process_worker_that_fails_is_named_by_its_id(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A hosted worker's PID is the run's own: the start-up error names the worker."""

    def refuse(worker: object) -> None:
        raise RunError("refused for the test")

    monkeypatch.setattr("zendyn.actors.shells.worker.Worker.start", refuse)
    run = Run(build_schema(load_robot("ur5")), RunOptions(workers=1, in_process=True))
    with pytest.raises(RunError, match=r"local worker \(w0, a thread of this process\) exited"):
        run.start()
    run.stop()


@pytest.mark.parametrize(
    ("placement", "sources"), [("replicas", "link"), ("replicas", "keys"), ("lanes:2", "link")]
)
def test_lanes_split_the_batches_and_stay_exact(placement: str, sources: str) -> None:
    """With lanes, each batch is computed by one lane only, and the run stays exact."""
    schema, traj, run, delivered = run_schema("panda", 8, 400, placement=placement, sources=sources)
    assert delivered == list(range(0, 400, 8))
    q, dq, ddq, fext = traj.slice(0, 400)
    tau = np.concatenate([t for _, t in run.results])
    ref = Evaluator(schema)(q, dq, ddq, fext).tau
    assert np.max(np.abs(tau - ref) / np.maximum(1.0, np.abs(ref))) <= 1e-12
    summary = summarize(run, traj, accuracy(run, traj))
    assert summary["malformed_payloads"] == 0 and summary["max_abs_diff_pinocchio"] <= 1e-9
    lanes = run.placement.lanes
    assert len(lanes) == (3 if placement == "replicas" else 2)
    frames = {w["id"]: w["frames"] for w in run.worker_stats}
    if sources == "keys":  # lane b mod K; its workers drop other lanes' source frames
        for at, lane in enumerate(lanes):
            share = sum(1 for b in range(50) if b % len(lanes) == at)
            assert frames[lane.workers[0]] == 4 * share  # the four sources of its batches
    else:  # each batch went to one lane (the least busy): every channel of its workers
        # (its sources on one link, the links inside the lane) carried it once
        shares = []
        for lane in lanes:
            per = {frames[w] / len(host(schema, lane, w).wiring.channels) for w in lane.workers}
            assert len(per) == 1, (lane.workers, frames)
            shares.append(per.pop())
        assert sum(shares) == 50 and min(shares) > 0, shares


def test_at_window_1_one_lane_takes_every_batch() -> None:
    """Link sources go to the lane with the fewest batches in flight, the lowest on a tie:
    one tick at a time, the first lane computes all and the others stay idle."""
    _schema, _traj, run, delivered = run_schema("ur5", 1, 30, placement="replicas", window=1)
    assert len(delivered) == 30
    first, *others = run.placement.lanes
    frames = {w["id"]: w["frames"] for w in run.worker_stats}
    assert frames[first.workers[0]] == 30 and all(frames[lane.workers[0]] == 0 for lane in others)


class _Wakes(queue.SimpleQueue):  # type: ignore[type-arg]
    """A driver's inbox that counts its wakes (None items)."""

    wakes = 0

    def put(self, item: object, block: bool = True, timeout: float | None = None) -> None:
        self.wakes += item is None
        super().put(item)


@pytest.mark.parametrize("ticks", [13, 3])
def test_the_run_s_thread_is_woken_per_half_window_and_for_the_last_delivery(ticks: int) -> None:
    """A delivery made in a result's callback thread wakes the run's thread only once half
    a window waits, or when no result is still to come (at window 8, a wake at 4 waiting
    and one for the last: 13 batches at most four, 3 batches one); every batch is still
    yielded, in order, and the run's thread never waits out its pump's timeout for a
    delivery that has come."""
    schema = build_schema(load_robot("ur5"))
    traj = make_trajectory(schema.robot, "sinusoid", ticks)
    run = Run(schema, RunOptions(workers=1, batch=1, window=8, placement="replicas"))
    run.driver.inbox = inbox = _Wakes()
    pumped: list[bool] = []
    pump = run.driver.pump

    def counted(timeout: float) -> bool:
        got = pump(timeout)
        if run.core.streaming:
            pumped.append(got)
        return got

    run.driver.pump = counted  # type: ignore[method-assign]
    with run:
        yielded = [first for first, _ in run.stream(traj)]
    assert yielded == list(range(ticks))
    assert 1 <= inbox.wakes <= ticks // 4 + 1
    assert False not in pumped  # a pump that timed out: a delivery waited for nothing


def test_actors_fire_only_after_all_their_inputs() -> None:
    schema, _traj, run, _ = run_schema("ur5", 4, 40, record_events=True)
    ends: dict[tuple[int, str], float] = {}  # (batch, node) -> time its value existed
    sends: dict[tuple[int, str, str], float] = {}
    fires = []
    for stats in run.worker_stats:
        groups = stats["groups"]
        for ev in stats["events"]:
            if ev[1] == "fire":
                batch, _, g, avail, start, end = ev
                fires.append((stats["id"], batch, groups[g], avail, start, end))
                for node in groups[g]:
                    ends[(batch, node)] = end
            elif ev[1] == "send":
                sends[(ev[0], stats["id"], ev[2])] = ev[3]
    assert fires
    owner = {str(i): w for i, w in run.placement.assign.items()}
    for worker, batch, nodes, avail, start, end in fires:
        assert avail <= start <= end
        for node in nodes:
            for src in schema.node(NodeId.parse(node)).input_ids():
                key = (batch, str(src))
                if key in ends:  # computed by an actor: before this one started
                    assert ends[key] <= start, (node, src)
                    if owner[str(src)] != worker:  # and sent before it started
                        assert sends[(batch, owner[str(src)], worker)] <= start
    depth_of = {str(n.id): n.depth for n in schema.nodes}
    for batch in {f[1] for f in fires}:
        order = sorted((f for f in fires if f[1] == batch), key=lambda f: f[4])
        for _, _, nodes, _, start, _ in order:
            for node in nodes:  # some input one level up finished before it started
                if depth_of[node] > 1:
                    ups = [
                        ends[(batch, str(s))]
                        for s in schema.node(NodeId.parse(node)).input_ids()
                        if (batch, str(s)) in ends
                    ]
                    assert not ups or min(ups) <= start


def test_a_worker_started_after_the_run_began_gets_actors_and_constants(tmp_path: Path) -> None:
    run_id, endpoint = f"late{os.getpid()}", loopback_endpoint()
    out = tmp_path / "s.json"
    driver = subprocess.Popen(
        [*CLI, "run", "--run", run_id, "--workers", "0", "--expect-workers", "2", "--listen", endpoint,
         "--ticks", "200", "--batch", "8", "--json", str(out), "--quiet"],
    )  # fmt: skip
    time.sleep(2.0)  # the run has begun: it serves its description and waits
    assert driver.poll() is None
    workers = [
        subprocess.Popen(
            [*CLI, "worker", "--run", run_id, "--id", f"late{i}", "--connect", endpoint]
        )
        for i in range(2)
    ]
    assert driver.wait(timeout=120) == 0
    for w in workers:
        assert w.wait(timeout=30) == 0
    summary = json.loads(out.read_text())
    assert summary["completed"] == 200 and summary["max_abs_diff_pinocchio"] < 1e-9
    assert sorted(w["id"] for w in summary["workers"]) == ["late0", "late1"]
    assert all(w["actors"] > 0 for w in summary["workers"])


def test_malformed_payloads_are_counted_and_every_tick_still_completes() -> None:
    schema = build_schema(load_robot("ur5"))
    traj = make_trajectory(schema.robot, "sinusoid", 200)
    with Run(schema, RunOptions(workers=3, batch=4, window=2)) as run:
        with zenoh.open(run_client(run.id, run.endpoint)) as rogue:
            for first, _ in run.stream(traj):
                if first == 40:
                    for key in (run.keys.link("src", "w0"),
                                run.keys.link("w0", "w1"), run.keys.link("w2", "sink")):  # fmt: skip
                        rogue.put(key, b"\x00garbage\xff" * 3)
        time.sleep(0.5)
        run.collect_stats()
    summary = summarize(run, traj, accuracy(run, traj))
    assert summary["completed"] == 200
    assert summary["malformed_payloads"] >= 3
    assert summary["max_abs_diff_reference"] <= 1e-12 and summary["max_abs_diff_pinocchio"] <= 1e-9


def test_source_keys_are_published_while_something_subscribes() -> None:
    """Workers get their sources on the driver's links; the public keys q and fext carry
    the same values to an outside subscriber, and only while it subscribes."""
    schema = build_schema(load_robot("ur5"))
    traj = make_trajectory(schema.robot, "random", 160)
    got: dict[str, list[bytes]] = {"q": [], "fext": []}
    with (
        Run(schema, RunOptions(workers=2, batch=4, window=2)) as run,
        zenoh.open(run_client(run.id, run.endpoint)) as observer,
    ):
        fed = len(link_nodes(schema, run.placement, SOURCE))  # workers reading sources
        subs = [
            observer.declare_subscriber(
                run.keys.node(NodeId(k)), lambda smp, k=k: got[k].append(smp.payload.to_bytes())
            )
            for k in got
        ]
        until(lambda: run.driver.observed == set(got), "the driver learns of the subscribers")
        for first, _ in run.stream(traj):
            if first == 76:  # unsubscribe half-way: the driver stops publishing the keys
                sent = run.ticks_sent // 4  # once what it published so far is here
                until(lambda n=sent: min(map(len, got.values())) >= n, "published source frames")
                for sub in subs:
                    sub.undeclare()
                until(lambda: not run.driver.observed, "the driver learns they are gone")
        with pytest.raises(RunError, match="has streamed a trajectory already"):
            next(run.stream(traj))  # ticks are the run's ids: one trajectory per run
    q, _dq, _ddq, fext = traj.slice(0, 160)
    for kind, want in (("q", q), ("fext", fext)):
        frames = [decode(p, run.id) for p in got[kind]]
        firsts = sorted(f.first for f in frames)
        assert firsts == list(range(0, firsts[-1] + 4, 4)) and 80 <= firsts[-1] < 100, kind
        for f in frames:
            np.testing.assert_array_equal(f.values, want[f.first : f.first + f.count])
    # the links' 40 batches, and the source frames: every one received was published, and
    # the few published between the undeclaration and the driver learning of it are lost
    # (the driver goes on sending meanwhile, from the results' callbacks); none past tick 100
    published = run.messages - 40 * fed
    assert len(got["q"]) + len(got["fext"]) <= published <= 2 * (100 // 4)


@pytest.mark.parametrize("placement", ["balanced", "replicas"])
def test_a_result_replayed_after_its_batch_was_delivered_is_a_duplicate(placement: str) -> None:
    """A late second copy of a worker's result (same placement) is suppressed as a
    duplicate, not counted as malformed, and changes nothing delivered. With replicas it
    comes from another lane (a batch driven again may go to another lane than the first)."""
    schema = build_schema(load_robot("ur5"))
    traj = make_trajectory(schema.robot, "sinusoid", 200)
    seen: list[tuple[str, bytes, bytes | None]] = []
    with Run(schema, RunOptions(workers=3, batch=4, window=2, placement=placement)) as run:
        with zenoh.open(run_client(run.id, run.endpoint)) as rogue:

            def keep(sample: zenoh.Sample) -> None:
                att = None if sample.attachment is None else sample.attachment.to_bytes()
                seen.append((str(sample.key_expr), sample.payload.to_bytes(), att))

            sub = rogue.declare_subscriber(run.keys.link("*", "sink"), keep)
            for first, _ in run.stream(traj):
                if first == 100 and seen:
                    key, payload, att = seen[0]
                    if placement == "replicas":  # the same result from another lane
                        worker = key.split("/")[-2]
                        other = next(w for w in run.placement.workers if w != worker)
                        key = run.keys.link(other, "sink")
                    rogue.put(key, payload, attachment=att)
            sub.undeclare()
        time.sleep(0.5)
        run.collect_stats()
    summary = summarize(run, traj, accuracy(run, traj))
    assert seen and summary["completed"] == 200
    assert summary["malformed_payloads"] == 0 and run.duplicates == 1
    assert summary["max_abs_diff_reference"] <= 1e-12


def test_two_runs_on_one_machine_do_not_interfere(tmp_path: Path) -> None:
    procs = []
    for robot in ("ur5", "panda"):
        cmd = [*CLI, "run", "--robot", robot, "--ticks", "300", "--batch", "10", "--workers", "2",
               "--json", str(tmp_path / f"{robot}.json"), "--quiet"]  # fmt: skip
        procs.append(subprocess.Popen(cmd))
    assert [p.wait(timeout=180) for p in procs] == [0, 0]
    for robot, dof in (("ur5", 6), ("panda", 7)):
        s = json.loads((tmp_path / f"{robot}.json").read_text())
        assert s["dof"] == dof and s["completed"] == 300
        assert s["max_abs_diff_reference"] <= 1e-11 and s["malformed_payloads"] == 0


def test_cli_run_default_writes_results_and_the_summary_contract(tmp_path: Path) -> None:
    s = zendyn_json("run", "--ticks", "300", "--out", str(tmp_path / "tau.npz"), "--json", "-")
    for key in ("ticks", "completed", "throughput_ticks_per_s", "latency_ms", "levels", "messages",
                "malformed_payloads", "max_abs_diff_pinocchio", "max_abs_diff_reference", "workers"):  # fmt: skip
        assert key in s
    assert s["robot"] == "ur5" and s["completed"] == s["ticks"] == 300
    assert {"p50", "p99"} <= set(s["latency_ms"])
    assert all({"level", "p50_ms", "p99_ms", "actors"} <= set(lv) for lv in s["levels"])
    assert len(s["workers"]) == 3 and all({"id", "pid", "actors"} <= set(w) for w in s["workers"])
    saved = np.load(tmp_path / "tau.npz")
    assert saved["tau"].shape == (300, 6) and (saved["tick"] == np.arange(300)).all()
    subprocess.run(
        [*CLI, "run", "--ticks", "50", "--workers", "1", "--out", str(tmp_path / "tau.csv"), "--quiet"],
        timeout=180, check=True,
    )  # fmt: skip
    table = np.loadtxt(tmp_path / "tau.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(table[:, 1:], saved["tau"][:50], rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--robot", "r2d2"], "unknown robot 'r2d2'"),
        (["--trajectory", "missing.npz"], "trajectory file not found"),
        (["--trajectory", "{bad}"], "columns, expected 18 (q, dq, ddq) or 54 (with fext)"),
        (["--trajectory", "spline"], "unknown trajectory 'spline'"),
        (["--batch", "0"], "--batch and --window must be at least 1"),
        (["--rate", "0"], "--rate must be a positive number of ticks per second, got 0.0"),
        (["--in-process", "--chaos", "1"], "--chaos kills worker processes, and --in-process"),
    ],
)
def test_bad_input_one_line_exit_2_nothing_left_running(
    tmp_path: Path, args: list[str], message: str
) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("1,2,3\n4,5,6\n")
    args = [a.replace("{bad}", str(bad)) for a in args]
    run_id = f"bad{os.getpid()}x{len(message)}"
    out = subprocess.run(
        [*CLI, "run", "--run", run_id, *args],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], out.stderr
    assert not processes_of(run_id)


def test_serving_outside_clients_needs_their_source_keys() -> None:
    schema = build_schema(load_robot("ur5"))
    with pytest.raises(RunError, match="serving outside clients needs sources='keys'"):
        Run(schema, RunOptions(sources="link")).serve(lambda: True)
    with pytest.raises(RunError, match="sources must be one of link, keys, got 'wire'"):
        Run(schema, RunOptions(sources="wire"))


@pytest.mark.parametrize("in_process", [False, True])
def test_a_worker_that_exits_while_serving_is_named(in_process: bool) -> None:
    """Serving outside clients, the run ends with the worker that left named: its PID, or
    with the workers in this process, its id (their PID is the run's own)."""
    schema = build_schema(load_robot("ur5"))
    with Run(schema, RunOptions(workers=1, sources="keys", in_process=in_process)) as run:
        worker = run.local["w0"]
        worker.kill()  # SIGKILL a process; a thread is told to leave
        name = "w0, a thread of this process" if in_process else f"pid {worker.pid}"
        deadline = time.monotonic() + 30.0
        with pytest.raises(RunError, match=re.escape(f"local worker(s) ({name}) exited")):
            run.serve(lambda: time.monotonic() > deadline)


def test_progress_is_told_while_the_stream_stalls() -> None:
    """A hook on `progress` runs every half second while nothing is delivered (a scenario's
    fault due at a time, say): here it resumes the run's only worker, which it stopped."""
    schema = build_schema(load_robot("ur5"))
    traj = make_trajectory(schema.robot, "random", 2000, seed=3)
    options = RunOptions(workers=1, batch=8, window=2, rejoin_timeout=2.0)
    with Run(schema, options) as run:
        pid = run.local_workers()["w0"]
        stalled: list[float] = []  # seconds into the stop of each call with nothing new
        stop: dict[str, float] = {}
        last = [-1]

        def progress(done: int, total: int) -> None:
            now, same = time.monotonic(), done == last[0]
            last[0] = done
            if not stop and done >= 400:
                stop["at"] = now
                os.kill(pid, signal.SIGSTOP)
            elif stop and "resumed" not in stop:
                if same:
                    stalled.append(now - stop["at"])
                if same and now - stop["at"] >= 0.4:  # well inside the worker's lease (1.5 s)
                    stop["resumed"] = now
                    os.kill(pid, signal.SIGCONT)

        try:
            results = dict(run.stream(traj, progress))
        finally:
            os.kill(pid, signal.SIGCONT)
    assert "resumed" in stop and stalled and max(stalled) < 1.5
    tau = np.concatenate([results[f] for f in sorted(results)])
    ref = Evaluator(schema)(*traj.slice(0, traj.ticks)).tau
    assert np.max(np.abs(tau - ref)) <= 1e-9 * max(1.0, float(np.max(np.abs(ref))))


SCRIPT = """
from zendyn.schema import build_schema, load_robot
from zendyn.actors import Run, RunOptions, make_trajectory
print("the script's body", flush=True)
schema = build_schema(load_robot("ur3"))
with Run(schema, RunOptions(workers=2, batch=8)) as run:
    print("ticks", sum(len(t) for _, t in run.stream(make_trajectory(schema.robot, "sinusoid", 64))))
"""


@pytest.mark.parametrize("source", ["file", "stdin"])
def test_a_script_of_the_python_api_runs_once_its_workers_fork_warm(
    tmp_path: Path, source: str
) -> None:
    """A user's script with no `if __name__ == "__main__"` guard (or read from stdin) runs
    its body once: its local workers, forked from the fork server, do not import it again."""
    script = tmp_path / "script.py"
    script.write_text(SCRIPT)
    args, given = ([str(script)], None) if source == "file" else (["-"], SCRIPT)
    done = subprocess.run([sys.executable, *args], input=given, capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines() == ["the script's body", "ticks 64"], done.stdout


def _pools(pid: int | str) -> set[str]:
    """The Zenoh shared-memory pools (segments of `POOL_BYTES` or more) process `pid` maps."""
    pools = set()
    for line in Path(f"/proc/{pid}/maps").read_text().splitlines():
        fields = line.split()
        if len(fields) > 5 and fields[5].endswith(".zenoh"):
            low, high = (int(x, 16) for x in fields[0].split("-"))
            if high - low >= POOL_BYTES:
                pools.add(fields[5])
    return pools


def test_large_frames_reach_workers_in_shared_memory_and_a_driver_maps_no_pool() -> None:
    """Frames of 4096 UR5 ticks (590 KB of sources, the links between `balanced` workers,
    196 KB of results) reach the workers through shared memory where this process may lock
    it (CI's root), and the driver, which lives long, maps no other process's pool (a
    receiver keeps each mapped and locked for life, eclipse-zenoh/zenoh#2787): two runs map
    no more than its own (made by now, or by an earlier test in this process)."""
    schema = build_schema(load_robot("ur5"))
    traj = make_trajectory(schema.robot, "random", 8192, seed=3)
    before, after = _pools("self"), []
    for _ in range(2):
        with Run(schema, RunOptions(workers=2, batch=4096, window=2)) as run:
            delivered = sum(len(tau) for _, tau in run.stream(traj))
            assert run.workers is not None
            workers = {w: _pools(p.pid) for w, p in run.workers.processes.items()}
        assert delivered == 8192
        checked = accuracy(run, traj, pinocchio_ticks=0)
        assert checked["max_abs_diff_reference"] == 0.0
        assert summarize(run, traj, checked)["shared_memory"] is can_lock()
        after.append(_pools("self"))
    assert after[0] == after[1], "a second run's workers left their pools mapped in the driver"
    if not can_lock():  # a process that cannot lock what it maps takes no part
        assert after[0] == before and all(not w for w in workers.values()), workers
        return
    assert len(after[0] - before) <= 1  # its own pool, if made now
    mapped = set().union(*workers.values())
    own = after[0] & mapped  # the driver's pool, which its workers map
    assert len(own) == 1 and len(mapped) >= 2, workers  # the driver's, and a worker's
    assert Path(own.pop()).stat().st_mode & 0o077 == 0  # a pool only this user can open
