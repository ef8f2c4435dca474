"""A secured set-up in a folder: test certificates, the deploy/ configs pointed at them, one
identity per worker, and the access control of the run's roles and workers. What the
security tests, the spawn test and the scenarios use."""

from __future__ import annotations

import json
import subprocess
from collections.abc import Sequence
from pathlib import Path

from zendyn.actors.shells.acl import access_control
from zendyn.schema import RunError, Schema

__all__ = ["DEPLOY", "WORKERS", "secured_folder"]

DEPLOY = Path(__file__).resolve().parent
WORKERS = ("w0", "w1", "w2", "w3")  # the identities of a local run's workers


def secured_folder(folder: Path, schema: Schema, workers: Sequence[str] = WORKERS) -> Path:
    """Fill `folder`: certs/ (deploy/make-certs.sh, a certificate per worker too), the
    deploy/zenoh configs with /etc/zendyn replaced by `folder`, workers/<id>.json5 (each
    worker's own certificate, user and password, also in users.txt), none.json5 (the
    worker's config without its client certificate), and acl.json for `schema`'s kinds and
    the workers. Returns `folder`."""
    folder.mkdir(parents=True, exist_ok=True)
    make = [
        "bash",
        str(DEPLOY / "make-certs.sh"),
        "--workers",
        ",".join(workers),
        str(folder / "certs"),
    ]
    done = subprocess.run(make, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        msg = f"making test certificates failed (is openssl installed?): {done.stderr.strip()}"
        raise RunError(msg)
    for src in (DEPLOY / "zenoh").iterdir():
        (folder / src.name).write_text(src.read_text().replace("/etc/zendyn", str(folder)))
    worker = (folder / "worker.json5").read_text().splitlines()
    keys = ("connect_certificate", "connect_private_key")
    without = [line for line in worker if not any(key in line for key in keys)]
    (folder / "none.json5").write_text("\n".join(without))
    (folder / "workers").mkdir(exist_ok=True)
    role = "\n".join(worker)
    with (folder / "users.txt").open("a") as users:
        for w in workers:
            own = role.replace("certs/worker.", f"certs/{w}.").replace(
                'user: "worker"', f'user: "{w}"'
            )
            (folder / "workers" / f"{w}.json5").write_text(
                own.replace("change-me-worker", f"change-me-{w}")
            )
            users.write(f"{w}:change-me-{w}\n")
    block = {"access_control": access_control(schema, workers=workers)}
    (folder / "acl.json").write_text(json.dumps(block, indent=2))
    return folder
