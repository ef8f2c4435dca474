"""The inventory of a lab (`hosts.toml`): which hosts, how to reach them, what runs there.

[router]                       # optional: a router that `zendyn spawn` starts too
host = "lab1"                  # one of the hosts below
listen = ["tcp/0.0.0.0:7447"]
config = "/etc/zendyn/router.json5"   # optional; also `acl = FILE`
# Redundant routers: `[[router]]` once per router, each with `connect` = the routers it
# meshes with (e.g. ["tcp/10.0.0.1:7447"]); `zendyn spawn` starts them in this order.

[defaults]                     # any host key, for every host that does not set it
user = "zendyn"
python = "/opt/zendyn/.venv/bin/python"
connect = ["tcp/10.0.0.1:7447"]       # where the workers reach the router(s): list them all

[[hosts]]
name = "lab1"                  # the --host name workers announce
address = "10.0.0.1"           # what ssh connects to
workers = 2
# user, port (22), identity (a key file), python, connect, config (a worker's Zenoh
# config; `{worker}` in it becomes the worker's id, <host>-w<i>: one identity per
# worker), ssh_options (extra `ssh -o` options), log_dir ("/tmp"), allow_extension
# (extension modules the workers may import, as `zendyn worker --allow-extension`)
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from zendyn.schema import InputError

__all__ = ["Host", "Inventory", "RouterSpec", "load_inventory", "router_names"]


def router_names(routers: int = 1) -> list[str]:
    """What a deployment's routers are called (spawn's state file, a lab's hosts, a
    scenario's fault targets): `router`, then `router2`, `router3`, ..."""
    return ["router", *(f"router{i}" for i in range(2, routers + 1))]


@dataclass(frozen=True)
class Host:
    name: str
    address: str
    user: str
    workers: int
    python: str
    connect: tuple[str, ...]
    port: int = 22
    identity: str | None = None
    config: str | None = None
    ssh_options: tuple[str, ...] = ()
    log_dir: str = "/tmp"
    allow_extension: tuple[str, ...] = ()


@dataclass(frozen=True)
class RouterSpec:
    host: str
    listen: tuple[str, ...]
    config: str | None = None
    acl: str | None = None
    connect: tuple[str, ...] = ()  # the routers it meshes with


@dataclass(frozen=True)
class Inventory:
    path: Path
    hosts: tuple[Host, ...]
    routers: tuple[RouterSpec, ...] = ()
    connect: tuple[str, ...] = field(default=())  # where the spawner itself reaches the routers

    def host(self, name: str) -> Host:
        return next(h for h in self.hosts if h.name == name)


_HOST_KEYS = {
    "name": str, "address": str, "user": str, "workers": int, "python": str, "connect": list,
    "port": int, "identity": str, "config": str, "ssh_options": list, "log_dir": str,
    "allow_extension": list,
}  # fmt: skip
_ROUTER_KEYS = {"host": str, "listen": list, "config": str, "acl": str, "connect": list}


def _checked(table: Any, keys: Mapping[str, type | tuple[type, ...]], where: str) -> dict[str, Any]:
    if not isinstance(table, dict):
        msg = f"{where}: expected a table"
        raise InputError(msg)
    for key, value in table.items():
        if key not in keys:
            msg = f"{where}.{key}: unknown key (expected one of {', '.join(keys)})"
            raise InputError(msg)
        expected = keys[key]
        if not isinstance(value, expected) or isinstance(value, bool):
            kinds = expected if isinstance(expected, tuple) else (expected,)
            msg = f"{where}.{key}: expected {' or '.join(k.__name__ for k in kinds)}, got {value!r}"
            raise InputError(msg)
    return table


def load_inventory(path: Path) -> Inventory:
    """Read and check an inventory file; every problem is one line naming file and key."""
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        msg = f"inventory {path}: {exc}"
        raise InputError(msg) from None
    _checked(data, {"router": (dict, list), "defaults": dict, "hosts": list}, str(path))
    defaults = _checked(data.get("defaults", {}), _HOST_KEYS, f"{path}: defaults")
    hosts = []
    for at, raw in enumerate(data.get("hosts", [])):
        where = f"{path}: hosts[{at}]"
        entry = {**defaults, **_checked(raw, _HOST_KEYS, where)}
        missing = [k for k in ("name", "address", "user", "workers", "python", "connect")
                   if k not in entry]  # fmt: skip
        if missing:
            msg = f"{where}: missing {', '.join(missing)}"
            raise InputError(msg)
        if entry["workers"] < 0:
            msg = f"{where}.workers: expected a count >= 0, got {entry['workers']}"
            raise InputError(msg)
        entry["connect"] = tuple(entry["connect"])
        entry["ssh_options"] = tuple(entry.get("ssh_options", ()))
        entry["allow_extension"] = tuple(entry.get("allow_extension", ()))
        hosts.append(Host(**entry))
    if not hosts:
        msg = f"inventory {path}: no [[hosts]]"
        raise InputError(msg)
    names = [h.name for h in hosts]
    if len(set(names)) != len(names):
        msg = f"inventory {path}: host names must be distinct, got {names}"
        raise InputError(msg)
    tables = data.get("router", [])
    routers = tuple(
        _router(raw, f"{path}: router" + (f"[{at}]" if isinstance(tables, list) else ""), names)
        for at, raw in enumerate(tables if isinstance(tables, list) else [tables])
    )
    connect = tuple(defaults.get("connect", hosts[0].connect))
    return Inventory(path, tuple(hosts), routers, connect)


def _router(table: Any, where: str, hosts: list[str]) -> RouterSpec:
    raw = _checked(table, _ROUTER_KEYS, where)
    if raw.get("host") not in hosts:
        msg = f"{where}.host: expected one of {hosts}, got {raw.get('host')!r}"
        raise InputError(msg)
    return RouterSpec(
        raw["host"], tuple(raw.get("listen", ["tcp/0.0.0.0:7447"])), raw.get("config"),
        raw.get("acl"), tuple(raw.get("connect", ())),
    )  # fmt: skip
