"""A worker's raw batch times turned into spans in bulk equal the group-by-group account,
and are made only while something reads them."""

from __future__ import annotations

import numpy as np
import zenoh
from conftest import until
from zendyn.actors.core.levels import widen
from zendyn.actors.core.timing import Fired, Released, Timings
from zendyn.actors.core.worker_core import Counts
from zendyn.actors.data.bus import matched
from zendyn.actors.data.keys import RunKeys
from zendyn.actors.data.transport import zenoh_config
from zendyn.actors.data.wire import decode
from zendyn.actors.shells.worker_telemetry import WorkerTelemetry

# four groups: 0 and 1 read channel 0, group 2 reads channel 1 and group 0, group 3 reads
# groups 1 and 2; group 1's outputs go on link 0, group 3's on links 0 and 1
CHANNELS = [[0], [0], [1], []]
DEPS: list[list[int]] = [[], [], [0], [1, 2]]
LINKS = [[], [0], [], [0, 1]]
DEPTHS = [[1], [1, 2], [2], [3]]


def _by_hand(b: Released) -> tuple[list[list[float]], dict[int, list[float]]]:
    """Per group (avail, start, end, published), one group at a time, and the windows."""
    start, end = {}, {}
    for f in b.fired:
        at = f.start
        cycles = np.diff(f.stamps)
        for g, c in zip(f.groups, cycles, strict=True):
            share = c / cycles.sum() if cycles.sum() > 0 else 1 / len(f.groups)
            start[g], end[g] = at, at + f.took * share
            at = end[g]
    rows, windows = [], {}
    for g in range(len(DEPTHS)):
        avail = max([b.arrivals[c] for c in CHANNELS[g]] + [end[d] for d in DEPS[g]] + [0.0])
        published = max([end[g]] + [b.sends[k] for k in LINKS[g]])
        rows.append([avail, start[g], end[g], published])
        for d in DEPTHS[g]:
            widen(windows, d, avail, published)
    return rows, windows


def test_spans_and_windows_of_many_batches_equal_the_account_group_by_group() -> None:
    rng = np.random.default_rng(7)
    timings = Timings(CHANNELS, 2, DEPS, LINKS, 2, DEPTHS)
    batches = []
    for k in range(40):
        t0 = 100.0 + k
        arrivals = [t0, t0 + rng.uniform(0, 0.01), 0.0]
        if k % 2:  # all four groups in one call
            fired = [Fired((0, 1, 2, 3), t0 + 0.02, 0.004, np.cumsum(rng.integers(0, 9, 5)))]
        else:  # groups 0 and 1 first, 2 and 3 when the second channel came
            fired = [
                Fired((0, 1), t0 + 0.001, 0.002, np.array([5, 9, 20])),
                Fired((2, 3), t0 + 0.015, 0.003, np.array([0, 0, 0])),  # no cycle counter
            ]
        sends = [t0 + 0.03, t0 + 0.031, 0.0]
        batches.append(Released(16 * k, 16, arrivals, sends, fired))
        timings.add(batches[-1])
    taken = timings.take(offset=0.5)
    assert taken.spans.shape == (40 * 4, 7)
    assert not timings.released and timings.take().windows.rows() == []
    for k, b in enumerate(batches):
        rows, windows = _by_hand(b)
        got = taken.spans[4 * k : 4 * k + 4]
        assert (got[:, 0] == b.first).all() and (got[:, 1] == 16).all()
        assert got[:, 2].tolist() == [0, 1, 2, 3]
        np.testing.assert_allclose(got[:, 3:], np.array(rows) + 0.5, rtol=0, atol=1e-12)
        first, ticks, depths = taken.windows.rows()[k]
        assert (first, ticks) == (b.first, 16)
        assert depths.keys() == windows.keys()
        for d, (a, p) in windows.items():
            assert abs(depths[d][0] - a - 0.5) < 1e-12 and abs(depths[d][1] - p - 0.5) < 1e-12
    for k, b in enumerate(batches):  # a group starts exactly where the one before it ended
        for f in b.fired:
            got = taken.spans[4 * k : 4 * k + 4]
            assert got[f.groups[0], 4] == f.start + 0.5
            for g, h in zip(f.groups, f.groups[1:], strict=False):
                assert got[h, 4] == got[g, 5]
    busy = sum(f.took for b in batches for f in b.fired)
    assert abs(taken.busy.sum() - busy) < 1e-9


def test_a_swap_takes_the_released_batches_and_their_spans_come_later() -> None:
    """The worker swaps the released batches out under its lock and makes spans of them
    outside it: a batch released after the swap waits for the next one, and the spans of
    the swapped ones are what a take at the swap would have made."""
    fired = [Fired((0, 1, 2, 3), 1.02, 0.004, np.array([0, 1, 2, 3, 4]))]
    before = [Released(16 * k, 16, [1.0, 1.01, 0.0], [1.03, 1.031, 0.0], fired) for k in range(3)]
    twin, timings = (Timings(CHANNELS, 2, DEPS, LINKS, 2, DEPTHS) for _ in range(2))
    for b in before:
        timings.add(b)
        twin.add(b)
    swapped = timings.swap()
    late = Released(48, 16, [2.0, 2.01, 0.0], [2.03, 2.031, 0.0], fired)
    timings.add(late)
    assert swapped == before and list(timings.released) == [late]
    np.testing.assert_array_equal(timings.spans(swapped, 0.5).spans, twin.take(0.5).spans)
    assert timings.take().windows.firsts == [48]


def test_a_worker_makes_spans_only_while_something_subscribes_to_them() -> None:
    """With no subscriber on a worker's telemetry key (a real Zenoh session), a take keeps
    the kernel times and the batches for the stats' windows but makes no spans; with one,
    the spans of the next take are made and the flush delivers them, equal to `spans`'."""
    fired = [Fired((0, 1, 2, 3), 1.02, 0.004, np.array([0, 1, 3, 6, 10]))]
    batches = [Released(16 * k, 16, [1.0, 1.01, 0.0], [1.03, 1.031, 0.0], fired) for k in range(3)]
    timings = Timings(CHANNELS, 2, DEPS, LINKS, 2, DEPTHS)
    full = timings.spans(batches, 0.5)
    keys, phases = RunKeys("r1"), ["a", "b", "c", "d"]
    got: list[np.ndarray] = []
    with zenoh.open(zenoh_config()) as session:
        measured = WorkerTelemetry(publisher=session.declare_publisher(keys.telemetry("w0")))
        measured.take(timings, batches, phases, 0.5, telemetry=True, record_events=False)
        assert measured.spans == [] and measured.batches == 3
        np.testing.assert_allclose([measured.busy[p] for p in phases], full.busy, atol=1e-15)
        sub = session.declare_subscriber(
            keys.telemetry("w0"), lambda s: got.append(decode(s.payload.to_bytes()).values)
        )
        until(lambda: matched(measured.publisher), "the publisher to see its subscriber")
        measured.take(timings, batches, phases, 0.5, telemetry=True, record_events=False)
        measured.flush(session, keys, "w0", Counts(), spans=True)
        until(lambda: len(got) == 1, "the spans on the telemetry key")
        sub.undeclare()
    np.testing.assert_array_equal(got[0], full.spans)
    assert measured.batches == 6 and [b for _, b, _ in measured.kept] == [batches, batches]
