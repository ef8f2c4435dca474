"""Shared fixtures: robots (built-in arms and random URDFs) and random states."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from zendyn.schema import Robot, load_robot
from zendyn.schema.chains import random_urdf, write_urdf

STATES = 200  # random states per robot for every correctness check


def random_state(robot: Robot, seed: int, ticks: int = STATES) -> tuple[np.ndarray, ...]:
    """q within joint limits (or +-pi), dq, ddq and external loads, one row per tick."""
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    hi = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
    q = rng.uniform(lo, hi, (ticks, robot.n))
    dq = rng.uniform(-3, 3, (ticks, robot.n))
    ddq = rng.uniform(-5, 5, (ticks, robot.n))
    fext = rng.normal(scale=5.0, size=(ticks, robot.n, 6))
    return q, dq, ddq, fext


@pytest.fixture(scope="session")
def urdf_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("urdf")


@pytest.fixture(scope="session")
def random_robot(urdf_dir: Path):
    """Factory: a random robot from its URDF text, cached per arguments."""
    cache: dict[tuple, Robot] = {}

    def make(n: int, seed: int, **kw) -> Robot:
        key = (n, seed, tuple(sorted(kw.items())))
        if key not in cache:
            name = f"r{n}_{seed}_{abs(hash(key)) % 10**6}"
            cache[key] = load_robot(write_urdf(urdf_dir, name, random_urdf(n, seed, **kw)))
        return cache[key]

    return make


CLI = [sys.executable, "-m", "zendyn.actors.cli"]


def zendyn_json(*args: str, timeout: float = 300) -> dict:
    """Run `zendyn ARGS` (which must print one JSON object) and return the object."""
    out = subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout, check=True)
    return json.loads(out.stdout)
