"""The transport defaults: loopback peers, a client of another host when only told to
connect there, and waiting processes that say what they see."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from conftest import CLI, until
from zendyn.actors.data.bus import LocalBus, Message, ZenohBus
from zendyn.actors.data.keys import RunKeys
from zendyn.actors.data.shared_memory import MIN_SHARED_BYTES
from zendyn.actors.data.transport import (
    DATA_QUEUE_BATCHES,
    RECONNECT,
    ZENOH_SHARED_MEMORY,
    config_value,
    describe_transport,
    is_loopback,
    loopback_endpoint,
    open_session,
    zenoh_config,
)


@pytest.mark.parametrize(
    ("endpoint", "loopback"),
    [
        ("tcp/127.0.0.1:7447", True),
        ("tcp/127.3.2.1:7447", True),
        ("tcp/[::1]:7447", True),
        ("tcp/localhost:7447", True),
        ("tls/127.0.0.1:7447?iface=lo", True),
        ("tcp/10.77.0.1:7447", False),
        ("tcp/[fd00::1]:7447", False),
    ],
)
def test_loopback_endpoints_are_told_apart(endpoint: str, loopback: bool) -> None:
    assert is_loopback(endpoint) is loopback


def test_connecting_only_to_another_host_makes_a_client() -> None:
    conf = zenoh_config(connect=["tcp/10.77.0.1:7447"])
    assert config_value(conf, "mode") == "client"
    assert describe_transport(conf) == "mode client, connecting to tcp/10.77.0.1:7447"


@pytest.mark.parametrize(
    "kwargs",
    [
        {"connect": ["tcp/127.0.0.1:7447"]},  # the local default: a peer on loopback
        {"connect": ["tcp/10.77.0.1:7447"], "listen": ["tcp/10.77.0.2:0"]},  # direct peers
        {"connect": ["tcp/10.77.0.1:7447"], "mode": "peer"},
        {},
    ],
)
def test_peer_mode_stays_where_asked_or_local(kwargs: dict) -> None:
    assert config_value(zenoh_config(**kwargs), "mode") == "peer"


def test_a_driver_waiting_for_workers_says_what_it_sees() -> None:
    done = subprocess.run(
        [*CLI, "run", "--run", "wait1", "--workers", "0", "--expect-workers", "2",
         "--startup-timeout", "6.5"],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    waiting = [ln for ln in lines if ln.startswith("run wait1: waiting for 2 workers")]
    assert waiting, done.stderr
    for line in [*waiting, lines[-1]]:
        assert "0 announced" in line and "mode peer, listening on tcp/127.0.0.1:" in line
        assert "zendyn worker --run wait1" in line
    assert lines[-1].startswith("zendyn: error: run wait1: timed out after 6 s waiting for")


def test_a_worker_waiting_for_its_run_says_what_it_sees() -> None:
    endpoint = loopback_endpoint()
    done = subprocess.run(
        [*CLI, "worker", "--run", "nobody1", "--id", "wq", "--listen", endpoint,
         "--startup-timeout", "6.5"],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert any(
        ln.startswith("zendyn.worker: worker wq: waiting for run nobody1: no answer on")
        and "zendyn run --run nobody1" in ln
        for ln in lines
    ), done.stderr
    assert f"(mode peer, listening on {endpoint}, connecting to nothing)" in lines[-1]
    assert "the run's driver not seen (no token); linked to 0 Zenoh peer(s)" in lines[-1]


def test_a_worker_says_when_its_driver_is_seen_but_does_not_answer() -> None:
    """A driver's token with no description behind it (a route broken one way) is told
    apart from a driver not yet up: the worker's line says it sees the token."""
    endpoint = loopback_endpoint()
    worker = subprocess.Popen(
        [*CLI, "worker", "--run", "mute1", "--id", "wq", "--listen", endpoint,
         "--startup-timeout", "6.5"],
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        with open_session(zenoh_config(connect=[endpoint])) as s:
            token = s.liveliness().declare_token(RunKeys("mute1").driver)
            _, err = worker.communicate(timeout=60)
            token.undeclare()
    finally:
        if worker.poll() is None:
            worker.kill()
            worker.wait()
    assert worker.returncode == 2, err
    last = err.strip().splitlines()[-1]
    assert "the run's driver seen (its token is up) but does not answer" in last, err
    assert "linked to 1 Zenoh peer(s)" in last, err


_RX_THREADS = """
import collections, os, time
from zendyn.actors.data.transport import loopback_endpoint, open_session, zenoh_config
endpoint = loopback_endpoint()
with open_session(zenoh_config(listen=[endpoint])), open_session(zenoh_config(connect=[endpoint])):
    counts = []
    for _ in range(100):  # the rx threads start with the first link: up to 10 s, until steady
        time.sleep(0.1)
        names = [open(f"/proc/self/task/{t}/comm").read() for t in os.listdir("/proc/self/task")]
        counts.append(sum(n.startswith("rx-") for n in names))
        if len(counts) >= 5 and counts[-1] and len(set(counts[-5:])) == 1:
            break
    print(counts[-1], sum(n.startswith(("acc-", "app-")) for n in names))
"""


@pytest.mark.parametrize(
    ("runtime", "threads", "others"), [(None, 8, False), ("(rx: (worker_threads: 3))", 3, True)]
)
def test_links_are_read_on_eight_threads_unless_the_process_says(
    runtime: str | None, threads: int, others: bool
) -> None:
    """A closing transport holds an rx thread ~10 s in Zenoh 1.10: 2 (its default) let a host
    cut off with two workers stall every other link; the sockets' readiness is watched on
    those threads too (no "acc" or "app" thread to hop through); a user's ZENOH_RUNTIME is
    kept."""
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    env |= {"ZENOH_RUNTIME": runtime} if runtime else {}
    done = subprocess.run([sys.executable, "-c", _RX_THREADS], env=env, capture_output=True,
                          text=True, timeout=60)  # fmt: skip
    assert done.returncode == 0, done.stderr
    rx, acc_app = map(int, done.stdout.split())
    assert bool(acc_app) == others
    if others:  # nothing handed over to rx: its worker threads alone
        assert rx == threads
    else:  # and the blocking threads of the runtimes handed over, named alike (1 or 2 here)
        assert rx >= threads


def test_sessions_dial_a_lost_router_again_soon_unless_the_file_says(tmp_path) -> None:
    """Zenoh's own back-off (1 s doubling to 4 s) would leave a restarted router unseen
    for seconds; a config file's own `connect/retry` is kept."""
    assert config_value(zenoh_config(connect=["tcp/10.77.0.1:7447"]), "connect/retry") == RECONNECT
    own = {"period_init_ms": 2000, "period_max_ms": 8000, "period_increase_factor": 2}
    path = tmp_path / "zenoh.json5"
    path.write_text(json.dumps({"mode": "client", "connect": {"retry": own}}))
    assert config_value(zenoh_config(config=path), "connect/retry") == own


def test_a_router_listens_without_waiting_for_scouting() -> None:
    """Zenoh's 500 ms scouting delay held every router start (and restart) that long."""
    router = zenoh_config(mode="router", listen=["tcp/127.0.0.1:0"])
    assert config_value(router, "scouting/delay") == 0
    assert config_value(zenoh_config(), "scouting/delay") is None  # peers: Zenoh's own


def test_a_client_comes_back_to_its_restarted_router() -> None:
    """The router goes and a new one listens on its port: the client's token is seen again."""
    endpoint = loopback_endpoint()
    router = open_session(zenoh_config(mode="router", listen=[endpoint]))
    client = open_session(zenoh_config(mode="client", connect=[endpoint]))
    token = client.liveliness().declare_token("zendyn/test/back")
    try:
        router.close()
        time.sleep(0.3)
        router = open_session(zenoh_config(mode="router", listen=[endpoint]))
        deadline = time.monotonic() + 15
        while not list(router.liveliness().get("zendyn/test/back", timeout=1.0)):
            assert time.monotonic() < deadline, "the client never came back"
            time.sleep(0.05)
    finally:
        token.undeclare()
        client.close()
        router.close()


@pytest.mark.parametrize(
    "path",
    sorted((Path(__file__).parents[1] / "deploy" / "zenoh").glob("*.json5")),
    ids=lambda p: p.name,
)
def test_the_shipped_configs_dial_again_as_zendyn_does(path: Path) -> None:
    """deploy/zenoh/*.json5 set the back-off and the data queue themselves, as zendyn's own
    sessions (for zenohd and other tools too), and no Zenoh use of shared memory: none at all
    (a lab's processes live long, on hosts of their own), where zendyn's sessions use it for
    their large frames to workers only."""
    conf = zenoh.Config.from_file(str(path))
    own = zenoh_config()
    assert config_value(conf, "connect/retry") == RECONNECT
    key = "transport/link/tx/queue/size/data"
    assert config_value(conf, key) == config_value(own, key) == DATA_QUEUE_BATCHES
    assert config_value(conf, "transport/shared_memory/enabled") is False
    optimization = "transport/shared_memory/transport_optimization/enabled"
    assert config_value(own, optimization) is ZENOH_SHARED_MEMORY is False


def test_a_local_bus_hands_frames_over_in_the_publisher_s_thread_after_its_turn() -> None:
    """`LocalBus`: this session's subscribers get a link's frame once, in the publisher's
    thread, after it let go of its turn (a subscriber may take the same lock); another
    session gets it once through Zenoh; a failing subscriber stops no other."""
    endpoint = loopback_endpoint()
    here = open_session(zenoh_config(listen=[endpoint]))
    there = open_session(zenoh_config(connect=[endpoint]))
    try:
        bus, lock = LocalBus(here), threading.Lock()
        got: list[tuple[str, bytes, bytes | None, int, bool]] = []

        def take(m: Message) -> None:
            with bus.held(lock):  # the publisher's turn is over by now, or this would hang
                got.append((m.key, m.payload, m.tag, threading.get_ident(), lock.locked()))

        def fail(m: Message) -> None:
            raise RuntimeError(m.key)

        subs = [bus.subscribe("zd/t/link/*", fail), bus.subscribe("zd/t/link/*", take)]
        far: list[bytes] = []
        far_sub = there.declare_subscriber("zd/t/link/*", lambda s: far.append(bytes(s.payload)))
        link = bus.publisher("zd/t/link/a")
        until(lambda: link._remote, "the other session's subscriber seen")  # type: ignore[attr-defined]
        with bus.held(lock):
            link.put(b"one", b"7")
            assert got == []  # not while the turn is held
        link.put(b"two")  # no turn held: at once
        me = threading.get_ident()
        assert got == [
            ("zd/t/link/a", b"one", b"7", me, True),
            ("zd/t/link/a", b"two", None, me, True),
        ]
        # a turn left by an exception hands nothing over: the frame waits for the next turn
        with pytest.raises(ValueError), bus.held(lock):
            link.put(b"late")
            raise ValueError
        assert len(got) == 2 and not lock.locked()
        with bus.held(lock):
            pass
        assert [g[1] for g in got] == [b"one", b"two", b"late"]
        until(lambda: len(far) == 3, "the three frames at the other session")
        time.sleep(0.2)
        assert (
            far == [b"one", b"two", b"late"] and len(got) == 3
        )  # once each, never through Zenoh here
        for sub in subs:
            sub.undeclare()
        link.put(b"three")
        assert len(got) == 3
        far_sub.undeclare()
        link.undeclare()
    finally:
        there.close()
        here.close()


@pytest.mark.parametrize("shares", [True, False], ids=["sharing", "copying"])
def test_a_shared_link_s_large_frame_reaches_a_session_with_or_without_shared_memory(
    shares: bool,
) -> None:
    """A link's frame put in this process's pool (data/shared_memory.py) arrives whole in a
    session that shares memory and in one that does not (Zenoh copies it for that one); a
    small frame and an unshared link's are put as they are."""
    endpoint = loopback_endpoint()
    off = [] if shares else ["transport/shared_memory/enabled:false"]
    here = open_session(zenoh_config(listen=[endpoint]))
    there = open_session(zenoh_config(connect=[endpoint], cfg=off))
    got: list[bytes] = []
    try:
        sub = there.declare_subscriber("zendyn/t/**", lambda s: got.append(s.payload.to_bytes()))
        bus = ZenohBus(here, shares=True)
        shared, plain = bus.publisher("zendyn/t/a", shared=True), bus.publisher("zendyn/t/b")
        time.sleep(0.5)  # the subscriber's declaration reaches this session
        frames = [os.urandom(MIN_SHARED_BYTES * 4), os.urandom(1000), os.urandom(MIN_SHARED_BYTES)]
        for frame in frames:
            shared.put(frame)
        plain.put(frames[0])
        until(lambda: len(got) == 4, "the four frames", 10.0)
        assert got == [*frames, frames[0]]
        sub.undeclare()
    finally:
        there.close()
        here.close()


def test_without_room_in_dev_shm_large_frames_are_copied(tmp_path: Path) -> None:
    """A /dev/shm too small for a pool (a container's 64 MiB default holds one): the first
    large frame logs one warning and goes as it is, and so do the ones after."""
    if shutil.which("unshare") is None:
        pytest.skip("needs unshare (util-linux) for a mount namespace")
    script = (
        "from zendyn.actors.data.shared_memory import in_shared_memory\n"
        "frame = bytes(1 << 20)\n"
        "print(all(in_shared_memory(frame) is frame for _ in range(3)))\n"
    )
    user = [] if os.geteuid() == 0 else ["--map-root-user"]
    inside = 'mount -t tmpfs -o size=32m tmpfs /dev/shm && exec "$@"'
    done = subprocess.run(
        ["unshare", "--mount", *user, "--", "sh", "-c", inside, "sh", sys.executable, "-c", script],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    if done.returncode and "mount" in done.stderr:
        pytest.skip(f"no mount namespace here: {done.stderr.strip()}")
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["True"]
    warnings = [line for line in done.stderr.splitlines() if "no shared memory" in line]
    assert len(warnings) == 1, done.stderr


def test_a_router_maps_no_pool_of_the_frames_it_routes() -> None:
    """A `zendyn router` lives long: a shared link's large frames between two of its clients
    reach it as copies (its shared memory is off), so it maps and locks no client's pool
    (eclipse-zenoh/zenoh#2787), and they arrive whole."""
    endpoint = loopback_endpoint()
    router = subprocess.Popen([*CLI, "router", "--listen", endpoint], stdout=subprocess.PIPE,
                              text=True)  # fmt: skip
    sender = receiver = None
    try:
        assert router.stdout is not None and router.stdout.readline().startswith("zendyn router")
        sender = open_session(zenoh_config(mode="client", connect=[endpoint]))
        receiver = open_session(zenoh_config(mode="client", connect=[endpoint]))
        got: list[bytes] = []
        sub = receiver.declare_subscriber("zendyn/r/x", lambda s: got.append(s.payload.to_bytes()))
        link = ZenohBus(sender, shares=True).publisher("zendyn/r/x", shared=True)
        time.sleep(0.5)
        frame = os.urandom(MIN_SHARED_BYTES * 8)
        for _ in range(3):
            link.put(frame)
        until(lambda: len(got) == 3, "the three frames", 10.0)
        assert got == [frame] * 3
        maps = Path(f"/proc/{router.pid}/maps").read_text()
        assert ".zenoh" not in maps, "the router maps shared memory"
        sub.undeclare()
    finally:
        for session in (receiver, sender):
            if session is not None:
                session.close()
        router.terminate()
        router.wait(timeout=15)
