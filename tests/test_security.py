"""The secured deployment: the shipped deploy/ configs with test certificates, a router with
TLS + mTLS, user/password authentication and the access control `zendyn acl` generates.
All on loopback; real router, real workers, real refused sessions."""

from __future__ import annotations

import contextlib
import json
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh
from conftest import CLI
from zendyn.actors.data.keys import RunKeys
from zendyn.actors.data.transport import connect_args, free_port
from zendyn.actors.data.wire import encode
from zendyn.deploy.secure import secured_folder
from zendyn.schema import build_schema, load_robot


@contextlib.contextmanager
def _router(root: Path, endpoint: str, connect: tuple[str, ...] = ()) -> Iterator[None]:
    """The secured router on `endpoint`, meshed with the routers at `connect`."""
    router = subprocess.Popen(
        [*CLI, "router", "--config", str(root / "router.json5"), "--listen", endpoint,
         "--acl", str(root / "acl.json"), *connect_args(connect)],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert router.stdout is not None
        assert router.stdout.readline().startswith("zendyn router")
        yield
    finally:
        router.terminate()
        router.wait(timeout=10)


@pytest.fixture(scope="module")
def secured(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, str]]:
    """(folder with the configs, router endpoint): deploy/zenoh/* pointed at test files."""
    root = secured_folder(tmp_path_factory.mktemp("secured"), build_schema(load_robot("ur5")))
    endpoint = f"tls/127.0.0.1:{free_port()}"
    with _router(root, endpoint):
        yield root, endpoint


def _session(root: Path, role: str, endpoint: str) -> zenoh.Session:
    conf = zenoh.Config.from_file(str(root / f"{role}.json5"))
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return zenoh.open(conf)


@pytest.mark.parametrize("routers", [1, 2])
def test_roles_may_put_only_on_their_keys(secured: tuple[Path, str], routers: int) -> None:
    """What reaches a listener (the driver's role may listen to everything): the source's
    and a worker's own puts do; a dashboard's put, or a worker's on an input, do not. With
    two meshed routers (the same files), the listener on one and the others on the second:
    the mesh carries what is allowed, and the second router refuses the rest."""
    root, endpoint = secured
    second = f"tls/127.0.0.1:{free_port()}" if routers == 2 else endpoint
    got: list[tuple[str, bytes]] = []
    roles = {
        "driver": "driver",
        "worker": "workers/w0",
        "source": "source",
        "dashboard": "dashboard",
    }
    with contextlib.ExitStack() as stack:
        if routers == 2:
            stack.enter_context(_router(root, second, connect=(endpoint,)))
        sessions = {
            r: _session(root, config, endpoint if r == "driver" else second)
            for r, config in roles.items()
        }
        stack.callback(lambda: [s.close() for s in sessions.values()])
        for key in ("zendyn/probe/q", "zendyn/probe/@link/w0/sink", "zendyn/probe/A/1"):
            sessions["driver"].declare_subscriber(
                key, lambda s: got.append((str(s.key_expr), s.payload.to_bytes()))
            )
        time.sleep(1.0)
        puts = [
            ("source", "zendyn/probe/q"),  # allowed
            ("worker", "zendyn/probe/@link/w0/sink"),  # allowed
            ("worker", "zendyn/probe/A/1"),  # allowed: a computed node
            ("worker", "zendyn/probe/q"),  # denied: workers never publish inputs
            ("dashboard", "zendyn/probe/q"),  # denied: a dashboard only listens
            ("dashboard", "zendyn/probe/@link/w0/sink"),
            ("dashboard", "zendyn/probe/A/1"),
        ]
        for role, key in puts:
            sessions[role].put(key, role.encode())
        time.sleep(1.0)
    assert sorted(got) == sorted(
        [
            ("zendyn/probe/q", b"source"),
            ("zendyn/probe/@link/w0/sink", b"worker"),
            ("zendyn/probe/A/1", b"worker"),
        ]
    )


def test_a_secured_run_stays_correct_under_a_rogue_session(
    secured: tuple[Path, str], tmp_path: Path
) -> None:
    """A run through the secured router, each worker with its own identity, while a
    connected session with dashboard rights (and one as worker w0, on the inputs) floods
    the run's keys with well-formed, wrong frames: every put is denied, so no result
    changes and nothing is even seen."""
    root, endpoint = secured
    out = tmp_path / "summary.json"
    run = subprocess.Popen([
        *CLI, "run", "--run", "sec1", "--robot", "ur5", "--ticks", "600", "--batch", "1",
        "--window", "4", "--config", str(root / "driver.json5"),
        "--worker-config", str(root / "workers" / "{worker}.json5"), "--connect", endpoint,
        "--json", str(out), "--quiet",
    ])  # fmt: skip
    rogues = [_session(root, "dashboard", endpoint), _session(root, "workers/w0", endpoint)]
    wrong = np.full((1, 6), 1e6)
    sent = 0

    def flood() -> None:
        nonlocal sent
        deadline = time.monotonic() + 120
        while run.poll() is None and time.monotonic() < deadline and sent < 20_000:
            first = sent % 600
            for kind in ("q", "dq", "ddq"):
                rogues[sent % 2].put(f"zendyn/sec1/{kind}", encode("sec1", first, wrong))
            rogues[0].put("zendyn/sec1/@link/w2/sink", encode("sec1", first, wrong))
            rogues[0].put("zendyn/sec1/QD/1", encode("sec1", first, wrong[:, 0]))
            sent += 1
            time.sleep(0.002)

    thread = threading.Thread(target=flood)
    thread.start()
    try:
        assert run.wait(timeout=240) == 0
    finally:
        thread.join()
        for s in rogues:
            s.close()
    s = json.loads(out.read_text())
    assert sent > 50  # the rogues were connected and busy during the run
    assert s["completed"] == 600 and s["max_abs_diff_pinocchio"] <= 1e-9
    assert s["malformed_payloads"] == 0 and s["duplicates_suppressed"] == 0


def test_a_worker_may_put_only_its_own_links_and_control_keys(secured: tuple[Path, str]) -> None:
    """Per-worker identities: w1 cannot speak for w0 (its links, the sink's link from w0)
    nor for the driver (@placement, @stop); what it may put, its own links and ready
    message and a computed node, reaches a driver-role subscriber."""
    root, endpoint = secured
    got: list[str] = []
    driver = _session(root, "driver", endpoint)
    w1 = _session(root, "workers/w1", endpoint)
    try:
        for expr in ("zendyn/probe/**", *RunKeys("probe").control()):  # `**` skips @ chunks
            driver.declare_subscriber(expr, lambda s: got.append(str(s.key_expr)))
        time.sleep(1.0)
        denied = ["@link/w0/w2", "@link/w0/sink", "@placement", "@stop", "@ready/w0", "q"]
        allowed = ["@link/w1/w2", "@link/w1/sink", "@ready/w1", "A/1"]
        for key in denied + allowed:
            w1.put(f"zendyn/probe/{key}", b"w1")
        time.sleep(1.0)
    finally:
        w1.close()
        driver.close()
    assert sorted(got) == sorted(f"zendyn/probe/{key}" for key in allowed)


def _refused(root: Path, endpoint: str, config: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*CLI, "worker", "--run", "sec2", "--config", str(root / config), "--connect", endpoint,
         "--cfg", "connect/timeout_ms:3000"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip


def test_a_peer_without_a_certificate_is_refused(secured: tuple[Path, str]) -> None:
    root, endpoint = secured
    assert "connect_certificate" not in (root / "none.json5").read_text()
    done = _refused(root, endpoint, "none.json5")
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and f"cannot connect to {endpoint}" in done.stderr
    assert "certificates" in done.stderr and "password" in done.stderr


def test_a_wrong_password_is_refused(secured: tuple[Path, str]) -> None:
    root, endpoint = secured
    text = (root / "worker.json5").read_text().replace("change-me-worker", "guess")
    (root / "badpw.json5").write_text(text)
    done = _refused(root, endpoint, "badpw.json5")
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "password" in done.stderr
    # and the right one gets in: the refusal was the password's, not the set-up's
    with _session(root, "worker", endpoint) as session:
        assert session.zid()
