"""The compiled kernels: the arithmetic of every built-in node kind
(zendyn.schema.compute.arithmetic), as machine code (numba), and the dispatcher that runs a
plan's nodes.

A plan lays every node's value out as rows of one buffer V of shape (rows, ticks): ticks
last, so each inner loop runs over a contiguous vector of ticks, which the compiler
vectorises where that pays (see PYTHON_KERNELS), and no kernel allocates anything per
node. A node is lowered by its kind to an operation code, the rows it reads (`args`) and
its constants (`pars`); `run` executes a range of such nodes over the batch, TILE ticks at
a time (docs/schema.md has the measurements behind TILE: passes over whole batches beat
tiles that fit in L2);
`run_groups` runs several groups in one call and tells how the call's time split between
them (a worker fires every ready group of a batch so, with its spans kept). The same
functions run uncompiled, on counting numbers, to count each node's scalar operations
(zendyn.schema.compute.counting).
"""

from __future__ import annotations

import contextlib
import hashlib
import signal
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numba
import numpy as np
from llvmlite import ir
from numba.core import cgutils
from numba.extending import intrinsic

from ..errors import InputError
from ..notice import stderr, told_if_slow
from . import arithmetic
from .arithmetic import (
    constant,
    derivative,
    dot,
    gravity,
    inertia,
    linear,
    loads,
    quadratic,
    second_derivative,
    symmetric,
    times_inertia,
    traces,
    transform,
)  # fmt: skip

__all__ = [
    "OPS", "SCRATCH_ROWS", "TILE", "Entry", "compile_kernels", "fuse", "padded", "run",
    "run_groups",
]  # fmt: skip

SCRATCH_ROWS = 3  # per tick, the most any kernel keeps between its loops (w = R a)
TILE = 1024  # ticks per pass over the nodes (longer loops won over cache-sized tiles)


def _jit(fn: Callable[..., None]) -> Any:
    """Compiled with numba, cached on disk (every process of a machine shares the cache);
    fused multiply-adds allowed, no other reordering of the arithmetic."""
    return numba.njit(cache=True, nogil=True, fastmath={"contract"})(fn)


# Operation codes, in the order of OPS (the index is the code a plan stores per node), and
# whether the kernel takes its tick bounds unsigned. Numba wraps a negative index around, so a
# loop over signed ticks is not vectorised; over unsigned ones it is (AVX2), and the traces,
# dA·H and the sums ran 1.3-2x faster. The transform (twelve rows a tick from one loop) ran
# slower vectorised and keeps signed bounds; the derivatives pay once they work column by
# column (docs/schema.md has the figures).
PYTHON_KERNELS: tuple[tuple[str, Callable[..., None], bool], ...] = (
    ("constant", constant, True),
    ("inertia", inertia, True),
    ("gravity", gravity, True),
    ("transform", transform, False),
    ("derivative", derivative, True),
    ("second_derivative", second_derivative, True),
    ("times_inertia", times_inertia, True),
    ("dot", dot, True),
    ("linear", linear, True),
    ("quadratic", quadratic, True),
    ("loads", loads, True),
    ("traces", traces, True),
    ("symmetric", symmetric, True),
)
OPS = {name: code for code, (name, _, _) in enumerate(PYTHON_KERNELS)}
_COMPILED = tuple(_jit(fn) for _, fn, _ in PYTHON_KERNELS)
(
    _constant, _inertia, _gravity, _transform, _derivative, _second, _times_inertia, _dot,
    _linear, _quadratic, _loads, _traces, _symmetric,
) = _COMPILED  # fmt: skip


# A lowered node: its kernel, first output row, the rows it reads, its constants.
Entry = tuple[str, int, list[int], list[float]]


def _merge(entries: list[Entry], joins: Callable[[Entry, Entry], Entry | None]) -> list[Entry]:
    """`entries` with each one that `joins` the entry before it folded into that entry."""
    out: list[Entry] = []
    for entry in entries:
        joined = joins(out[-1], entry) if out else None
        if joined is None:
            out.append(entry)
        else:
            out[-1] = joined
    return out


def _one_more_y(last: Entry, new: Entry) -> Entry | None:
    """A trace of the same X as a row of traces `last`, into the row after it."""
    (op, row, args, _), (new_op, new_row, new_args, _) = last, new
    one_x = op == new_op == "traces" and args[0] == 1 and new_args[:2] == [1, 1]
    if one_x and new_args[2] == args[2] and new_row == row + args[1]:
        return "traces", row, [1, args[1] + 1, *args[2:], new_args[3]], []
    return None


def _one_more_x(last: Entry, new: Entry) -> Entry | None:
    """A row of traces with the Ys of block `last`, into the rows after it."""
    (op, row, args, _), (new_op, new_row, new_args, _) = last, new
    if not op == new_op == "traces":
        return None
    nx, ny = args[0], args[1]
    if new_args[0] == 1 and args[2 + nx :] == new_args[3:] and new_row == row + nx * ny:
        return "traces", row, [nx + 1, ny, *args[2 : 2 + nx], new_args[2], *args[2 + nx :]], []
    return None


def fuse(entries: list[Entry]) -> list[Entry]:
    """One group's lowered nodes with the traces that lie side by side as one `traces`
    entry: traces of one X into consecutive rows make a row, rows with the same Ys one after
    another a block (a link's c elements), which `traces` computes two by two."""
    return _merge(_merge(entries, _one_more_y), _one_more_x)


@_jit
def _run(V, ticks, first, last, ops, outs, arg_at, args, par_at, pars, tile):  # type: ignore[no-untyped-def]
    """Nodes first..last-1 of a lowered program over ticks 0..ticks-1 of V, tile by tile."""
    S = np.empty((SCRATCH_ROWS, min(tile, max(ticks, 1))))
    for t0 in range(0, ticks, tile):
        t1 = min(ticks, t0 + tile)
        u0, u1 = np.uint64(t0), np.uint64(t1)  # the bounds of the vectorised kernels
        for e in range(first, last):
            op, out, a, p = ops[e], outs[e], arg_at[e], par_at[e]
            if op == 0:
                _constant(V, u0, u1, out, args, a, pars, p, S)
            elif op == 1:
                _inertia(V, u0, u1, out, args, a, pars, p, S)
            elif op == 2:
                _gravity(V, u0, u1, out, args, a, pars, p, S)
            elif op == 3:
                _transform(V, t0, t1, out, args, a, pars, p, S)
            elif op == 4:
                _derivative(V, u0, u1, out, args, a, pars, p, S)
            elif op == 5:
                _second(V, u0, u1, out, args, a, pars, p, S)
            elif op == 6:
                _times_inertia(V, u0, u1, out, args, a, pars, p, S)
            elif op == 7:
                _dot(V, u0, u1, out, args, a, pars, p, S)
            elif op == 8:
                _linear(V, u0, u1, out, args, a, pars, p, S)
            elif op == 9:
                _quadratic(V, u0, u1, out, args, a, pars, p, S)
            elif op == 10:
                _loads(V, u0, u1, out, args, a, pars, p, S)
            elif op == 11:
                _traces(V, u0, u1, out, args, a, pars, p, S)
            else:
                _symmetric(V, u0, u1, out, args, a, pars, p, S)


@intrinsic
def _cycles(typingctx):  # type: ignore[no-untyped-def]
    """The CPU's cycle counter (LLVM's readcyclecounter: the TSC on x86; 0 where a target
    has none): cheap enough to read between two groups inside a compiled call."""

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        counter = ir.FunctionType(ir.IntType(64), [])
        fn = cgutils.get_or_insert_function(builder.module, counter, "llvm.readcyclecounter")
        return builder.call(fn, [])

    return numba.types.int64(), codegen


@_jit
def _run_groups(V, ticks, bounds, ops, outs, arg_at, args, par_at, pars, tile, stamps):  # type: ignore[no-untyped-def]
    """Node ranges bounds[g] = (first, last) one after another, the cycle counter read
    before the first (stamps[0]) and after each (stamps[g + 1])."""
    stamps[0] = _cycles()
    for g in range(bounds.shape[0]):
        _run(V, ticks, bounds[g, 0], bounds[g, 1], ops, outs, arg_at, args, par_at, pars, tile)
        stamps[g + 1] = _cycles()


_SIG = (
    "void(float64[:, ::1], {tick}, {tick}, int64, int64[::1], int64, float64[::1], int64,"
    " float64[:, ::1])"
)
_RUN_SIG = (
    "void(float64[:, ::1], int64, int64, int64, int64[::1], int64[::1], int64[::1], int64[::1],"
    " int64[::1], float64[::1], int64)"
)
_GROUPS_SIG = (
    "void(float64[:, ::1], int64, int64[:, ::1], int64[::1], int64[::1], int64[::1], int64[::1],"
    " int64[::1], float64[::1], int64, int64[::1])"
)
_ready = threading.Lock()
_compiled = False
COMPILE_NOTICE_S = 1.0  # say that the kernels compile if it takes longer than this


def _name_the_failure() -> None:
    """Compile the kernels one by one and raise `InputError` naming the first that fails
    (or the dispatcher, if they all compile)."""
    current = "the dispatcher"
    try:
        for (name, _, unsigned), kernel in zip(PYTHON_KERNELS, _COMPILED, strict=True):
            current = name
            kernel.compile(_SIG.format(tick="uint64" if unsigned else "int64"))
        current = "the dispatcher"
        _run.compile(_RUN_SIG)
        _run_groups.compile(_GROUPS_SIG)
    except Exception as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        msg = f"compiling kernel {current} failed: {first}"
        raise InputError(msg) from None


def _compile_dispatchers() -> None:
    """Compile (or load) the dispatchers with their kernels. Numba checks a cached function
    against its own file only, so the dispatchers' cached code, which holds the kernels,
    would outlive a change to zendyn.schema.compute.arithmetic alone: the arithmetic's digest is
    kept beside that cache, and a cache compiled from other arithmetic is dropped first."""
    stamp = Path(_run._cache._cache_path) / "arithmetic.sha256"
    digest = hashlib.sha256(Path(arithmetic.__file__).read_bytes()).hexdigest()
    stale = not stamp.is_file() or stamp.read_text() != digest
    if stale:
        for dispatcher in (_run, _run_groups):
            dispatcher._cache.flush()
    _run.compile(_RUN_SIG)  # with its kernels; from the cache, in one load
    _run_groups.compile(_GROUPS_SIG)
    if stale:
        with contextlib.suppress(OSError):  # an unwritable cache: numba cannot keep it either
            stamp.write_text(digest)
    _first_calls()


def _first_calls() -> None:
    """Call each dispatcher once on no node and no tick: a dispatcher's first call types
    its arguments through a module numpy imports on first use (numpy.ma, about 20 ms here),
    which a worker's first batch would otherwise wait for."""
    V, ints, floats = np.zeros((1, 8)), np.zeros(0, dtype=np.int64), np.zeros(0)
    _run(V, 0, 0, 0, ints, ints, ints, ints, ints, floats, TILE)
    no_groups = np.zeros((0, 2), dtype=np.int64)
    stamps = np.zeros(1, dtype=np.int64)
    _run_groups(V, 0, no_groups, ints, ints, ints, ints, ints, floats, TILE, stamps)


@contextlib.contextmanager
def _signals_after() -> Iterator[None]:
    """Numba loads and compiles through ctypes callbacks, where a KeyboardInterrupt (Ctrl-C,
    or the CLI's SIGTERM) is printed and swallowed: the process would go on as if never
    told. In the main thread, a SIGINT or SIGTERM that comes meanwhile is raised after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    came: list[int] = []
    held = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s, handler in held.items():
        if callable(handler):  # a signal ignored, or the default's, is left as it is
            signal.signal(s, lambda signum, _frame: came.append(signum))
    try:
        yield
    finally:
        for s, handler in held.items():
            if callable(handler):
                signal.signal(s, handler)
        if came:
            signal.raise_signal(came[0])


def compile_kernels(progress: Callable[[str], None] | None = None) -> float:
    """Compile (or load from numba's on-disk cache) every kernel and the dispatcher, once
    per process; returns the seconds it took. If that takes longer than COMPILE_NOTICE_S
    (the first run on a machine), `progress` (default: stderr) is told. A failure is one
    line naming the kernel (`InputError`)."""
    global _compiled
    with _ready:
        if _compiled:
            return 0.0
        say = progress or stderr
        slow = "preparing the kernels (compiled on a machine's first run, loaded after)"
        with _signals_after(), told_if_slow(COMPILE_NOTICE_S, slow, say) as step:
            try:
                _compile_dispatchers()
            except Exception:  # numba's errors are many classes: find the kernel, say it
                _name_the_failure()
                raise
        if step.told:  # a busy machine can take that long to load the cache
            compiled = any(d.stats.cache_misses for d in (_run, _run_groups))
            how = "compiled" if compiled else "loaded from the cache"
            say(f"kernels {how} in {step.seconds:.1f} s")
        _compiled = True
        return step.seconds


def padded(ticks: int) -> int:
    """A row length for `ticks`: whole cache lines (8 doubles), and an odd number of them,
    so that rows do not fall on the same cache sets (a stride of 1024 doubles would)."""
    lines = -(-ticks // 8)
    return 8 * (lines + 1 - lines % 2)


def run(V: np.ndarray, ticks: int, first: int, last: int, program: Any) -> None:
    """Evaluate nodes first..last-1 of `program` (a plan's lowered nodes) over the first
    `ticks` columns of V (rows of `padded(ticks)`)."""
    if not _compiled:
        compile_kernels()
    _run(V, ticks, first, last, program.ops, program.outs, program.arg_at, program.args,
         program.par_at, program.pars, TILE)  # fmt: skip


def run_groups(V: np.ndarray, ticks: int, bounds: np.ndarray, program: Any) -> np.ndarray:
    """Evaluate node ranges `bounds` (G, 2) of `program` one after another in one compiled
    call (as `run` does each); returns the cycle counter before the first range and after
    each (G + 1 int64: the differences say how the call's time split; all equal where the
    CPU has no counter). Kept raw: a worker turns them into times in bulk, later."""
    if not _compiled:
        compile_kernels()
    stamps = np.empty(len(bounds) + 1, dtype=np.int64)
    _run_groups(V, ticks, bounds, program.ops, program.outs, program.arg_at, program.args,
                program.par_at, program.pars, TILE, stamps)  # fmt: skip
    return stamps
