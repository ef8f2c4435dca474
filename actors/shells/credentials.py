"""Per-run credentials of a local run: a random user and password (Zenoh's usrpwd
authentication) shared by the driver, its local workers and its dashboard, so that no other
session on the host reads or sends anything of the run.

The run writes them, with its endpoints, to a client config `<runs>/<run>.json5` (the
accepted user in `<run>.users`, its own PID in `<run>.pid`), mode 0600 in a folder of mode
0700: `$XDG_RUNTIME_DIR/zendyn/runs`, or `zendyn-<uid>/runs` in the temp directory.
Processes of the same user find it by run id (nothing on a command line); the run removes
the files when it ends, and a reader removes those of a run whose process is gone.
"""

from __future__ import annotations

import json
import logging
import os
import secrets
import socket
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import zenoh
from zendyn.schema import ZendynError

from ..core.options import RunOptions
from ..data.transport import config_value, is_loopback, open_session

__all__ = [
    "LocalAccess", "RunCredentials", "announce", "local_credentials", "open_run_session",
    "run_config", "runs_folder", "with_credentials",
]  # fmt: skip

log = logging.getLogger("zendyn.run")

AWAIT_RUN_S = 10.0  # as long as a connect is retried: the grace of a process started first


def runs_folder() -> Path:
    """Where runs keep their credentials, created with mode 0700 (only this user)."""
    base = os.environ.get("XDG_RUNTIME_DIR")
    root = Path(base) / "zendyn" if base else Path(tempfile.gettempdir()) / f"zendyn-{os.getuid()}"
    folder = root / "runs"
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    for path in (root, folder):
        if path.stat().st_uid != os.getuid():
            msg = f"{path} belongs to another user: cannot keep run credentials there"
            raise ZendynError(msg)
        os.chmod(path, 0o700)
    return folder


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # another user's process: alive (and not this user's run)
    return True


def _running(run: str) -> bool:
    """Whether local run `run` of this user is up (`<run>.pid`, written after its other
    files, names a live process); a dead run's files are removed (a run killed outright
    leaves them behind, and a run of the same id must not be joined with them)."""
    folder = runs_folder()
    try:
        driver = int((folder / f"{run}.pid").read_text())
    except (OSError, ValueError):
        return False  # no run, or one still writing its files
    if _alive(driver):
        return True
    for suffix in ("json5", "pid", "users"):
        (folder / f"{run}.{suffix}").unlink(missing_ok=True)
    return False


def run_config(run: str) -> Path | None:
    """The client config of local run `run`, if this user has one whose run is up (an
    `--insecure` run has none)."""
    path = runs_folder() / f"{run}.json5"
    return path if _running(run) and path.is_file() else None


def announce(run: str) -> Path:
    """Say that local run `run` is up: its PID, in `<run>.pid` (after any other file of
    it). A process that joins it stops waiting for its credentials then (see
    `open_run_session`); the run removes the file when it ends."""
    path = runs_folder() / f"{run}.pid"
    _write_private(path, f"{os.getpid()}\n")
    return path


def _write_private(path: Path, text: str) -> None:
    """Write a file only its owner can read (created so, never widened)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as out:
        out.write(text)
    os.chmod(path, 0o600)


@dataclass(frozen=True)
class RunCredentials:
    """A run's user and password, and the files that hand them to its processes."""

    run: str
    user: str
    password: str

    @classmethod
    def generate(cls, run: str) -> RunCredentials:
        return cls(run, f"zendyn-{secrets.token_hex(4)}", secrets.token_urlsafe(24))

    @property
    def users(self) -> Path:
        return runs_folder() / f"{self.run}.users"

    @property
    def config(self) -> Path:
        return runs_folder() / f"{self.run}.json5"

    def usrpwd(self) -> dict[str, str]:
        """The `transport/auth/usrpwd` block: present these, accept only these."""
        return {"user": self.user, "password": self.password, "dictionary_file": str(self.users)}

    def write(self, endpoints: Sequence[str]) -> Path:
        """The accepted user and the client config (endpoints, credentials); its path. The
        config makes a client of the driver, which reaches every worker through it at once
        (a peer would reach a worker only once gossip had linked them)."""
        _write_private(self.users, f"{self.user}:{self.password}\n")
        conf = {
            "mode": "client",
            "connect": {"endpoints": list(endpoints)},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {
                "auth": {"usrpwd": self.usrpwd()},
                # a dashboard lives long: it maps no pool (data/shared_memory.py), it gets copies
                "shared_memory": {"enabled": False},
            },
        }
        _write_private(self.config, json.dumps(conf, indent=2) + "\n")
        announce(self.run)  # last: the files are complete
        return self.config

    @property
    def pid(self) -> Path:
        return runs_folder() / f"{self.run}.pid"

    def remove(self) -> None:
        for path in (self.pid, self.config, self.users):
            path.unlink(missing_ok=True)


def with_credentials(conf: zenoh.Config, run: str, connect: bool) -> Path | None:
    """Give `conf` the credentials of local run `run` if this user has its client config
    (and, with `connect`, its endpoints); the config's path, or None."""
    path = run_config(run)
    if path is None:
        return None
    try:
        given = zenoh.Config.from_file(str(path))
        conf.insert_json5("transport/auth/usrpwd", given.get_json("transport/auth/usrpwd"))
        if connect:
            conf.insert_json5("connect/endpoints", given.get_json("connect/endpoints"))
    except (OSError, zenoh.ZError) as exc:
        msg = f"cannot read the run's credentials in {path}: {exc}"
        raise ZendynError(msg) from None
    return path


def _listening(endpoint: str) -> bool:
    """Whether something accepts TCP connections at `endpoint` (tcp/ or tls/ HOST:PORT)."""
    address, _, port = endpoint.partition("/")[2].split("?", 1)[0].rpartition(":")
    try:
        with socket.create_connection((address.strip("[]"), int(port)), timeout=0.2):
            return True
    except (OSError, ValueError):
        return False


def _await_run(run: str, endpoints: Sequence[str], seconds: float) -> None:
    """Wait up to `seconds` for local run `run` to be up, or for something to listen on
    one of `endpoints` (a router, or the run itself, which writes its credentials before
    it listens): a process started just before its run, as it could be before runs had
    credentials."""
    deadline = time.monotonic() + seconds
    while not _running(run) and not any(map(_listening, endpoints)):
        if time.monotonic() > deadline:
            return
        time.sleep(0.1)


def open_run_session(
    conf: zenoh.Config, run: str, own_config: bool, connect: bool, wait: bool = True
) -> zenoh.Session:
    """The session of a process that joins run `run` (a worker, a dashboard): given no
    Zenoh config of its own, with the local run's credentials if this user has them (and
    their endpoints, unless it was told where to `connect`), waiting up to 10 s for them
    when it joins a run on this machine (and may `wait`: a worker that only listens, for a
    driver that connects to it, needs no credentials). A refusal without them says where
    they are kept."""
    endpoints = (config_value(conf, "connect/endpoints") or []) if connect else []
    if wait and not own_config and all(map(is_loopback, endpoints)):
        _await_run(run, endpoints, AWAIT_RUN_S)
    found = None if own_config else with_credentials(conf, run, connect=not connect)
    try:
        return open_session(conf)
    except ZendynError as exc:
        if own_config or found is not None:
            raise
        where = runs_folder() / f"{run}.json5"
        msg = (
            f"{exc}; a local run admits only its own processes: start this once the run is up"
            f" (it writes its credentials to {where}), or start the run with --insecure"
        )
        raise ZendynError(msg) from None


@dataclass
class LocalAccess:
    """How a local run's own processes join it: its credentials, or with `--insecure` its
    PID file (they need not wait for credentials); neither for a run in a config's care."""

    credentials: RunCredentials | None = None
    announced: Path | None = None

    def remove(self) -> None:
        """The run is over: its credentials open nothing, and their files go."""
        if self.announced is not None:
            self.announced.unlink(missing_ok=True)
        if self.credentials is not None:
            self.credentials.remove()
        self.credentials = self.announced = None


def local_credentials(
    run: str, conf: zenoh.Config, options: RunOptions, client: bool
) -> LocalAccess:
    """A local run's own user and password, written for its processes and set in `conf`: a
    run that only listens on loopback, with no Zenoh config of its own and connecting to
    nothing (others keep their config's: a router's access control). With `--insecure`,
    none, and the run's PID file."""
    listen = config_value(conf, "listen/endpoints") or []
    own = options.config is None and options.worker_config is None
    if client or not (all(map(is_loopback, listen)) and not options.connect and own):
        return LocalAccess()
    if options.insecure:
        log.warning("run %s: --insecure: any local process may join the run", run)
        return LocalAccess(announced=announce(run))
    credentials = RunCredentials.generate(run)
    credentials.write(listen)
    conf.insert_json5("transport/auth/usrpwd", json.dumps(credentials.usrpwd()))
    return LocalAccess(credentials)
