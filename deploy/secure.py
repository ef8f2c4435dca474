"""A secured set-up in a folder: test certificates, the deploy/ configs pointed at them, and
the access control of the run's roles. What the security tests and scenarios use."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

from zendyn.actors.acl import access_control
from zendyn.schema import RunError, Schema

__all__ = ["DEPLOY", "secured_folder"]

DEPLOY = Path(__file__).resolve().parent


def secured_folder(folder: Path, schema: Schema) -> Path:
    """Fill `folder`: certs/ (deploy/make-certs.sh), the deploy/zenoh configs with
    /etc/zendyn replaced by `folder`, none.json5 (the worker's config without its client
    certificate), and acl.json for `schema`'s kinds. Returns `folder`."""
    folder.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(["bash", str(DEPLOY / "make-certs.sh"), str(folder / "certs")],
                          capture_output=True, text=True, check=False)  # fmt: skip
    if done.returncode != 0:
        msg = f"making test certificates failed (is openssl installed?): {done.stderr.strip()}"
        raise RunError(msg)
    for src in (DEPLOY / "zenoh").iterdir():
        (folder / src.name).write_text(src.read_text().replace("/etc/zendyn", str(folder)))
    worker = (folder / "worker.json5").read_text().splitlines()
    keys = ("connect_certificate", "connect_private_key")
    without = [line for line in worker if not any(key in line for key in keys)]
    (folder / "none.json5").write_text("\n".join(without))
    block = {"access_control": access_control(schema)}
    (folder / "acl.json").write_text(json.dumps(block, indent=2))
    return folder
