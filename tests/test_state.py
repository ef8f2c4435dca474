"""The worker's state machine: its decisions asserted exactly, with no I/O at all."""

from __future__ import annotations

from zendyn.actors.core.state import Advance, Duplicate, Expire, Wiring, WorkerState

# Two channels; group 0 needs a, group 1 needs a and b; the link to x needs group 0 only.
WIRING = Wiring(channels=("a", "b"), group_needs=(0b01, 0b11), link_needs={"x": 0b01})


def test_groups_fire_as_soon_as_their_inputs_are_there() -> None:
    s = WorkerState(WIRING)
    assert s.arrived(0, "a", now=0.0) == Advance(0, (0,), ("x",))
    assert s.arrived(0, "b", now=0.1) == Advance(0, (1,), (), release=True)
    assert s.pending == {}


def test_order_of_arrival_does_not_matter() -> None:
    s = WorkerState(WIRING)
    assert s.arrived(5, "b", now=0.0) == Advance(5)
    assert s.arrived(5, "a", now=0.0) == Advance(5, (0, 1), ("x",), release=True)


def test_batches_are_independent() -> None:
    s = WorkerState(WIRING)
    assert s.arrived(0, "a", 0.0) == Advance(0, (0,), ("x",))
    assert s.arrived(16, "a", 0.0) == Advance(16, (0,), ("x",))
    assert s.arrived(16, "b", 0.0) == Advance(16, (1,), (), release=True)
    assert set(s.pending) == {0}


def test_duplicates_are_suppressed_before_and_after_release() -> None:
    s = WorkerState(WIRING)
    s.arrived(0, "a", 0.0)
    assert s.arrived(0, "a", 0.0) == Duplicate(0, "a")
    s.arrived(0, "b", 0.0)
    assert s.arrived(0, "b", 0.0) == Duplicate(0, "b")
    assert s.arrived(0, "a", 0.0) == Duplicate(0, "a")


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
    assert s.arrived(0, "w:b", 0.0) == Advance(0)
    assert s.arrived(0, "w:a", 0.0) == Advance(0, release=True)


def test_a_group_that_needs_no_channel_fires_with_the_first_arrival() -> None:
    """A transition is worked out once per pair of masks; a batch with nothing arrived has
    fired nothing, so a group needing no channel is ready at the first arrival only."""
    s = WorkerState(Wiring(("a", "b"), (0, 0b10), {"x": 0}))
    assert s.arrived(0, "a", 0.0) == Advance(0, (0,), ("x",))
    assert s.arrived(0, "b", 0.0) == Advance(0, (1,), (), release=True)
    assert s.arrived(8, "b", 0.0) == Advance(8, (0, 1), ("x",))
    assert s.arrived(8, "a", 0.0) == Advance(8, (), (), release=True)


def test_a_batch_driven_again_after_the_expiry_opens_anew() -> None:
    s = WorkerState(WIRING, expire_after=1.0)
    s.arrived(0, "a", 0.0)
    assert s.arrived(0, "b", 0.0).release
    assert s.arrived(0, "a", 0.5) == Duplicate(0, "a")
    assert s.arrived(0, "a", 2.0) == Advance(0, (0,), ("x",))
