"""The `zendyn schema` and `zendyn dynamics` commands as a user runs them (subprocesses)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from zendyn.actors.cli import COMMANDS, build_parser
from zendyn.schema import Evaluator, build_schema, load_robot, pinocchio_dynamics


def zendyn(*args: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "zendyn.actors.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)


def test_schema_json_contract() -> None:
    out = zendyn("schema", "--robot", "ur5", "--json")
    assert out.returncode == 0, out.stderr
    s = json.loads(out.stdout)
    assert s["robot"] == "ur5" and s["dof"] == 6
    assert s["counts"]["dA"] == 21 and s["counts"]["ddA"] == 56
    assert {"level", "kinds"} <= set(s["levels"][0])
    assert sum(sum(lv["kinds"].values()) for lv in s["levels"]) == sum(s["counts"].values())
    assert s["paper_levels"]["m"] == "III" and s["paper_levels"]["A"] == "II"
    assert s["ops"]["mul"] > 0 and s["ops"]["add"] > 0
    assert s["level_violations"] == []


def test_schema_table_shows_levels_and_symmetries() -> None:
    out = zendyn("schema", "--robot", "panda")
    assert out.returncode == 0, out.stderr
    assert "N1 = n(n+1)/2 = 28" in out.stdout and "N2 = sum k(k+1)/2 = 84" in out.stdout
    assert "symmetries used" in out.stdout
    assert "paper level never decreases along an edge: yes" in out.stdout


def test_dynamics_json_matches_the_library_and_pinocchio() -> None:
    q, dq, ddq = "-0.5,0.1,-1.2,0.3,0.4,-2.5", "0.1,-0.2,0.3,0.4,0.5,0.6", "-1,1,-1,1,-1,1"
    out = zendyn("dynamics", "--robot", "ur5", f"--q={q}", "--dq", dq, "--ddq", ddq, "--json")
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout)
    schema = build_schema(load_robot("ur5"))
    vec = [np.array([float(x) for x in v.split(",")]) for v in (q, dq, ddq)]
    ref = pinocchio_dynamics(schema, *vec)
    np.testing.assert_allclose(r["tau"], ref.tau[0], atol=1e-9)
    np.testing.assert_allclose(r["M"], ref.M[0], atol=1e-9)
    np.testing.assert_allclose(r["gravity"], ref.gravity[0], atol=1e-9)
    np.testing.assert_allclose(r["coriolis"], ref.coriolis[0], atol=1e-9)
    assert r["pinocchio_max_abs_diff"] < 1e-9


def test_dynamics_forward_from_tau() -> None:
    schema = build_schema(load_robot("ur5"))
    q = np.array([0.2, -0.4, 0.6, 0.1, -0.3, 0.5])
    tau = Evaluator(schema)(q, np.zeros(6), np.ones(6)).tau[0]
    out = zendyn(
        "dynamics",
        f"--q={','.join(map(str, q))}",
        "--tau",
        ",".join(repr(float(t)) for t in tau),
        "--json",
    )
    assert out.returncode == 0, out.stderr
    np.testing.assert_allclose(json.loads(out.stdout)["ddq"], np.ones(6), atol=1e-9)


def _one_line_error(out: subprocess.CompletedProcess[str], pattern: str) -> None:
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("zendyn: error:"), out.stderr
    assert pattern in lines[0], lines[0]


def test_error_unknown_robot() -> None:
    _one_line_error(zendyn("schema", "--robot", "r2d2"), "unknown robot 'r2d2'")


def test_error_missing_urdf(tmp_path: Path) -> None:
    _one_line_error(zendyn("schema", "--robot", str(tmp_path / "x.urdf")), "URDF file not found")


def test_error_malformed_urdf(tmp_path: Path) -> None:
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'>")
    _one_line_error(zendyn("schema", "--robot", str(bad)), "malformed URDF")


def test_a_urdf_the_parser_refuses_is_one_line_with_its_reason(tmp_path: Path) -> None:
    """Pinocchio's URDF parser prints its reason on stderr before it raises (ur3.urdf of
    example-robot-data has no robot name): the refusal is zendyn's one line, naming it."""
    nameless = tmp_path / "nameless.urdf"
    nameless.write_text("<robot><link name='base'/></robot>")
    _one_line_error(zendyn("schema", "--robot", str(nameless)), "No name given for the robot")


def test_error_unsupported_joint(tmp_path: Path) -> None:
    link = (
        '<link name="{}"><inertial><mass value="1"/>'
        '<inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>'
    )
    joint = '<joint name="free" type="floating"><parent link="a"/><child link="b"/></joint>'
    path = tmp_path / "f.urdf"
    path.write_text(f'<robot name="f">{link.format("a")}{link.format("b")}{joint}</robot>')
    out = zendyn("schema", "--robot", str(path))
    _one_line_error(out, "unsupported joint 'free' of type FreeFlyer")


@pytest.mark.parametrize(
    ("args", "pattern"),
    [
        (["--q", "1,2,3"], "--q has 3 values, expected 6"),
        (["--q", "0,0,0,0,0,0", "--dq", "1,2"], "--dq has 2 values, expected 6"),
        (["--q", "0,0,0,nan,0,0"], "--q has a non-finite value"),
        (["--q", "0,0,0,0,0,0", "--ddq", "0,0,inf,0,0,0"], "--ddq has a non-finite value"),
        (["--q", "0,0,zero,0,0,0"], "is not a comma-separated list of numbers"),
        (["--q", "0,0,0,0,0,0", "--gravity", "0,0"], "--gravity has 2 values, expected 3"),
    ],
)
def test_error_bad_vectors(args: list[str], pattern: str) -> None:
    _one_line_error(zendyn("dynamics", "--robot", "ur5", *args), pattern)


def test_each_command_is_added_by_the_module_the_cli_loads_for_it() -> None:
    """The CLI loads only the module of the command asked for: the map must name them all."""
    full = build_parser()._subparsers._group_actions[0].choices
    assert list(full) == list(COMMANDS)
    for command in COMMANDS:
        alone = build_parser(command)._subparsers._group_actions[0].choices
        assert command in alone


@pytest.mark.parametrize("grace", ["-1", "nan"])
def test_error_bad_reconnect_grace(grace: str) -> None:
    out = zendyn("run", "--ticks", "10", "--reconnect-grace", grace)
    _one_line_error(out, f"--reconnect-grace must be a number of seconds >= 0, got {grace}")


@pytest.mark.parametrize("worker_id", ["src", "sink"])
def test_error_reserved_worker_id(worker_id: str) -> None:
    """`src` and `sink` name the driver's ends of the links: a worker cannot take them."""
    out = zendyn("worker", "--run", "reserved1", "--id", worker_id)
    _one_line_error(out, f"worker id {worker_id!r} is reserved")


@pytest.mark.parametrize(
    ("batches", "pattern"),
    [("16,64", "--batches 16,64: with --peers, batch 1"), ("1,4096", "none above 1024")],
)
def test_error_peer_batches(batches: str, pattern: str) -> None:
    """The peers are measured at batch 1 and up to the largest of PEER_BATCHES only."""
    _one_line_error(zendyn("bench", "--peers", "dask", "--batches", batches), pattern)


@pytest.mark.parametrize("option", ["--telemetry-pairs", "--repeats"])
def test_error_bench_counts(option: str) -> None:
    """Telemetry's cost needs at least one run with it and one without; a row, one run."""
    _one_line_error(zendyn("bench", option, "0"), f"{option} 0: at least 1")
