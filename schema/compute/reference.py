"""The reference evaluator: the whole schema in one process, vectorised over ticks and nodes.

It is the single-process baseline of every benchmark and the oracle of the actor runtime.
Inverse dynamics gives Q_D = rnea(q, dq, ddq, fext); forward dynamics solves (1) for ddq,
equivalent to Pinocchio's aba(q, dq, tau, fext).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..model.build import Schema, build_schema
from ..model.nodes import NodeId
from ..model.products import quadratic_form
from ..model.robot import Robot
from .plan import Layout, Plan, Values

__all__ = [
    "CHUNK_BYTES",
    "CHUNK_FLOOR",
    "CHUNK_TICKS",
    "Dynamics",
    "Evaluator",
    "as_batch",
    "chunk_ticks",
    "forward_dynamics",
    "inverse_dynamics",
]

CHUNK_TICKS = 256  # at most this many ticks per pass of a large batch, halved until
CHUNK_BYTES = 16 << 20  # their values fit in this (measured: docs/schema.md; above the 8 MiB
CHUNK_FLOOR = 16  # L3, as a pass reads a few rows at a time), but no fewer than this


def chunk_ticks(plan: Layout) -> int | None:
    """Ticks of a large batch to evaluate at a time, in a buffer of their own: CHUNK_TICKS,
    halved until that many ticks' values fit in CHUNK_BYTES, so a pass's rows stay in cache
    (UR5 and Panda 256, the 12-joint chain 128); None (the whole batch) for a plan too large
    for CHUNK_FLOOR ticks. docs/schema.md measures it."""
    chunk = CHUNK_TICKS
    while chunk > CHUNK_FLOOR and 8 * plan.height * chunk > CHUNK_BYTES:
        chunk //= 2
    return chunk if 8 * plan.height * chunk <= CHUNK_BYTES else None


def as_batch(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    """`value` as a float array (B, *shape); a single (*shape) value becomes B = 1.

    Raises `InputError` naming the argument for a wrong shape or a NaN/inf entry.
    """
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        msg = f"{name} must be numbers of shape {shape} or (ticks, {', '.join(map(str, shape))})"
        raise InputError(msg) from None
    if arr.shape == shape:
        arr = arr[None]
    if arr.ndim != len(shape) + 1 or arr.shape[1:] != shape:
        want = f"({', '.join(map(str, shape))})" if len(shape) > 1 else f"{shape[0]} values"
        msg = f"{name} has shape {arr.shape}: expected {want} per tick"
        raise InputError(msg)
    bad = ~np.isfinite(arr)
    if bad.any():
        tick, *where = np.argwhere(bad)[0]
        msg = f"{name} has a non-finite value ({arr[(tick, *where)]}) at tick {tick}, index {where}"
        raise InputError(msg)
    return arr


@dataclass(frozen=True)
class Dynamics:
    """Results for B ticks: Q_D (tau), [M], {dq}^T[C_s]{dq}, Q_G, Q_F and Q_s, each (B, n[, n])."""

    tau: np.ndarray
    M: np.ndarray
    coriolis: np.ndarray
    QG: np.ndarray
    QF: np.ndarray
    Q: np.ndarray

    @property
    def tau_model(self) -> np.ndarray:
        """Q_s - Q_Gs - Q_Fs: the drive force without extensions' terms (Pinocchio's rnea)."""
        return self.Q - self.QG - self.QF

    @property
    def gravity(self) -> np.ndarray:
        """The generalised gravity torque with Pinocchio's sign: rnea(q, 0, 0) = -Q_G."""
        return -self.QG


Results = dict[str, tuple[slice, tuple[int, ...]]]  # name -> its columns in a gather, shape


class Evaluator:
    """A workspace for one schema (Pinocchio's `Data`): its plan, constants and buffers.

    `Evaluator.restored` makes one from a stored plan (zendyn.schema.compute.stored) without the
    schema's nodes, which it builds only if `schema` is asked for."""

    def __init__(self, schema: Schema) -> None:
        self._schema: Schema | None = schema
        self.robot, self.gravity = schema.robot, schema.gravity
        self.granularity = schema.granularity
        plan = Plan(schema)
        self.plan: Layout = plan
        self.constants: Mapping[str, np.ndarray] = plan.constants()
        self._workspace: dict[int, Values] = {}  # batch size -> value arrays, reused
        n = schema.n
        rows = {k: [NodeId(k, (s,)) for s in range(1, n + 1)] for k in ("QD", "M", "QG", "QF", "Q")}
        rows["dqCdq"] = [quadratic_form(schema, s) for s in range(1, n + 1)]
        # The results' rows in the plan's buffer, gathered in one step per chunk: name ->
        # its columns in that gather and its shape per tick (joints x the node's shape).
        columns: list[np.ndarray] = []
        self.results: Results = {}
        at = 0
        for name, ids in rows.items():
            size = int(np.prod(plan.shapes[ids[0].kind], dtype=np.int64))
            columns += [np.arange(plan.row(i), plan.row(i) + size) for i in ids]
            shape = (len(ids), *plan.shapes[ids[0].kind])
            self.results[name] = (slice(at, at + len(ids) * size), shape)
            at += len(ids) * size
        self.gather = np.concatenate(columns)

    @classmethod
    def restored(
        cls,
        robot: Robot,
        gravity: np.ndarray,
        granularity: str,
        plan: Layout,
        constants: Mapping[str, np.ndarray],
        gather: np.ndarray,
        results: Results,
    ) -> Evaluator:
        """An evaluator from a stored plan: `constants` per constant kind, and where the
        results are in the buffer (`gather`, `results`, as `__init__` finds them)."""
        ev = cls.__new__(cls)
        ev._schema, ev.robot, ev.gravity, ev.granularity = None, robot, gravity, granularity
        ev.plan, ev.constants, ev._workspace = plan, constants, {}
        ev.gather, ev.results = gather, results
        return ev

    @property
    def schema(self) -> Schema:
        """The schema evaluated (a restored evaluator builds it on first use)."""
        if self._schema is None:
            self._schema = build_schema(self.robot, self.gravity, (), self.granularity)
        return self._schema

    def _given(
        self, q: object, dq: object, ddq: object, fext: object | None
    ) -> dict[str, np.ndarray]:
        """The inputs of a batch, checked: q, dq, ddq (B, n) and fext (B, links, 6)."""
        n = self.robot.n
        given = {
            "q": as_batch("q", q, (n,)),
            "dq": as_batch("dq", dq, (n,)),
            "ddq": as_batch("ddq", ddq, (n,)),
        }
        batch = given["q"].shape[0]
        if batch == 0:
            msg = "q has no ticks: a batch needs at least one"
            raise InputError(msg)
        for name, arr in given.items():
            if arr.shape[0] != batch:
                msg = f"{name} has {arr.shape[0]} ticks, q has {batch}"
                raise InputError(msg)
        loads = (self.robot.links, 6)  # a row per link, mimic joints' links included
        given["fext"] = np.zeros((batch, *loads)) if fext is None else as_batch("fext", fext, loads)
        if given["fext"].shape[0] != batch:
            msg = f"fext has {given['fext'].shape[0]} ticks, q has {batch}"
            raise InputError(msg)
        return given

    def _evaluate(self, given: dict[str, np.ndarray], reuse: bool) -> Values:
        plan = self.plan
        batch = len(given["q"])
        values = self._workspace.get(batch) if reuse else None
        if values is None:
            values = plan.fill(plan.allocate(batch), self.constants)
            if reuse:
                self._workspace[batch] = values
        for name, arr in given.items():
            values[name][0] = arr.transpose(*range(1, arr.ndim), 0)  # ticks last
        return plan.run(values)

    def values(
        self, q: object, dq: object, ddq: object, fext: object | None = None, reuse: bool = False
    ) -> Values:
        """Every node's value for a batch of ticks, per kind (see `Plan`).

        With `reuse`, the arrays are the evaluator's workspace for that batch size (no
        allocation, no page faults), overwritten by the next call.
        """
        return self._evaluate(self._given(q, dq, ddq, fext), reuse)

    @property
    def chunk(self) -> int | None:
        """Ticks `__call__` evaluates at a time (`chunk_ticks` of its plan)."""
        return chunk_ticks(self.plan)

    def __call__(self, q: object, dq: object, ddq: object, fext: object | None = None) -> Dynamics:
        """Inverse dynamics of a batch: equivalent to Pinocchio's rnea, crba and nle. A
        large batch is evaluated `chunk` ticks at a time, in a workspace that stays in
        cache, and only the results are kept."""
        given = self._given(q, dq, ddq, fext)
        batch = len(given["q"])
        step = self.chunk or batch
        results = np.empty((batch, len(self.gather)))  # every result of a tick side by side
        for at in range(0, batch, step):
            v = self._evaluate({k: a[at : at + step] for k, a in given.items()}, reuse=True)
            results[at : at + step] = v.flat[self.gather, : v.ticks].T
        out = {name: results[:, cols].reshape(batch, *shape)
               for name, (cols, shape) in self.results.items()}  # fmt: skip
        return Dynamics(
            tau=out["QD"], M=out["M"], coriolis=out["dqCdq"], QG=out["QG"], QF=out["QF"],
            Q=out["Q"],
        )  # fmt: skip

    def forward(self, q: object, dq: object, tau: object, fext: object | None = None) -> np.ndarray:
        """Forward dynamics ddq = [M]^-1 (Q_D - Q_D(q, dq, 0)): Pinocchio's aba.

        Q_D(q, dq, 0) = {dq}^T[C]{dq} - Q_G - Q_F (+ extensions' terms, which must not
        depend on ddq).
        """
        n = self.robot.n
        tau_b = as_batch("tau", tau, (n,))
        d = self(q, dq, np.zeros_like(tau_b), fext)
        try:
            return np.linalg.solve(d.M, (tau_b - d.tau)[..., None])[..., 0]
        except np.linalg.LinAlgError:
            tick = next((b for b in range(len(d.M)) if np.linalg.matrix_rank(d.M[b]) < n), 0)
            robot = self.robot
            idle = [robot.coordinates[j] for j in np.flatnonzero(np.diag(d.M[tick]) <= 0.0)]
            why = f"{', '.join(idle)} move no mass" if idle else "it has no inverse"
            msg = (
                f"forward dynamics: the inertia matrix of {robot.name} is singular at tick"
                f" {tick} ({why})"
            )
            raise InputError(msg) from None


def inverse_dynamics(
    schema: Schema, q: object, dq: object, ddq: object, fext: object | None = None
) -> Dynamics:
    """One-shot inverse dynamics (builds an `Evaluator`; keep one for repeated calls)."""
    return Evaluator(schema)(q, dq, ddq, fext)


def forward_dynamics(
    schema: Schema, q: object, dq: object, tau: object, fext: object | None = None
) -> np.ndarray:
    """One-shot forward dynamics (builds an `Evaluator`; keep one for repeated calls)."""
    return Evaluator(schema).forward(q, dq, tau, fext)
