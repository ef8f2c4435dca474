"""The worker's state machine: its decisions asserted exactly, with no I/O at all."""

from __future__ import annotations

from zendyn.actors.state import (
    Duplicate,
    Expire,
    Fire,
    Fires,
    Release,
    Send,
    Wiring,
    WorkerState,
    merge_fires,
)

# Two channels; group 0 needs a, group 1 needs a and b; the link to x needs group 0 only.
WIRING = Wiring(channels=("a", "b"), group_needs=(0b01, 0b11), link_needs={"x": 0b01})


def test_groups_fire_as_soon_as_their_inputs_are_there() -> None:
    s = WorkerState(WIRING)
    assert s.arrived(0, "a", now=0.0) == [Fire(0, 0), Send(0, "x")]
    assert s.arrived(0, "b", now=0.1) == [Fire(0, 1), Release(0)]
    assert s.pending == {}


def test_order_of_arrival_does_not_matter() -> None:
    s = WorkerState(WIRING)
    assert s.arrived(5, "b", now=0.0) == []
    assert s.arrived(5, "a", now=0.0) == [Fire(5, 0), Fire(5, 1), Send(5, "x"), Release(5)]


def test_batches_are_independent() -> None:
    s = WorkerState(WIRING)
    assert s.arrived(0, "a", 0.0) == [Fire(0, 0), Send(0, "x")]
    assert s.arrived(16, "a", 0.0) == [Fire(16, 0), Send(16, "x")]
    assert s.arrived(16, "b", 0.0) == [Fire(16, 1), Release(16)]
    assert set(s.pending) == {0}


def test_duplicates_are_suppressed_before_and_after_release() -> None:
    s = WorkerState(WIRING)
    s.arrived(0, "a", 0.0)
    assert s.arrived(0, "a", 0.0) == [Duplicate(0, "a")]
    s.arrived(0, "b", 0.0)
    assert s.arrived(0, "b", 0.0) == [Duplicate(0, "b")]
    assert s.arrived(0, "a", 0.0) == [Duplicate(0, "a")]


def test_released_memory_is_bounded() -> None:
    s = WorkerState(WIRING, remember=3)
    for batch in range(10):
        s.arrived(batch, "a", 0.0)
        s.arrived(batch, "b", 0.0)
    assert list(s.released) == [7, 8, 9]


def test_expiry_reports_the_missing_channels() -> None:
    s = WorkerState(WIRING, expire_after=1.0)
    s.arrived(0, "a", now=10.0)
    s.arrived(1, "b", now=10.5)
    assert s.expire(now=10.9) == []
    assert s.expire(now=11.2) == [Expire(0, ("b",))]
    assert s.expire(now=12.0) == [Expire(1, ("a",))]
    assert s.pending == {}


def test_a_sink_with_no_groups_releases_when_every_channel_arrived() -> None:
    s = WorkerState(Wiring(("w:a", "w:b"), (), {}))
    assert s.arrived(0, "w:b", 0.0) == []
    assert s.arrived(0, "w:a", 0.0) == [Release(0)]


def test_merge_fires_keeps_the_order_and_joins_only_runs_of_one_batch() -> None:
    todo = [Fire(0, 0), Fire(0, 1), Send(0, "x"), Fire(0, 2), Fire(16, 0), Fire(16, 3), Release(0)]
    assert merge_fires(todo) == [
        Fires(0, (0, 1)), Send(0, "x"), Fires(0, (2,)), Fires(16, (0, 3)), Release(0),
    ]  # fmt: skip
    assert merge_fires([Send(0, "x")]) == [Send(0, "x")]
    assert merge_fires([]) == []
