"""Per-run credentials of a local run: a random user and password (Zenoh's usrpwd
authentication) shared by the driver, its local workers and its dashboard, so that no other
session on the host reads or sends anything of the run.

The run writes them, with its endpoints, to a client config `<runs>/<run>.json5` (and the
accepted user in `<run>.users`), mode 0600 in a folder of mode 0700: `$XDG_RUNTIME_DIR/
zendyn/runs`, or `zendyn-<uid>/runs` in the temp directory. Processes of the same user find
it by run id (nothing on a command line); the run removes both files when it ends.
"""

from __future__ import annotations

import json
import os
import secrets
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import zenoh
from zendyn.schema import ZendynError

from .transport import PEER_AUTOCONNECT, open_session

__all__ = ["RunCredentials", "open_run_session", "run_config", "runs_folder", "with_credentials"]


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


def run_config(run: str) -> Path | None:
    """The client config of local run `run`, if this user has one."""
    path = runs_folder() / f"{run}.json5"
    return path if path.is_file() else None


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
        """The accepted user and the client config (endpoints, credentials); its path."""
        _write_private(self.users, f"{self.user}:{self.password}\n")
        conf = {
            "mode": "peer",
            "connect": {"endpoints": list(endpoints)},
            "listen": {"endpoints": ["tcp/127.0.0.1:0"]},
            "scouting": {
                "multicast": {"enabled": False},
                "gossip": {"autoconnect_strategy": PEER_AUTOCONNECT},
            },
            "transport": {"auth": {"usrpwd": self.usrpwd()}},
        }
        _write_private(self.config, json.dumps(conf, indent=2) + "\n")
        return self.config

    def remove(self) -> None:
        for path in (self.config, self.users):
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


def open_run_session(
    conf: zenoh.Config, run: str, own_config: bool, connect: bool
) -> zenoh.Session:
    """The session of a process that joins run `run` (a worker, a dashboard): given no
    Zenoh config of its own, with the local run's credentials if this user has them (and
    their endpoints, unless it was told where to `connect`). A refusal without them says
    where a local run keeps them."""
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
