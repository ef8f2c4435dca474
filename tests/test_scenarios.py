"""The library of scenarios (tests/scenarios/*.toml), each run by `zendyn scenario run`,
and the scenario format's refusals: file, key path and what was expected, exit code 2."""

from __future__ import annotations

import json
import os
import subprocess
import tomllib
from pathlib import Path

import pytest
from conftest import CLI

LIBRARY = sorted((Path(__file__).parent / "scenarios").glob("*.toml"))


def _marks(path: Path) -> list[pytest.MarkDecorator]:
    data = tomllib.loads(path.read_text())
    marks = [pytest.mark.long] if "long" in data.get("tags", []) else []
    if data.get("topology", {}).get("hosts") and os.geteuid() != 0:
        marks.append(pytest.mark.skip(reason="namespace hosts need root"))
    return marks


def test_the_library_covers_every_fault_and_several_robots() -> None:
    data = [tomllib.loads(p.read_text()) for p in LIBRARY]
    assert len(LIBRARY) >= 12
    actions = {f["action"] for d in data for f in d.get("faults", [])}
    assert actions == {"kill-worker", "stop-worker", "resume-worker", "restart-router",
                       "kill-router", "cut-link", "heal-link", "malformed-payload", "rogue-publisher", "fuzz"}  # fmt: skip
    robots = {d["robot"].get("name") or d["robot"]["urdf"] for d in data}
    assert len(robots) >= 6 and any(r.endswith(".urdf") for r in robots)  # a URDF of one's own
    assert any(d.get("expect", {}).get("level_p99_ms") for d in data)


@pytest.mark.parametrize("path", [pytest.param(p, marks=_marks(p), id=p.stem) for p in LIBRARY])
def test_scenario(path: Path, tmp_path: Path) -> None:
    out = tmp_path / "outcome.json"
    done = subprocess.run([*CLI, "scenario", "run", str(path), "--json", str(out)],
                          capture_output=True, text=True, timeout=900)  # fmt: skip
    outcome = json.loads(out.read_text())["scenarios"][0]
    failed = [e for e in outcome["expectations"] if not e["passed"]]
    print(done.stderr)  # every process's log, whole, in the report of a failure
    assert done.returncode == 0 and not failed, (failed, outcome["error"], done.stderr[-2000:])
    assert outcome["expectations"] and outcome["name"] == path.stem


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            'name = "a"\n[robot]\nname = "ur5"\n[trajectory]\ntics = 3\n',
            "trajectory: Object contains unknown field `tics`",
        ),
        (
            'name = "a"\n[robot]\nname = "ur5"\n[trajectory]\nticks = "many"\n',
            "trajectory.ticks: Expected `int`, got `str`",
        ),
        (
            'name = "a"\n[robot]\nname = "ur5"\n[trajectory]\nticks = 100\n[[faults]]\nat_tick = 500\naction = "kill-worker"\n',
            "faults[0].at_tick: expected a tick below trajectory.ticks = 100, got 500",
        ),
        ('name = "a"\n[robot]\nname = "ur7"\n', "robot.name: expected one of ur3, ur5"),
        (
            'name = "a"\n[robot]\nname = "ur5"\n[[faults]]\nat_tick = 5\naction = "explode"\n',
            "faults[0].action: Invalid enum value 'explode' (expected one of kill-worker, stop-worker",
        ),
        (
            'name = "a"\n[robot]\nname = "ur5"\n[[faults]]\nat_tick = 5\naction = "cut-link"\ntarget = "h9"\n',
            "faults[0].target: cut-link needs one of topology.hosts [], got 'h9'",
        ),
        (
            'name = "a"\n[robot]\nname = "ur5"\n[topology]\nrouters = 2\n',
            "topology.routers: expected 1 to 1, got 2",
        ),
        (
            'name = "a"\n[robot]\nname = "ur5"\n[topology]\nhosts = ["h1"]\nrouters = 2\n[[faults]]\nat_tick = 5\naction = "kill-router"\ntarget = "router3"\n',
            "faults[0].target: kill-router needs one of ['router', 'router2'] or random, got 'router3'",
        ),
        ('[robot]\nname = "ur5"\n', "(top level): Object missing required field `name`"),
        ('name = "a"\nrobot = [\n', "not valid TOML"),
    ],
)
def test_invalid_files_are_refused_with_the_key_path(
    tmp_path: Path, text: str, message: str
) -> None:
    path = _write(tmp_path, text)
    for action in ("check", "run"):
        done = subprocess.run(
            [*CLI, "scenario", action, str(path)], capture_output=True, text=True, timeout=60
        )
        assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
        assert f"zendyn: error: {path}: " in done.stderr and message in done.stderr, done.stderr


def test_a_failed_expectation_exits_1_with_the_verdict(tmp_path: Path) -> None:
    path = _write(tmp_path, 'name = "too-fast"\n[robot]\nname = "ur3"\n[trajectory]\nticks = 200\n'
                  '[topology]\nworkers = 1\n[expect]\nmin_throughput_ticks_per_s = 1e12\n')  # fmt: skip
    done = subprocess.run([*CLI, "scenario", "run", str(path), "--json", "-"],
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 1
    outcome = json.loads(done.stdout)["scenarios"][0]
    assert outcome["passed"] is False and outcome["summary"]["completed"] == 200
    rows = {e["name"]: e for e in outcome["expectations"]}
    assert rows["min_throughput_ticks_per_s"]["passed"] is False
    assert rows["min_throughput_ticks_per_s"]["budget"] == 1e12
    assert rows["max_abs_diff_pinocchio"]["passed"] is True
