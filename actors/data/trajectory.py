"""Trajectories that drive a run: built-in generators and files, produced slice by slice.

A `Trajectory` yields (q, dq, ddq, fext) for any tick range on demand, so a run of any
length holds only the ticks in flight. Generators:
- `sinusoid`: q_j = c_j + a_j sin(2 pi f_j t + phi_j) about the middle of each joint's range;
- `random`: independent random states within the joint limits (seeded per tick);
- `min-jerk`: quintic minimum-jerk segments through random waypoints within the limits;
- a file: `.npz` with arrays q, dq, ddq (ticks, n) and optional fext (ticks, links, 6), or
  `.csv` with 3n columns (q1..qn, dq1..dqn, ddq1..ddqn) or 3n + 6 links (then fext, 6 per
  link), an optional header row. A robot has as many links as coordinates, n, but for its
  mimic joints, which have links of their own.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol

import numpy as np
from zendyn.schema import InputError, Robot

__all__ = [
    "GENERATORS", "Cursor", "Source", "Trajectory", "load_trajectory", "make_trajectory",
]  # fmt: skip

GENERATORS = ("sinusoid", "random", "min-jerk")


class Source(Protocol):
    """What a run streams: `ticks` states of an n-coordinate robot, any range on demand
    (a `Trajectory`, or a live topic's states as they arrive)."""

    @property
    def n(self) -> int: ...

    @property
    def ticks(self) -> int: ...

    def slice(self, start: int, stop: int) -> tuple[np.ndarray, ...]: ...


@dataclass(frozen=True)
class Trajectory:
    """`ticks` states of an n-coordinate robot at `rate_hz`; `slice` computes any range.
    `links` is the rows of its loads (n unless the robot has mimic joints)."""

    kind: str
    n: int
    ticks: int
    rate_hz: float
    seed: int = 0
    links: int = 0  # 0: n
    data: tuple[np.ndarray, ...] | None = None  # file trajectories: q, dq, ddq[, fext]
    waypoints: np.ndarray | None = None  # min-jerk: (segments + 1, n)
    centre: np.ndarray | None = None  # sinusoid: per-joint centre, amplitude, frequency
    amplitude: np.ndarray | None = None
    frequency: np.ndarray | None = None
    stamps: np.ndarray | None = None  # a bag's: each tick's header stamp, int64 ns

    def __post_init__(self) -> None:
        if not (np.isfinite(self.rate_hz) and self.rate_hz > 0):
            msg = f"--rate must be a positive number of ticks per second, got {self.rate_hz}"
            raise InputError(msg)
        if not self.links:
            object.__setattr__(self, "links", self.n)

    @property
    def has_loads(self) -> bool:
        return self.data is not None and len(self.data) == 4

    def computed(self) -> Trajectory:
        """This trajectory with every state computed now and held (as a file's are): a
        benchmark's clock then times the run, not the generator's sines."""
        q, dq, ddq, fext = self.slice(0, self.ticks)
        return replace(self, data=(q, dq, ddq, fext) if self.has_loads else (q, dq, ddq))

    def slice(self, start: int, stop: int) -> tuple[np.ndarray, ...]:
        """(q, dq, ddq, fext) for ticks [start, stop); fext is zeros without loads."""
        stop = min(stop, self.ticks)
        t = np.arange(start, stop) / self.rate_hz
        if self.data is not None:
            q, dq, ddq = (a[start:stop] for a in self.data[:3])
            fext = self.data[3][start:stop] if self.has_loads else self._no_loads(len(t))
            return q, dq, ddq, fext
        if self.kind == "sinusoid":
            assert self.centre is not None and self.amplitude is not None
            w = 2 * np.pi * np.asarray(self.frequency)
            phase = w * t[:, None] + np.arange(self.n)
            sin = np.sin(phase)  # once: numpy's float64 sine is scalar code, ~15 ns a value
            q = self.centre + self.amplitude * sin
            dq = self.amplitude * w * np.cos(phase)
            ddq = -self.amplitude * w**2 * sin
        elif self.kind == "random":
            r = self._uniform(start, stop).reshape(-1, 3, self.n)
            assert self.centre is not None and self.amplitude is not None
            q, dq, ddq = self.centre + self.amplitude * r[:, 0], 2.0 * r[:, 1], 5.0 * r[:, 2]
        else:
            q, dq, ddq = self._min_jerk(t)
        return q, dq, ddq, self._no_loads(len(t))

    def _no_loads(self, ticks: int) -> np.ndarray:
        return np.zeros((ticks, self.links, 6))

    def _uniform(self, start: int, stop: int) -> np.ndarray:
        """Uniform(-1, 1) rows for ticks [start, stop), the same whatever the slicing."""
        block = 4096
        rows = []
        for b in range(start // block, -(-stop // block)):  # the blocks that [start, stop) touches
            rng = np.random.default_rng((self.seed, b))
            rows.append(rng.uniform(-1, 1, (block, 3 * self.n)))
        if not rows:
            return np.zeros((0, 3 * self.n))
        table = np.concatenate(rows)
        offset = (start // block) * block
        return table[start - offset : stop - offset]

    def _min_jerk(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        assert self.waypoints is not None
        segments = len(self.waypoints) - 1
        duration = self.ticks / self.rate_hz / segments
        seg = np.minimum((t // duration).astype(int), segments - 1)
        tau = (t - seg * duration) / duration
        a, b = self.waypoints[seg], self.waypoints[seg + 1]
        s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / duration
        dds = (60 * tau - 180 * tau**2 + 120 * tau**3) / duration**2
        d = b - a
        return a + s[:, None] * d, ds[:, None] * d, dds[:, None] * d


class Cursor:
    """Slices of a trajectory computed a block of ticks at a time (a generator's sines cost
    tens of µs a call: per batch of one tick, most of the driver's work). A slice inside
    the current block is a view of it; any other starts a new block there. The values are
    those of `Trajectory.slice`: every generator is elementwise in the tick."""

    def __init__(self, trajectory: Source, block: int = 4096) -> None:
        self.trajectory, self.block = trajectory, block
        self._at, self._arrays = (0, 0), trajectory.slice(0, 0)

    @property
    def n(self) -> int:
        return self.trajectory.n

    @property
    def ticks(self) -> int:
        return self.trajectory.ticks

    def slice(self, start: int, stop: int) -> tuple[np.ndarray, ...]:
        """(q, dq, ddq, fext) for ticks [start, stop), as `Trajectory.slice`."""
        lo, arrays = self.block_of(start, stop)
        return tuple(a[start - lo : stop - lo] for a in arrays)

    def block_of(self, start: int, stop: int) -> tuple[int, tuple[np.ndarray, ...]]:
        """The block that holds ticks [start, stop): its first tick and its arrays (the same
        objects until another block starts, so what is derived from them can be kept)."""
        lo, hi = self._at
        if not lo <= start <= stop <= hi:
            lo, hi = start, min(self.trajectory.ticks, max(stop, start + self.block))
            self._at, self._arrays = (lo, hi), self.trajectory.slice(lo, hi)
        return lo, self._arrays


def _range(robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """Centre and half-width of each joint's range (+-pi for unbounded, 0.5 m prismatic)."""
    default = np.where(robot.coordinate_prismatic(), 0.5, np.pi)
    lo = np.where(np.isfinite(robot.lower), robot.lower, -default)
    hi = np.where(np.isfinite(robot.upper), robot.upper, default)
    return (lo + hi) / 2, (hi - lo) / 2


def make_trajectory(
    robot: Robot, kind: str, ticks: int, rate_hz: float = 1000.0, seed: int = 0,
    amplitude: float = 0.8, frequency_hz: tuple[float, float] = (0.2, 1.0), waypoints: int = 4,
) -> Trajectory:  # fmt: skip
    """A built-in trajectory of `ticks` states for `robot`. `amplitude`: of the sinusoids, a
    fraction of each joint's half range; `frequency_hz`: the range the sinusoids' frequencies
    are drawn from; `waypoints`: of the minimum-jerk path (at least 2)."""
    if ticks < 1:
        msg = f"--ticks must be at least 1, got {ticks}"
        raise InputError(msg)
    centre, half = _range(robot)
    rng = np.random.default_rng(seed)
    if kind == "sinusoid":
        freq = rng.uniform(*frequency_hz, robot.n)
        return Trajectory(
            kind, robot.n, ticks, rate_hz, seed, robot.links, centre=centre,
            amplitude=amplitude * half, frequency=freq,
        )  # fmt: skip
    if kind == "random":
        return Trajectory(
            kind, robot.n, ticks, rate_hz, seed, robot.links, centre=centre, amplitude=0.9 * half
        )
    if kind == "min-jerk":
        points = centre + 0.8 * half * rng.uniform(-1, 1, (max(2, waypoints), robot.n))
        return Trajectory(kind, robot.n, ticks, rate_hz, seed, robot.links, waypoints=points)
    msg = (
        f"unknown trajectory {kind!r}: expected one of {', '.join(GENERATORS)} or a .npz/.csv file"
    )
    raise InputError(msg)


def _checked(name: str, arr: np.ndarray, shape: tuple[int, ...], path: Path) -> np.ndarray:
    if arr.shape[1:] != shape or arr.ndim != len(shape) + 1:
        msg = (
            f"{path}: {name} has shape {arr.shape}, expected (ticks, {', '.join(map(str, shape))})"
        )
        raise InputError(msg)
    if not np.isfinite(arr).all():
        msg = f"{path}: {name} has a non-finite value (NaN or inf)"
        raise InputError(msg)
    return arr


def load_trajectory(path: Path, robot: Robot, rate_hz: float = 1000.0) -> Trajectory:
    """A trajectory file (.npz or .csv); raises `InputError` with one line on any problem."""
    n, links = robot.n, robot.links
    if not path.is_file():
        msg = f"trajectory file not found: {path}"
        raise InputError(msg)
    try:
        if path.suffix == ".npz":
            with np.load(path) as f:
                missing = [k for k in ("q", "dq", "ddq") if k not in f]
                if missing:
                    msg = (
                        f"{path}: missing arrays {missing} (expected q, dq, ddq and optional fext)"
                    )
                    raise InputError(msg)
                arrays = [np.asarray(f[k], dtype=float) for k in ("q", "dq", "ddq")]
                loads = np.asarray(f["fext"], dtype=float) if "fext" in f else None
        elif path.suffix == ".csv":
            text = path.read_text().splitlines()
            skip = 1 if text and any(c.isalpha() and c not in "eE" for c in text[0]) else 0
            table = np.loadtxt(path, delimiter=",", skiprows=skip, ndmin=2)
            full = 3 * n + 6 * links
            if table.shape[1] not in (3 * n, full):
                want = f"{3 * n} (q, dq, ddq) or {full} (with fext) for {n} joints"
                msg = f"{path}: {table.shape[1]} columns, expected {want}"
                raise InputError(msg)
            arrays = [table[:, a * n : (a + 1) * n] for a in range(3)]
            loads = table[:, 3 * n :].reshape(-1, links, 6) if table.shape[1] == full else None
        else:
            msg = f"{path}: unknown trajectory format {path.suffix!r}, expected .npz or .csv"
            raise InputError(msg)
    except (OSError, ValueError) as exc:
        msg = f"cannot read trajectory {path}: {str(exc).splitlines()[0]}"
        raise InputError(msg) from None
    data = [_checked(k, a, (n,), path) for k, a in zip(("q", "dq", "ddq"), arrays, strict=True)]
    if loads is not None:
        data.append(_checked("fext", loads, (links, 6), path))
    ticks = {len(a) for a in data}
    if len(ticks) != 1 or 0 in ticks:
        msg = f"{path}: arrays have different or zero tick counts {sorted(ticks)}"
        raise InputError(msg)
    return Trajectory("file", n, ticks.pop(), rate_hz, links=links, data=tuple(data))
