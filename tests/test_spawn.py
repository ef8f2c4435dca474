"""`zendyn spawn` against a real sshd on loopback (Debian's openssh-server, a host key and
a client key made by the test): router and workers started over SSH, announced, used by a
run, and stopped, by the spawn itself or by `--stop`."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import CLI, need, zendyn_json
from zendyn.actors.data.transport import free_port
from zendyn.deploy.secure import secured_folder
from zendyn.schema import build_schema, load_robot

SSHD = "/usr/sbin/sshd"
pytestmark = pytest.mark.skipif(os.geteuid() != 0, reason="the test sshd runs as root")


@pytest.fixture(scope="module")
def sshd(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, int]]:
    """(folder with the client key, port) of an sshd on 127.0.0.1 that takes that key."""
    need(SSHD, "openssh-server")
    need("ssh", "openssh-client")
    root = tmp_path_factory.mktemp("sshd")
    for name in ("host_key", "client_key"):
        subprocess.run(["ssh-keygen", "-q", "-t", "ed25519", "-N", "", "-f", str(root / name)],
                       check=True)  # fmt: skip
    shutil.copy(root / "client_key.pub", root / "authorized_keys")
    port = free_port()
    (root / "sshd_config").write_text(
        f"Port {port}\nListenAddress 127.0.0.1\nHostKey {root}/host_key\n"
        f"AuthorizedKeysFile {root}/authorized_keys\nPidFile {root}/sshd.pid\n"
        "PermitRootLogin prohibit-password\nPasswordAuthentication no\n"
        "KbdInteractiveAuthentication no\nUsePAM no\nStrictModes no\n"
    )
    Path("/run/sshd").mkdir(exist_ok=True)
    proc = subprocess.Popen([SSHD, "-D", "-e", "-f", str(root / "sshd_config")],
                            stderr=open(root / "sshd.log", "w"))  # noqa: SIM115  # fmt: skip
    try:
        deadline = time.monotonic() + 20
        while socket.socket().connect_ex(("127.0.0.1", port)) != 0:
            assert proc.poll() is None and time.monotonic() < deadline, (
                root / "sshd.log"
            ).read_text()
            time.sleep(0.1)
        yield root, port
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def _inventory(
    root: Path,
    port: int,
    router_port: int,
    ssh_port: int | None = None,
    secured: Path | None = None,
    second_router: int | None = None,
) -> Path:
    """Two hosts (lab1: the router and a worker; lab2: two workers) on this sshd; with
    `secured` (a `secured_folder`), TLS, access control and a config per worker; with
    `second_router` (a port), a second router on lab2 meshed with the first, which the
    workers dial first."""
    scheme = "tls" if secured else "tcp"
    ep = f"{scheme}/127.0.0.1:{router_port}"
    router = f'config = "{secured}/router.json5"\nacl = "{secured}/acl.json"' if secured else ""
    worker = f'config = "{secured}/workers/{{worker}}.json5"' if secured else ""
    worker += '\nallow_extension = ["lab_kinds"]' if secured else ""
    tables = f'[[router]]\nhost = "lab1"\nlisten = ["{ep}"]\n{router}\n'
    connect = f'["{ep}"]'
    if second_router is not None:
        ep2 = f"{scheme}/127.0.0.1:{second_router}"
        tables += f'\n[[router]]\nhost = "lab2"\nlisten = ["{ep2}"]\nconnect = ["{ep}"]\n{router}\n'
        connect = f'["{ep2}", "{ep}"]'
    text = f"""
{tables if second_router is not None else tables.replace("[[router]]", "[router]")}
[defaults]
user = "root"
address = "127.0.0.1"
port = {ssh_port or port}
identity = "{root}/client_key"
python = "{sys.executable}"
connect = {connect}
log_dir = "{root}"
ssh_options = ["StrictHostKeyChecking=no", "UserKnownHostsFile={root}/known_hosts"]
{worker}

[[hosts]]
name = "lab1"
workers = 1

[[hosts]]
name = "lab2"
workers = 2
"""
    path = root / f"hosts-{router_port}.toml"
    path.write_text(text)
    return path


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except FileNotFoundError:
        return False


def _wait_gone(pids: list[int], seconds: float = 15) -> list[int]:
    deadline = time.monotonic() + seconds
    while (left := [p for p in pids if _alive(p)]) and time.monotonic() < deadline:
        time.sleep(0.1)
    return left


def test_spawn_starts_a_lab_a_run_uses_it_and_it_stops_itself(sshd: tuple[Path, int]) -> None:
    root, port = sshd
    router_port = free_port()
    inventory = _inventory(root, port, router_port)
    spawner = subprocess.Popen([*CLI, "spawn", "--hosts", str(inventory), "--run", "sp1"],
                               stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert spawner.stdout is not None
        line = spawner.stdout.readline()
        assert line.startswith(
            "spawned run sp1: 3 workers announced (lab1-w0, lab2-w0, lab2-w1)"
        ), line
        started = json.loads((root / ".spawn-sp1.json").read_text())
        assert sorted(e["what"] for e in started) == ["lab1-w0", "lab2-w0", "lab2-w1", "router"]
        pids = [int(e["pid"]) for e in started]
        assert all(_alive(p) for p in pids)
        s = zendyn_json("run", "--run", "sp1", "--workers", "0", "--expect-workers", "3",
                        "--connect", f"tcp/127.0.0.1:{router_port}", "--ticks", "300", "--json", "-")  # fmt: skip
        assert s["completed"] == 300 and s["max_abs_diff_pinocchio"] <= 1e-9
        assert sorted(w["host"] for w in s["workers"]) == ["lab1", "lab2", "lab2"]
        # the run is over, its workers leave, and the spawn stops the rest (the router)
        assert spawner.wait(timeout=60) == 0
        assert "stopped 4 processes" in spawner.stdout.read()
    finally:
        if spawner.poll() is None:
            spawner.terminate()
            spawner.wait(timeout=30)
    assert _wait_gone(pids) == []
    assert not (root / ".spawn-sp1.json").exists()


def test_spawn_hands_each_worker_its_identity(sshd: tuple[Path, int]) -> None:
    """A secured lab: each spawned worker connects with its own certificate and user (the
    inventory's config `.../workers/{worker}.json5`), and the router's per-worker access
    control lets each put only its own links: the run completes only if every worker got
    its own identity. The inventory's allowed extension modules reach each worker too.
    Two routers with the same files: the workers dial the second, the driver the first,
    so every message crosses the mesh, each router checking it against the same ACL."""
    root, port = sshd
    ids = ("lab1-w0", "lab2-w0", "lab2-w1")
    folder = secured_folder(root / "secured", build_schema(load_robot("ur5")), ids)
    router_port = free_port()
    inventory = _inventory(root, port, router_port, secured=folder, second_router=free_port())
    tls = ["--connect", f"tls/127.0.0.1:{router_port}"]
    spawner = subprocess.Popen(
        [*CLI, "spawn", "--hosts", str(inventory), "--run", "sp3", "--config", str(folder / "dashboard.json5"), *tls],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert spawner.stdout is not None
        line = spawner.stdout.readline()
        assert line.startswith("spawned run sp3: 3 workers announced"), line
        started = json.loads((root / ".spawn-sp3.json").read_text())
        assert sorted(e["what"] for e in started) == [*ids, "router", "router2"]
        for entry in started:
            if not entry["what"].startswith("router"):
                cmdline = Path(f"/proc/{entry['pid']}/cmdline").read_text().split("\0")
                assert str(folder / "workers" / f"{entry['what']}.json5") in cmdline
                assert "--allow-extension\0lab_kinds" in "\0".join(cmdline)
        s = zendyn_json("run", "--run", "sp3", "--workers", "0", "--expect-workers", "3",
                        "--config", str(folder / "driver.json5"), *tls, "--ticks", "300", "--json", "-")  # fmt: skip
        assert s["completed"] == 300 and s["max_abs_diff_pinocchio"] <= 1e-9
        assert spawner.wait(timeout=60) == 0
    finally:
        if spawner.poll() is None:
            spawner.terminate()
            spawner.wait(timeout=30)


def test_spawn_detach_then_stop(sshd: tuple[Path, int]) -> None:
    root, port = sshd
    inventory = _inventory(root, port, free_port())
    out = subprocess.run([*CLI, "spawn", "--hosts", str(inventory), "--run", "sp2", "--detach"],
                         capture_output=True, text=True, timeout=120, check=True)  # fmt: skip
    assert "3 workers announced" in out.stdout
    pids = [int(e["pid"]) for e in json.loads((root / ".spawn-sp2.json").read_text())]
    assert len(pids) == 4 and all(_alive(p) for p in pids)
    out = subprocess.run([*CLI, "spawn", "--hosts", str(inventory), "--run", "sp2", "--stop"],
                         capture_output=True, text=True, timeout=60, check=True)  # fmt: skip
    assert "stopped 4 processes" in out.stdout
    assert _wait_gone(pids) == []


def test_spawn_refusals_are_one_line_and_leave_nothing(
    sshd: tuple[Path, int], tmp_path: Path
) -> None:
    root, port = sshd
    bad = tmp_path / "bad.toml"
    bad.write_text('[[hosts]]\nname = "a"\naddress = "127.0.0.1"\nuser = "root"\nworkers = "two"\n')
    out = subprocess.run(
        [*CLI, "spawn", "--hosts", str(bad), "--run", "x"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2 and out.stderr.count("\n") == 1
    assert "hosts[0].workers: expected int, got 'two'" in out.stderr
    hosts = '[[hosts]]\nname = "a"\naddress = "127.0.0.1"\nuser = "root"\nworkers = 1\npython = "p"\nconnect = []\n'
    bad.write_text('[[router]]\nhost = "a"\n[[router]]\nhost = "b"\n' + hosts)
    out = subprocess.run([*CLI, "spawn", "--hosts", str(bad), "--run", "x"],
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert out.returncode == 2 and out.stderr.count("\n") == 1
    assert "router[1].host: expected one of ['a'], got 'b'" in out.stderr
    unreachable = _inventory(root, port, free_port(), ssh_port=free_port())
    out = subprocess.run([*CLI, "spawn", "--hosts", str(unreachable), "--run", "sp3"],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert out.returncode == 2 and out.stderr.count("\n") == 1
    assert "ssh to lab1 (root@127.0.0.1" in out.stderr and "failed" in out.stderr
    assert not (root / ".spawn-sp3.json").exists()


@pytest.mark.long
def test_calibrate_measures_the_hop_to_another_host(sshd: tuple[Path, int], tmp_path: Path) -> None:
    """`zendyn calibrate --hosts`: runs whose worker it started over SSH on the inventory's
    first host give the profile its hop between hosts; it stops what it started."""
    root, port = sshd
    inventory = _inventory(root, port, free_port())
    out = tmp_path / "profile.json"
    before = set(root.glob("zendyn-*-lab1-w0.log"))  # the module's other spawns' logs
    done = subprocess.run(
        [*CLI, "calibrate", "--hosts", str(inventory), "--seconds", "0.1", "--out", str(out)],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "the hop between hosts: batch 256" in done.stdout
    profile = json.loads(out.read_text())
    assert profile["host_hop_s"] is not None and 0 <= profile["host_hop_s"] < 0.1
    assert profile["host_hop_byte_s"] is not None and profile["host_hop_byte_s"] >= 0
    assert not list(root.glob(".spawn-*.json"))  # every spawn stopped
    logs = set(root.glob("zendyn-*-lab1-w0.log")) - before
    assert len(logs) == 2  # a worker on lab1 for each of the two runs
