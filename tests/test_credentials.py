"""A local run admits only its own processes: per-run credentials in a client config only
this user can read, found by run id, gone with the run; `--insecure` opts out."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import threading
import time
from pathlib import Path

import pytest
import zenoh
from conftest import CLI, run_client
from zendyn.actors.data.trajectory import make_trajectory
from zendyn.actors.data.transport import zenoh_config
from zendyn.actors.shells.credentials import RunCredentials, run_config
from zendyn.actors.shells.run import Run, RunOptions
from zendyn.schema import build_schema, load_robot


@pytest.fixture
def runtime_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A private XDG_RUNTIME_DIR for this test (its runs' files land there)."""
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    return tmp_path / "zendyn" / "runs"


def plain(endpoint: str) -> zenoh.Config:
    """A session as any other local process opens one: no credentials, retrying quietly."""
    conf = zenoh_config(connect=[endpoint])
    conf.insert_json5("connect/exit_on_failure", "false")
    conf.insert_json5("connect/timeout_ms", "2000")
    return conf


def described(conf: zenoh.Config, run_id: str) -> int:
    """How many answers a session opened from `conf` gets to the run's description query;
    it also puts 20 samples on the run's key `probe`."""
    with zenoh.open(conf) as session:
        time.sleep(0.5)
        replies = [r for r in session.get(f"zendyn/{run_id}/@run", timeout=2.0) if r.ok]
        for _ in range(20):
            session.put(f"zendyn/{run_id}/probe", b"x")
        time.sleep(0.5)
    return len(replies)


def test_a_local_run_admits_only_sessions_with_its_credentials(runtime_dir: Path) -> None:
    schema = build_schema(load_robot("ur5"))
    traj = make_trajectory(schema.robot, "sinusoid", 80)
    with Run(schema, RunOptions(workers=2, batch=4, window=2)) as run:
        config = runtime_dir / f"{run.id}.json5"
        assert run.credentials is not None and run.credentials.config == config
        for path, mode in (
            (config, 0o600),
            (runtime_dir / f"{run.id}.users", 0o600),
            (runtime_dir / f"{run.id}.pid", 0o600),
            (runtime_dir, 0o700),
        ):
            assert stat.S_IMODE(path.stat().st_mode) == mode, path
        given = json.loads(config.read_text())
        assert given["connect"]["endpoints"] == [run.endpoint]
        assert run.credentials.password in given["transport"]["auth"]["usrpwd"]["password"]
        assert run.credentials.password not in " ".join(
            Path(f"/proc/{p.pid}/cmdline").read_text() for p in run.local.values()
        )

        probes: list[bytes] = []
        assert run.session is not None
        sub = run.session.declare_subscriber(
            f"zendyn/{run.id}/probe", lambda s: probes.append(s.payload.to_bytes())
        )
        strict = zenoh_config(connect=[run.endpoint])
        strict.insert_json5("connect/timeout_ms", "2000")
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            zenoh.open(strict)  # refused at the connection
        assert described(plain(run.endpoint), run.id) == 0  # still retrying: sees nothing
        assert probes == []  # and sends nothing
        assert described(run_client(run.id, run.endpoint), run.id) == 1
        assert len(probes) == 20
        sub.undeclare()
        delivered = sum(len(ticks) for _, ticks in run.stream(traj))
    assert delivered == 80
    assert not any(runtime_dir.iterdir())  # config, users and pid: gone with the run


def test_insecure_opts_out_with_a_warning(
    runtime_dir: Path, caplog: pytest.LogCaptureFixture
) -> None:
    schema = build_schema(load_robot("ur5"))
    with Run(schema, RunOptions(workers=1, batch=4, insecure=True)) as run:
        assert run.credentials is None and not (runtime_dir / f"{run.id}.json5").exists()
        assert described(plain(run.endpoint), run.id) == 1  # anyone local reads it
    assert "--insecure: any local process may join the run" in caplog.text


def test_a_worker_started_by_hand_finds_the_run_by_its_id(
    runtime_dir: Path, tmp_path: Path
) -> None:
    """`zendyn worker --run ID` of the same user, given nothing else, takes the run's
    endpoint and credentials from its client config; `--serve` prints where that is."""
    run_id = "byhand1"
    driver = subprocess.Popen(
        [*CLI, "run", "--run", run_id, "--workers", "0", "--expect-workers", "1", "--ticks", "120", "--json", str(tmp_path / "s.json")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=os.environ.copy(),
    )  # fmt: skip
    config = runtime_dir / f"{run_id}.json5"
    deadline = time.monotonic() + 60
    while not config.exists():
        assert driver.poll() is None and time.monotonic() < deadline, "no client config"
        time.sleep(0.1)
    worker = subprocess.Popen(
        [*CLI, "worker", "--run", run_id, "--id", "hand0"], stderr=subprocess.PIPE, text=True
    )
    errors: list[str] = []
    reader = threading.Thread(target=lambda: errors.append(driver.communicate(timeout=120)[1]))
    reader.start()
    reader.join(timeout=130)
    assert driver.returncode == 0, errors
    assert worker.wait(timeout=30) == 0, worker.communicate()[1]
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["completed"] == 120 and [w["id"] for w in summary["workers"]] == ["hand0"]
    assert not config.exists()


def test_a_worker_without_the_credentials_is_refused_in_one_line(runtime_dir: Path) -> None:
    """A worker of the same user that cannot find the run's client config (here: another
    run id) is refused at the connection, and says where a local run keeps it."""
    schema = build_schema(load_robot("ur5"))
    with Run(schema, RunOptions(workers=1, batch=4)) as run:
        done = subprocess.run(
            [*CLI, "worker", "--run", "other1", "--connect", run.endpoint, "--cfg", "connect/timeout_ms:3000"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1, done.stderr
    assert f"cannot connect to {run.endpoint}" in done.stderr
    assert (
        "admits only its own processes" in done.stderr
        and str(runtime_dir / "other1.json5") in done.stderr
    )


def test_a_dead_run_s_files_are_ignored_and_removed(runtime_dir: Path) -> None:
    """A run killed outright leaves its files; a reader must not join a new run of the same
    id with them (they would be refused), so the files of a dead driver are removed."""
    gone = subprocess.Popen(["true"])
    gone.wait()
    for run_id, pid in (("dead1", gone.pid), ("live1", os.getpid())):
        credentials = RunCredentials.generate(run_id)
        credentials.write(["tcp/127.0.0.1:1"])
        credentials.pid.write_text(f"{pid}\n")
    assert run_config("dead1") is None
    assert sorted(p.name for p in runtime_dir.iterdir()) == [
        "live1.json5",
        "live1.pid",
        "live1.users",
    ]
    assert run_config("live1") == runtime_dir / "live1.json5"
