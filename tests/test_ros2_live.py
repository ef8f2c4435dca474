"""Live ROS 2 topics without ROS: rmw_zenoh's key, token and attachment formats against its
design document's examples and rosbags' type hashes, JointStates to states, and a node
that follows the specification (benchmarks/ros2_talker.py: rosbags' CDR, its own keys)
publishing at 500 Hz through a `zendyn router`, every effort read back equal to Pinocchio.
No real rmw_zenoh node runs here (no ROS install); docs/ros2.md says what that leaves."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
import zenoh.ext
from conftest import CLI, until
from rosbags.typesys import Stores, get_typestore
from zendyn.actors.cli.ros2 import _ros_config
from zendyn.actors.data.transport import config_value, free_port
from zendyn.actors.ros2.rmw_zenoh import (
    ATTACHMENT_SIZE,
    JOINT_STATE,
    RIHS01,
    Attachment,
    Entity,
    data_key,
    liveliness_token,
)
from zendyn.actors.ros2.states import JointStateStream, State, StateError
from zendyn.actors.shells.ros2_live import LiveStates
from zendyn.actors.shells.run import Run, RunOptions
from zendyn.schema import NodeId, RunError, build_schema, load_robot, pinocchio_tau

ROOT = Path(__file__).resolve().parent.parent
STORE = get_typestore(Stores.ROS2_JAZZY)
STATE, HEADER, TIME = (STORE.types[t] for t in (
    "sensor_msgs/msg/JointState", "std_msgs/msg/Header", "builtin_interfaces/msg/Time"))  # fmt: skip
UR5 = load_robot("ur5")
EPOCH_NS = 1_766_400_000_123_456_789


def test_the_type_hashes_are_rosbags_own() -> None:
    for name, hash_ in RIHS01.items():
        assert STORE.hash_rihs01(name) == hash_


def test_keys_and_tokens_are_the_design_documents() -> None:
    # rmw_zenoh's design document: a talker on /chatter in domain 0
    chatter = "0/chatter/std_msgs::msg::dds_::String_/" + RIHS01["std_msgs/msg/String"]
    assert data_key(0, "/chatter", "std_msgs/msg/String") == chatter
    assert data_key(3, "/robot1/joint_states", JOINT_STATE) == (
        "3/robot1/joint_states/sensor_msgs::msg::dds_::JointState_/" + RIHS01[JOINT_STATE]
    )
    zid = "aac3178e146ba6f1fc6e6a4085e77f21"
    assert liveliness_token(0, zid, 0, "talker", "", Entity("NN", 0)) == (
        f"@ros2_lv/0/{zid}/0/0/NN/%/%/talker"
    )
    publisher = Entity("MP", 10, "/chatter", "std_msgs/msg/String")
    assert liveliness_token(0, zid, 0, "talker", "", publisher) == (
        f"@ros2_lv/0/{zid}/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/"
        f"{RIHS01['std_msgs/msg/String']}/::,10:,:,:,,"
    )
    nested = Entity("MS", 2, "/arm/joint_states", JOINT_STATE)
    token = liveliness_token(1, zid, 4, "zendyn", "/lab/cell", nested)
    assert token.startswith(f"@ros2_lv/1/{zid}/4/2/MS/%/lab%cell/zendyn/%arm%joint_states/")
    zenoh.KeyExpr(token)  # every one is a valid key expression


def test_the_attachment_is_33_bytes_of_zenoh_ext() -> None:
    gid = bytes(range(16))
    raw = Attachment(7, 1_766_400_000_000_000_001, gid).encode()
    assert len(raw) == ATTACHMENT_SIZE
    assert raw[:8] == (7).to_bytes(8, "little", signed=True)
    assert raw[8:16] == (1_766_400_000_000_000_001).to_bytes(8, "little", signed=True)
    assert raw[16] == 16 and raw[17:] == gid  # the gid: a sequence of 16 bytes
    assert Attachment.decode(raw) == Attachment(7, 1_766_400_000_000_000_001, gid)
    with pytest.raises(ValueError, match="33 bytes"):
        Attachment.decode(raw[:-1])


def _message(stamp: int, names: list[str], q: np.ndarray, dq: np.ndarray | None) -> bytes:
    header = HEADER(stamp=TIME(sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id="base")
    m = STATE(header=header, name=names, position=np.asarray(q, float),
              velocity=np.zeros(0) if dq is None else np.asarray(dq, float), effort=np.zeros(0))  # fmt: skip
    return bytes(STORE.serialize_cdr(m, STATE.__msgtype__))


@pytest.mark.parametrize("velocity", [True, False])
def test_joint_states_become_states_by_name_with_backward_differences(velocity: bool) -> None:
    rng = np.random.default_rng(4)
    order = [5, 2, 0, 4, 1, 3]  # the message's own order, with a gripper's joint the robot lacks
    names = [UR5.coordinates[i] for i in order] + ["finger"]
    stream = JointStateStream(UR5)
    stamps = EPOCH_NS + np.cumsum(rng.integers(1_900_000, 2_100_000, 5))
    q, dq = rng.normal(size=(5, 6)), rng.normal(size=(5, 6))
    got = []
    for k in range(5):
        sent_dq = np.append(dq[k][order], 9.0) if velocity else None
        got.append(stream.state(_message(int(stamps[k]), names, np.append(q[k][order], 1.0),
                                         sent_dq)))  # fmt: skip
    dt = np.diff(stamps).astype(float) * 1e-9  # from int64 ns
    want_dq = dq if velocity else np.vstack([np.zeros(6), np.diff(q, axis=0) / dt[:, None]])
    want_ddq = np.vstack([np.zeros(6), np.diff(want_dq, axis=0) / dt[:, None]])
    assert [s.stamp for s in got] == stamps.tolist()
    assert np.array_equal(np.array([s.q for s in got]), q)
    assert np.allclose(np.array([s.dq for s in got]), want_dq, rtol=1e-12, atol=0)
    assert np.allclose(np.array([s.ddq for s in got]), want_ddq, rtol=1e-12, atol=0)


def test_a_message_that_is_no_state_is_refused_by_kind_and_the_stream_goes_on() -> None:
    names = list(UR5.coordinates)
    stream = JointStateStream(UR5)
    stream.state(_message(EPOCH_NS, names, np.zeros(6), np.zeros(6)))
    bad = [
        ("joints", _message(EPOCH_NS + 1, names[:-1], np.zeros(5), np.zeros(5))),
        ("lengths", _message(EPOCH_NS + 2, names, np.zeros(5), np.zeros(6))),
        ("nan", _message(EPOCH_NS + 3, names, np.full(6, np.nan), np.zeros(6))),
        ("nan", _message(EPOCH_NS + 3, names, np.zeros(6), np.array([0, 0, 0, 0, 0, np.inf]))),
        ("stamp", _message(EPOCH_NS, names, np.zeros(6), np.zeros(6))),
        ("cdr", b"\x00\x01\x00\x00 not a joint state"),
    ]
    for kind, raw in bad:
        with pytest.raises(StateError) as err:
            stream.state(raw)
        assert err.value.kind == kind
    # finite values whose sum overflows are a state (the quick sum's check falls back)
    huge = stream.state(_message(EPOCH_NS + 1_000_000, names, np.full(6, 1e308), np.zeros(6)))
    assert huge.q.tolist() == [1e308] * 6
    after = stream.state(_message(EPOCH_NS + 2_000_000, names, np.ones(6), np.zeros(6)))
    assert after.q.tolist() == [1.0] * 6 and after.ddq.tolist() == [0.0] * 6


def _tokens(port: int) -> list[str]:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    with zenoh.open(conf) as session:
        return sorted(str(r.ok.key_expr) for r in session.liveliness().get("@ros2_lv/0/**",
                                                                           timeout=3.0) if r.ok)  # fmt: skip


def test_the_ring_of_live_states_gives_what_was_taken_round_its_end() -> None:
    """A live stream's ring: a slice is the states taken, as views inside the ring or as
    copies across its end; ticks it no longer holds (or not yet) are refused, naming them."""
    live = LiveStates(2, (3, 6), ticks=100, keep=8)
    taken = np.arange(36.0).reshape(12, 3)
    for k, row in enumerate(taken):
        live.append(State(k, row[:2], row[1:], row[::2]), float(k))
    for start, stop in ((5, 7), (6, 10), (4, 12), (11, 12)):
        q, dq, ddq, fext = live.slice(start, stop)
        assert np.array_equal(q, taken[start:stop, :2]) and np.array_equal(
            dq, taken[start:stop, 1:]
        )
        assert np.array_equal(ddq, taken[start:stop, ::2]) and fext.shape == (stop - start, 3, 6)
    with pytest.raises(RunError, match=r"ticks 3\.\.5 are not held \(the ring has 4\.\.12\)"):
        live.slice(3, 5)
    with pytest.raises(RunError, match=r"ticks 11\.\.13 are not held"):
        live.slice(11, 13)


@pytest.mark.parametrize(
    "rate, window, workers",
    [(500, 8, "2"), (20_000, 1, "2"), (20_000, 1, "in-process")],
    ids=["500Hz", "burst", "burst-in-process"],
)
def test_a_live_topic_through_a_router_is_answered_equal_to_pinocchio(
    tmp_path: Path, rate: int, window: int, workers: str
) -> None:
    """Each message answered once, in order, equal to Pinocchio: at 500 Hz, and in a burst
    that outruns one batch in flight, whose waiting messages go out gathered in batches
    (with the worker a thread, once the source's thread that computes each state falls
    behind, the run's thread gathers them)."""
    port = free_port()
    router = subprocess.Popen([*CLI, "router", "--listen", f"tcp/127.0.0.1:{port}",
                               "--seconds", "240"], stdout=subprocess.PIPE, text=True)  # fmt: skip
    ticks = 400
    try:
        assert router.stdout is not None and router.stdout.readline().startswith("zendyn router")
        run = subprocess.Popen(
            [*CLI, "run", "--robot", "ur5", "--sources", "ros2", "--connect",
             f"tcp/127.0.0.1:{port}", "--ticks", str(ticks), "--window", str(window),
             "--json", str(tmp_path / "run.json"),
             *(["--workers", "1", "--in-process"] if workers == "in-process"
               else ["--workers", workers])],
            stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert run.stdout is not None and "answering /joint_states" in run.stdout.readline()
        tokens: list[str] = []

        def declared() -> bool:  # the tokens reach the router a moment after one another
            tokens[:] = _tokens(port)
            return {t.split("/")[5] for t in tokens if "/zendyn" in t} == {"NN", "MS", "MP"}

        until(declared, "the node's, subscriber's and publisher's tokens at the router", 10.0)
        talk = tmp_path / "talk.json"
        subprocess.run(
            [sys.executable, str(ROOT / "benchmarks" / "ros2_talker.py"), "--connect",
             f"tcp/127.0.0.1:{port}", "--joints", ",".join(UR5.coordinates), "--rate",
             str(rate), "--count", str(ticks), "--extra", "--out", str(talk)],
            check=True, timeout=120,
        )  # fmt: skip
        assert run.wait(timeout=60) == 0
    finally:
        for proc in (router, *([run] if "run" in locals() else [])):
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    summary = json.loads((tmp_path / "run.json").read_text())
    assert summary["answered"] == ticks and summary["received"] == ticks + 4
    assert summary["skipped"] == {"type": 1, "joints": 1, "nan": 1, "cdr": 1}
    assert summary["batches"] <= ticks
    if rate > 1000:  # a message per 50 µs: they wait while the one batch in flight is computed
        assert summary["batches"] < ticks / 2, summary
    talked = json.loads(talk.read_text())
    assert talked["sent"] == ticks and talked["answered"] == ticks
    replies = talked["replies"]
    assert [r["attachment"]["seq"] for r in replies] == list(range(1, ticks + 1))
    assert {r["attachment"]["size"] for r in replies} == {33}
    assert all(r["names"] == list(UR5.coordinates) for r in replies)
    stamps = np.array([s["stamp"] for s in talked["states"]], dtype=np.int64)
    assert [r["stamp"] for r in replies] == stamps.tolist()
    q = np.array([s["q"] for s in talked["states"]])
    dq = np.array([s["dq"] for s in talked["states"]])
    dt = np.diff(stamps).astype(float) * 1e-9
    ddq = np.vstack([np.zeros(6), np.diff(dq, axis=0) / dt[:, None]])
    assert np.array_equal(np.array([r["position"] for r in replies]), q)
    ref = pinocchio_tau(build_schema(UR5), q, dq, ddq)
    tau = np.array([r["effort"] for r in replies])
    assert np.max(np.abs(tau - ref) / np.maximum(1, np.abs(ref))) <= 1e-9


def test_a_stopped_bridge_counts_what_it_did_not_send_and_exits_0(tmp_path: Path) -> None:
    port = free_port()
    router = subprocess.Popen([*CLI, "router", "--listen", f"tcp/127.0.0.1:{port}",
                               "--seconds", "120"], stdout=subprocess.PIPE, text=True)  # fmt: skip
    procs = [router]
    try:
        assert router.stdout is not None and router.stdout.readline().startswith("zendyn router")
        run = subprocess.Popen(
            [*CLI, "run", "--robot", "ur5", "--sources", "ros2", "--connect",
             f"tcp/127.0.0.1:{port}", "--workers", "1", "--in-process",  # its worker a thread
             "--json", str(tmp_path / "run.json")],
            stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        procs.append(run)
        assert run.stdout is not None and "answering /joint_states" in run.stdout.readline()
        talker = subprocess.Popen(
            [sys.executable, str(ROOT / "benchmarks" / "ros2_talker.py"), "--connect",
             f"tcp/127.0.0.1:{port}", "--joints", ",".join(UR5.coordinates), "--rate", "500",
             "--count", "5000", "--out", str(tmp_path / "talk.json")],
        )  # fmt: skip
        procs.append(talker)
        deadline = time.monotonic() + 60
        while not _answered(port) and time.monotonic() < deadline:
            time.sleep(0.2)  # the stream is under way: the stop comes in the middle of it
        run.send_signal(signal.SIGTERM)
        assert run.wait(timeout=60) == 0
    finally:
        for proc in reversed(procs):
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    summary = json.loads((tmp_path / "run.json").read_text())
    assert 0 < summary["answered"] < 5000 and summary["skipped"] == {}
    assert summary["answered"] + summary["stopped"] == summary["received"], summary


def _answered(port: int) -> bool:
    """Whether an effort has come back on the router at `port` (a session of its own)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    got = threading.Event()
    with zenoh.open(conf) as session:
        sub = session.declare_subscriber("0/zendyn/joint_effort/**", lambda _s: got.set())
        got.wait(1.0)
        sub.undeclare()
    return got.is_set()


def test_a_failure_in_the_source_s_thread_is_raised_in_the_run_s() -> None:
    """In-process, a live state is computed in its source's thread: a run's failure there
    (here a source that tells of states it does not hold) is raised where the run is served,
    after what was answered before it."""
    schema = build_schema(UR5)
    # no batch driven again within the test (that would raise it in the run's thread too)
    options = RunOptions(workers=1, in_process=True, live=True, batch=4, window=2,
                         expire_after=60.0, stall_timeout=8.0)  # fmt: skip
    answered: list[int] = []
    with Run(schema, options) as run:
        states = LiveStates(UR5.n, schema.node(NodeId("fext")).shape, 100, keep=64)

        def feed() -> None:
            for k in range(5):
                run.arrived(states.append(State(k, np.zeros(6), np.zeros(6), np.zeros(6)), 0.0))
                time.sleep(0.05)
            run.arrived(states.count + 3)  # three states it never took

        feeder = threading.Thread(target=feed)
        deadline = time.monotonic() + 30
        feeder.start()
        with pytest.raises(RunError, match=r"ticks 5\.\.8 are not held"):
            run.answer_live(states, lambda first, tau: answered.append(first),
                            lambda: time.monotonic() > deadline)  # fmt: skip
        feeder.join(timeout=30)
    assert answered == [0, 1, 2, 3, 4]


def test_the_ros_2_session_shares_no_memory_unless_its_config_says(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The bridge's ROS 2 session may serve for days: without shared memory, it maps no
    publisher's pool (eclipse-zenoh/zenoh#2787); the file ZENOH_SESSION_CONFIG_URI names
    is taken as it is."""
    monkeypatch.delenv("ZENOH_SESSION_CONFIG_URI", raising=False)
    assert config_value(_ros_config([]), "transport/shared_memory/enabled") is False
    own = tmp_path / "ros.json5"
    own.write_text('{mode: "peer", transport: {shared_memory: {enabled: true}}}')
    monkeypatch.setenv("ZENOH_SESSION_CONFIG_URI", str(own))
    assert config_value(_ros_config([]), "transport/shared_memory/enabled") is True
