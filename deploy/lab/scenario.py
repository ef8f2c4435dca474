"""The scenario file (TOML): a run, its topology, its faults and its expectations.

The format is a msgspec schema (types, defaults, no unknown keys), plus the checks a
schema cannot express (a fault beyond the trajectory, an unknown robot, a fault that needs
hosts). Every problem is one line with the file, the key path and what was expected.
docs/scenarios.md documents every key.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal, get_args, get_type_hints

import msgspec
from zendyn.deploy.inventory import router_names
from zendyn.schema.errors import ScenarioError
from zendyn.schema.model.robot import BUILTIN_ROBOTS

__all__ = [
    "ACTIONS",
    "Expect",
    "Fault",
    "Robot",
    "Scenario",
    "ScenarioError",
    "Topology",
    "Trajectory",
    "load_scenario",
]

Action = Literal[
    "kill-worker", "stop-worker", "resume-worker", "restart-router", "kill-router", "cut-link",
    "heal-link", "malformed-payload", "rogue-publisher", "fuzz",
]  # fmt: skip
ACTIONS: tuple[str, ...] = get_args(Action)
_NEEDS_HOSTS = ("cut-link", "heal-link")
_NEEDS_ROUTER = ("restart-router", "kill-router")
MAX_ROUTERS = 4


class _Table(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    pass


class Robot(_Table):
    name: str | None = None  # a built-in arm, or:
    urdf: str | None = None  # a URDF path, relative to the scenario file
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)


class Trajectory(_Table):
    kind: Literal["sinusoid", "random", "min-jerk", "file"] = "sinusoid"
    ticks: int = 3000
    rate_hz: float = 1000.0
    seed: int = 0
    amplitude: float = 0.8  # sinusoid: fraction of each joint's half range
    frequency_hz: tuple[float, float] = (0.2, 1.0)  # sinusoid: frequencies drawn from
    waypoints: int = 4  # min-jerk
    path: str | None = None  # file: .npz or .csv, relative to the scenario file


class Host(_Table):
    name: str
    workers: int = 1


class Topology(_Table):
    workers: int = 3  # local worker processes (without hosts)
    # network-namespace hosts: names (topology.workers spread over them) or tables
    hosts: list[str | Host] = msgspec.field(default_factory=list)
    placement: str = "balanced"  # auto | balanced | level | replicas | lanes:K | host:FILE | FILE
    batch: int = 16
    window: int = 8
    mode: Literal["peer", "client"] = "peer"  # with hosts: peers, or clients of the router
    security: bool = False  # local: a TLS router with passwords and access control
    routers: int = 1  # with hosts: router, router2, ... each meshed with those before it
    lease_ms: int = 1500
    expire_after_s: float = 10.0
    rejoin_timeout_s: float = 10.0


class Fault(_Table):
    action: Action
    at_tick: int | None = None
    at_s: float | None = None  # seconds after the stream began
    target: str = "random"  # worker id, host name, or random
    key: str = "q"  # malformed-payload, rogue-publisher: the key after zendyn/<run>/
    count: int = 20  # malformed-payload, rogue-publisher, fuzz: messages to send
    credentials: Literal["dashboard", "worker", "source", "none"] = "dashboard"  # rogue


class Expect(_Table):
    all_ticks: bool = True  # every tick delivered exactly once, in order
    fails: bool = False  # the run must fail, naming its incomplete ticks
    max_abs_diff_pinocchio: float | None = 1e-9
    max_recovery_ms: float | None = None
    max_detection_ms: float | None = None
    min_recoveries: int | None = None  # re-placements for a worker lost or reconnected
    max_workers_lost: int | None = None  # workers whose actors had to move elsewhere
    min_rejoins: int | None = None  # workers that joined the run again (or anew) mid-stream
    min_workers_placed: int | None = None  # workers hosting actors at the end of the run
    min_throughput_ticks_per_s: float | None = None
    max_latency_p50_ms: float | None = None
    max_latency_p99_ms: float | None = None
    level_p99_ms: dict[str, float] = msgspec.field(default_factory=dict)
    min_malformed_payloads: int | None = None
    rogue_refused: bool | None = None  # nothing the rogue publisher sent reached anyone
    fuzz_accounted: bool | None = None  # the run's malformed counters match what fuzz sent


class Scenario(_Table):
    name: str
    description: str = ""
    tags: list[str] = msgspec.field(default_factory=list)  # e.g. "long"
    robot: Robot = msgspec.field(default_factory=Robot)
    trajectory: Trajectory = msgspec.field(default_factory=Trajectory)
    topology: Topology = msgspec.field(default_factory=Topology)
    faults: list[Fault] = msgspec.field(default_factory=list)
    expect: Expect = msgspec.field(default_factory=Expect)
    path: str = ""  # filled in: where the file is

    def resolve(self, relative: str) -> Path:
        """A path of the scenario, relative to its file."""
        return Path(self.path).parent / relative


_CHOICES = {
    "action": ACTIONS,
    "kind": get_args(get_type_hints(Trajectory)["kind"]),
    "mode": get_args(get_type_hints(Topology)["mode"]),
    "credentials": get_args(get_type_hints(Fault)["credentials"]),
}


def _semantics(s: Scenario) -> list[tuple[str, str]]:
    """(key path, problem) for what the schema cannot say."""
    out = []
    r, t, top = s.robot, s.trajectory, s.topology
    if (r.name is None) == (r.urdf is None):
        out.append(("robot", "expected exactly one of name or urdf"))
    elif r.name is not None and r.name not in BUILTIN_ROBOTS:
        out.append(("robot.name", f"expected one of {', '.join(BUILTIN_ROBOTS)}, got {r.name!r}"))
    elif r.urdf is not None and not s.resolve(r.urdf).is_file():
        out.append(("robot.urdf", f"no file {s.resolve(r.urdf)}"))
    if t.kind == "file" and (t.path is None or not s.resolve(t.path).is_file()):
        out.append(("trajectory.path", "expected an existing .npz or .csv file for kind = 'file'"))
    lows = {
        "trajectory.ticks": (t.ticks, 1), "trajectory.waypoints": (t.waypoints, 2),
        "topology.batch": (top.batch, 1), "topology.window": (top.window, 1),
        "topology.workers": (top.workers, 0),
    }  # fmt: skip
    out += [(k, f"expected an integer >= {lo}, got {v}") for k, (v, lo) in lows.items() if v < lo]
    if not (t.rate_hz > 0 and math.isfinite(t.rate_hz)):
        out.append(("trajectory.rate_hz", f"expected a positive rate, got {t.rate_hz}"))
    if not 1 <= top.routers <= (MAX_ROUTERS if top.hosts or top.security else 1):
        most = f"{MAX_ROUTERS} with hosts or security" if top.hosts or top.security else "1"
        out.append(("topology.routers", f"expected 1 to {most}, got {top.routers}"))
    names = [h.name for h in top.hosts if isinstance(h, Host)]
    if len(set(names)) != len(names) or {"driver", *router_names(MAX_ROUTERS)} & set(names):
        out.append(
            ("topology.hosts", "expected distinct host names other than driver and router[N]")
        )
    for at, f in enumerate(s.faults):
        out += [(f"faults[{at}]{key}", problem) for key, problem in _fault_problems(f, s, names)]
    return out


def _fault_problems(f: Fault, s: Scenario, hosts: list[str]) -> list[tuple[str, str]]:
    out = []
    if (f.at_tick is None) == (f.at_s is None):
        out.append(("", "expected exactly one of at_tick or at_s"))
    ticks = s.trajectory.ticks
    if f.at_tick is not None and not 0 <= f.at_tick < ticks:
        out.append(
            (".at_tick", f"expected a tick below trajectory.ticks = {ticks}, got {f.at_tick}")
        )
    if f.action in _NEEDS_HOSTS and f.target not in hosts:
        out.append((".target", f"{f.action} needs one of topology.hosts {hosts}, got {f.target!r}"))
    if f.action in _NEEDS_ROUTER and not (hosts or s.topology.security):
        out.append((".action", f"{f.action} needs a router: topology.hosts or security"))
    routers = router_names(s.topology.routers)
    if f.action in _NEEDS_ROUTER and f.target not in ("random", *routers):
        out.append((".target", f"{f.action} needs one of {routers} or random, got {f.target!r}"))
    if f.action == "rogue-publisher" and not s.topology.security:
        out.append((".action", "rogue-publisher needs topology.security = true"))
    if f.action == "fuzz" and (hosts or s.topology.security):
        out.append((".action", "fuzz needs a local run: no topology.hosts, no security"))
    if f.action == "fuzz" and f.count < 1:
        out.append((".count", f"expected a count >= 1, got {f.count}"))
    return out


def load_scenario(path: Path) -> Scenario:
    """Read and check a scenario file; ScenarioError names the file and the key path."""
    try:
        scenario = msgspec.toml.decode(path.read_bytes(), type=Scenario)
    except OSError as exc:
        msg = f"{path}: {exc.strerror or exc}"
        raise ScenarioError(msg) from None
    except msgspec.ValidationError as exc:
        text = str(exc)
        problem, _, where = text.partition(" - at `$.")
        key = where.rstrip("`") or "(top level)"
        field = key.rsplit(".", 1)[-1]
        if problem.startswith("Invalid enum value") and field in _CHOICES:
            problem += f" (expected one of {', '.join(_CHOICES[field])})"
        msg = f"{path}: {key}: {problem}"
        raise ScenarioError(msg) from None
    except msgspec.DecodeError as exc:
        msg = f"{path}: not valid TOML: {exc}"
        raise ScenarioError(msg) from None
    scenario.path = str(path)
    top = scenario.topology
    top.hosts = [
        h if isinstance(h, Host) else Host(h, len(range(at, top.workers, len(top.hosts))))
        for at, h in enumerate(top.hosts)
    ]
    problems = _semantics(scenario)
    if problems:
        key, problem = problems[0]
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        msg = f"{path}: {key}: {problem}{more}"
        raise ScenarioError(msg)
    return scenario
