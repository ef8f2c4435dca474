"""The driver's and the workers' decisions, event by event, with no transport and no clock
(zendyn.actors.core.driver_core, zendyn.actors.core.worker_core)."""

from __future__ import annotations

import dataclasses

import msgspec
import numpy as np
import pytest
from zendyn.actors.core.control import Ready
from zendyn.actors.core.driver_core import REPUBLISH_EVERY_S, DriverCore
from zendyn.actors.core.events import (
    Adopt,
    Announce,
    Arrived,
    Deliver,
    DriverSeen,
    Fail,
    FrameIn,
    HostToken,
    Leave,
    Placed,
    PlacementIn,
    Publish,
    PublishPlacement,
    ReadyIn,
    Redriven,
    Rejected,
    ResultIn,
    StaleIn,
    StopIn,
    StopSending,
    Store,
    Timer,
    WorkerToken,
)  # fmt: skip
from zendyn.actors.core.hosting import SINK, SOURCE, link_nodes
from zendyn.actors.core.placement import Placement, place
from zendyn.actors.core.state import Advance, Expire
from zendyn.actors.core.worker_core import WorkerCore
from zendyn.actors.data.keys import RunKeys
from zendyn.actors.data.wire import encode
from zendyn.schema import Schema, build_schema, load_robot

KEYS = RunKeys("r1")


@pytest.fixture(scope="module")
def ur5() -> Schema:
    return build_schema(load_robot("ur5"))


# --- a worker ---------------------------------------------------------------------------
def _worker(schema: Schema, policy: str = "balanced") -> tuple[WorkerCore, Placement]:
    """Worker w1 of a balanced placement over two: it reads the sources and w0's link."""
    core = WorkerCore(schema, "w1", "r1", batch=4, window=2, expire_after=1.0, driver_grace=2.0)
    placement = place(schema, ["w0", "w1"], policy, 3)
    assert core.handle(PlacementIn(placement.to_json().encode())) == [Adopt(placement)]
    core.took(placement)
    return core, placement


def test_a_worker_takes_only_newer_valid_placements(ur5: Schema) -> None:
    core, placement = _worker(ur5)
    same = core.handle(PlacementIn(placement.to_json().encode()))
    assert same == [Announce(placement)]  # the one it holds, again: ready again, nothing new
    older = place(ur5, ["w0", "w1"], "balanced", 2)
    assert core.handle(PlacementIn(older.to_json().encode())) == []
    (refused,) = core.handle(PlacementIn(b'{"version": 9}'))
    assert isinstance(refused, Rejected) and refused.control and refused.what == "placement"


def test_a_worker_keeps_its_hosting_when_a_placement_moves_nothing(ur5: Schema) -> None:
    """A recovery that placed every actor where it was: the plan is kept, renumbered (it
    is most of taking a placement); a placement that moves actors builds it anew."""
    core, placement = _worker(ur5)
    assert core.hosting is not None
    plan = core.hosting.plan
    again = placement.renumbered(4)
    assert core.handle(PlacementIn(again.to_json().encode())) == [Adopt(again)]
    kept = core.took(again)
    assert kept.plan is plan and kept.version == 4 and core.admission is not None
    other = place(ur5, ["w0", "w1", "w2"], "balanced", 5)
    core.handle(PlacementIn(other.to_json().encode()))
    assert core.took(other).plan is not plan


def test_a_worker_leaves_on_its_run_s_stop_only(ur5: Schema) -> None:
    core, _ = _worker(ur5)
    (refused,) = core.handle(StopIn(b"r2"))
    assert isinstance(refused, Rejected) and refused.what == "stop"
    assert core.handle(StopIn(b"r1")) == [Leave("the run stopped")]


def test_a_worker_leaves_once_its_driver_is_gone_past_the_grace(ur5: Schema) -> None:
    core, _ = _worker(ur5)
    core.handle(DriverSeen(False, 10.0))
    assert not [i for i in core.handle(Timer(11.9)) if isinstance(i, Leave)]
    core.handle(DriverSeen(True, 11.95))  # back (a router restart): the grace starts over
    core.handle(DriverSeen(False, 12.0))
    assert not [i for i in core.handle(Timer(13.5)) if isinstance(i, Leave)]
    assert core.handle(Timer(14.1)) == [Leave("the run's driver is gone")]


def test_a_worker_judges_frames(ur5: Schema) -> None:
    """Stale (another placement), malformed (a batch's tick count changed, too many open),
    duplicate; an admitted frame is stored before anything fires."""
    core, _ = _worker(ur5)
    assert core.hosting is not None and core.admission is not None
    channel = core.hosting.wiring.channels[0]
    assert core.admission.stale(b"2") and not core.admission.stale(b"3")
    assert not core.admission.stale(None)
    core.handle(StaleIn())
    assert core.handle(FrameIn(channel, 0, 4, 0.0, version=2)) == []  # queued under v2
    assert core.counts.stale == 2
    todo = core.handle(FrameIn(channel, 0, 4, 0.0, 3))
    assert todo[0] == Store(0, channel)
    assert len(todo) == 2 and isinstance(todo[1], Advance) and not todo[1].release
    assert core.handle(FrameIn(channel, 0, 4, 0.1, 3)) == [] and core.counts.duplicates == 1
    (bad,) = core.handle(FrameIn(core.hosting.wiring.channels[-1], 0, 3, 0.1, 3))
    assert isinstance(bad, Rejected) and "3 ticks for batch 0, which has 4" in str(bad.error)
    for first in range(4, 4 * core.open_limit, 4):
        core.handle(FrameIn(channel, first, 4, 0.2, 3))
    (bad,) = core.handle(FrameIn(channel, 4 * core.open_limit, 4, 0.2, 3))
    assert isinstance(bad, Rejected) and "beyond the 16 this worker keeps open" in str(bad.error)
    assert core.counts.malformed == 2


def test_a_worker_expires_a_half_filled_batch_and_recomputes_a_batch_driven_again(
    ur5: Schema,
) -> None:
    core, _ = _worker(ur5)
    assert core.hosting is not None
    channel = core.hosting.wiring.channels[0]
    core.handle(Timer(0.0))
    core.handle(FrameIn(channel, 0, 4, 0.0, 3))
    assert core.handle(Timer(0.4)) == []
    (expired,) = core.handle(Timer(1.2))
    assert isinstance(expired, Expire) and expired.batch == 0 and channel not in expired.missing
    assert not core.open
    assert core.handle(FrameIn(channel, 0, 4, 1.3, 3))[0] == Store(0, channel)  # anew


# --- the driver -------------------------------------------------------------------------
def _driver(
    schema: Schema, policy: str = "replicas", window: int = 4, grace: float = 0.0,
    redundant: bool = False, gather: bool = False,
) -> DriverCore:  # fmt: skip
    def placer(workers: list[str], version: int, hosts: dict[str, str]) -> Placement:
        return place(schema, workers, policy, version, hosts)

    core = DriverCore(schema, "r1", placer, batch=4, window=window, expire_after=1.0,
                      stall_timeout=5.0, reconnect_grace=grace, redundant=redundant,
                      gather=gather)  # fmt: skip
    for w in ("w0", "w1"):
        core.handle(HostToken(w, "h", True, 0.0))
        core.handle(WorkerToken(w, True, 0.0))
    assert core.enough(2)
    (published,) = core.place()
    assert isinstance(published, PublishPlacement)
    for w in ("w0", "w1"):
        ready = msgspec.json.encode(Ready(published.placement.version, 1, 1))
        out = core.handle(ReadyIn(w, KEYS.ready(w), ready, 0.1))
    assert out == [Placed(published.placement)] and core.placed
    return core


def _result(
    core: DriverCore, worker: str, first: int, tag: bytes | None = b"1", count: int = 4
) -> ResultIn:
    assert core.placement is not None
    lane = core.placement.lane(worker)[1]
    columns = len(link_nodes(core.schema, lane, worker)[SINK])
    payload = encode("r1", first, np.ones((count, columns)))
    return ResultIn(worker, KEYS.link(worker, SINK), payload, tag, 0.5)


def test_the_driver_fills_its_window_lane_by_lane(ur5: Schema) -> None:
    core = _driver(ur5)
    core.begin(40, 0.2)
    sent = core.handle(Timer(0.2))
    assert sent == [Publish(f, 4, f // 4 % 2) for f in range(0, 16, 4)]  # 2 lanes, window 4
    assert core.handle(Timer(0.3)) == []


def test_a_live_source_s_ticks_go_out_as_they_come_and_a_backlog_in_few_batches(
    ur5: Schema,
) -> None:
    """With `gather`, a batch holds the ticks that have come when the window has room
    (`batch` at most); without, a live batch waits until it is whole."""
    core = _driver(ur5, window=2, gather=True)
    core.begin(100, 0.2, live=True)
    assert core.handle(Arrived(1, 0.2)) == [Publish(0, 1, 0)]
    assert core.handle(Arrived(2, 0.21)) == [Publish(1, 1, 1)]
    assert core.handle(Arrived(9, 0.22)) == []  # the window is full: the ticks wait
    assert core.handle(Arrived(5, 0.22)) == []  # an older count told late: still nine
    delivered, publish = core.handle(_result(core, "w0", 0, count=1))
    assert delivered.first == 0 and publish == Publish(2, 4, 0)  # four of the seven waiting
    (bad,) = core.handle(_result(core, "w1", 1, count=4))
    assert isinstance(bad, Rejected) and "ticks 1+4 were not published" in str(bad.error)
    delivered, publish = core.handle(_result(core, "w1", 1, count=1))
    assert delivered.first == 1 and publish == Publish(6, 3, 1)
    assert core.handle(StopSending(0.3)) == [] and core.stopped_early
    core.handle(_result(core, "w1", 6, count=3))
    out = core.handle(_result(core, "w0", 2))
    assert [i.first for i in out if isinstance(i, Deliver)] == [2, 6] and core.complete
    assert core.ticks_sent == 9
    whole = _driver(ur5, window=2)
    whole.begin(100, 0.2, live=True)
    assert whole.handle(Arrived(3, 0.2)) == []
    assert whole.handle(Arrived(5, 0.2)) == [Publish(0, 4, 0)]


def test_a_worker_admits_a_live_source_s_batches_anywhere_on_the_grid(ur5: Schema) -> None:
    core, _ = _worker(ur5)
    assert core.hosting is not None and core.admission is not None
    channel = next(c for c in core.hosting.wiring.channels if c.sender == SOURCE)
    shape = core.admission.shapes[channel]
    gathered = dataclasses.replace(core.admission, gather=True)

    def frame(first: int, count: int) -> bytes:
        return encode("r1", first, np.ones((count, *shape)))

    for admission, first, count, ok in [
        (core.admission, 4, 4, True), (core.admission, 5, 2, False),
        (gathered, 5, 2, True), (gathered, 5, 5, False),
    ]:  # fmt: skip
        judged = admission.judge(channel, frame(first, count), admission.tag, 0.0)
        assert isinstance(judged, tuple) == ok, (admission.gather, first, count, judged)


def test_the_driver_accepts_each_result_once_from_its_lane(ur5: Schema) -> None:
    core = _driver(ur5)
    core.begin(40, 0.2)
    core.handle(Timer(0.2))
    (bad,) = core.handle(_result(core, "w1", 0))  # batch 0 went to lane 0 (w0)
    assert isinstance(bad, Rejected) and "belong to another lane than w1's" in str(bad.error)
    assert core.handle(_result(core, "w0", 0, tag=b"0")) == [] and core.stale == 1
    (bad,) = core.handle(_result(core, "w0", 0, tag=None))
    assert isinstance(bad, Rejected) and bad.error == "no placement tag of this run"
    # the result that completes a batch delivers it and sends the next one, with no timer
    delivered, publish = core.handle(_result(core, "w0", 0))
    assert isinstance(delivered, Deliver) and delivered.first == 0
    assert isinstance(publish, Publish) and publish.first == 16 and not publish.again
    assert core.handle(Timer(0.6)) == []
    assert core.handle(_result(core, "w0", 0)) == [] and core.duplicates == 1
    (bad,) = core.handle(_result(core, "w0", 36))
    assert isinstance(bad, Rejected) and "were not published by this run" in str(bad.error)
    assert core.malformed == 3


def test_a_stopped_driver_sends_nothing_new_and_completes_what_it_sent(ur5: Schema) -> None:
    core = _driver(ur5)
    core.begin(40, 0.2)
    core.handle(Timer(0.2))  # the window: batches 0, 4, 8, 12
    assert core.handle(StopSending(0.3)) == [] and core.stopped_early
    delivered: list[int] = []
    for first in range(0, 16, 4):
        out = core.handle(_result(core, f"w{first // 4 % 2}", first))
        out += core.handle(Timer(0.4))
        assert not [i for i in out if isinstance(i, Publish)], "nothing new after the stop"
        delivered += [i.first for i in out if isinstance(i, Deliver)]
    assert delivered == [0, 4, 8, 12] and core.complete and core.ticks_sent == 16


def test_the_driver_drives_late_batches_again_then_fails_on_a_stall(ur5: Schema) -> None:
    core = _driver(ur5, window=1)
    core.begin(8, 0.2)
    core.handle(Timer(0.2))
    assert core.handle(Timer(1.1)) == []
    assert core.handle(Timer(1.3)) == [Redriven(0, 1.0), Publish(0, 4, 1, again=True)]
    *redriven, fail = core.handle(Timer(5.3))
    assert redriven == [Redriven(0, 1.0), Publish(0, 4, 0, again=True)]  # the other lane now
    assert isinstance(fail, Fail)
    assert "no progress for 5 s; ticks not completed: 0-3" in fail.message


def test_the_driver_places_again_when_a_worker_is_lost_while_placing(ur5: Schema) -> None:
    core = _driver(ur5)
    core.begin(40, 0.2)
    core.handle(Timer(0.2))
    core.handle(WorkerToken("w1", False, 0.3))
    (again,) = core.handle(Timer(0.3))
    assert isinstance(again, PublishPlacement) and again.placement.workers == ("w0",)
    assert again.placement.version == 2
    ready = msgspec.json.encode(Ready(2, 1, 1))
    out = core.handle(ReadyIn("w0", KEYS.ready("w0"), ready, 0.4))
    assert out[0] == Placed(again.placement)
    assert out[1:-1] == [Publish(f, 4, 0, again=True) for f in range(0, 16, 4)]  # in flight
    (lost,) = core.recoveries
    assert (lost.worker, lost.event, lost.ticks_replayed) == ("w1", "lost", 16)
    late = msgspec.json.encode(Ready(1, 1, 1))  # an older ready, arriving late: ignored
    core.handle(ReadyIn("w0", KEYS.ready("w0"), late, 0.41))
    assert core.ready["w0"].version == 2


def test_a_placement_not_taken_by_every_worker_goes_out_again(ur5: Schema) -> None:
    """A worker that never heard a placement (or whose ready the driver never heard) would
    hold the run for good: the placement goes out again (every quarter of the expiry here)
    until every worker of it is ready, and no more after."""
    core = _driver(ur5)  # expire_after 1 s
    every = min(REPUBLISH_EVERY_S, core.expire_after / 4)
    core.begin(40, 0.2)
    core.handle(Timer(0.2))
    core.handle(WorkerToken("w1", False, 0.3))
    (placing,) = core.handle(Timer(0.3))
    assert isinstance(placing, PublishPlacement) and placing.placement.version == 2
    assert not [i for i in core.handle(Timer(0.4)) if isinstance(i, PublishPlacement)]
    due = 0.4 + every
    assert not [i for i in core.handle(Timer(due - 0.01)) if isinstance(i, PublishPlacement)]
    assert core.handle(Timer(due)) == [placing]
    assert core.handle(Timer(due + every / 2)) == []
    assert core.handle(Timer(due + every)) == [placing]
    ready = msgspec.json.encode(Ready(2, 1, 1))
    taken = core.handle(ReadyIn("w0", KEYS.ready("w0"), ready, due + every + 0.01))
    assert taken[0] == Placed(placing.placement)
    later = core.handle(Timer(due + 3 * every))
    assert not [i for i in later if isinstance(i, PublishPlacement)]


def test_a_worker_that_took_a_placement_but_not_the_next_is_placed_around(ur5: Schema) -> None:
    """Past the expiry, a worker that was ready for an earlier placement but not for the one
    being placed is lost to the run: the run is placed again over the others. One that was
    never ready (loading its kernels on a cold machine) is waited for."""
    core = _driver(ur5)
    core.begin(40, 0.2)
    core.handle(Timer(0.2))
    core.handle(HostToken("w2", "h", True, 0.3))
    core.handle(WorkerToken("w2", True, 0.3))  # joins: placement 2 over w0, w1, w2
    (placing,) = [i for i in core.handle(Timer(0.3)) if isinstance(i, PublishPlacement)]
    assert placing.placement.workers == ("w0", "w1", "w2")
    ready = msgspec.json.encode(Ready(2, 1, 1))
    core.handle(ReadyIn("w0", KEYS.ready("w0"), ready, 0.4))  # w1 never hears it, w2 is slow
    core.handle(Timer(0.4))
    assert core.live.keys() == {"w0", "w1", "w2"}
    out = core.handle(Timer(0.4 + core.expire_after + 0.01))
    (again,) = [i for i in out if isinstance(i, PublishPlacement)]
    assert again.placement.version == 3 and again.placement.workers == ("w0", "w2")
    assert "w1" not in core.live


@pytest.mark.parametrize("back_at", [0.35, None])
def test_a_lost_worker_back_within_the_grace_keeps_its_actors(
    ur5: Schema, back_at: float | None
) -> None:
    """A client whose router failed is back through another: the recovery waits up to the
    grace for it, places the same actors and calls it reconnected; past the grace, lost."""
    core = _driver(ur5, "balanced", grace=0.3, redundant=True)
    core.begin(40, 0.2)
    core.handle(Timer(0.2))
    core.handle(WorkerToken("w1", False, 0.3))
    core.handle(HostToken("w1", "h", False, 0.3))
    assert core.handle(Timer(0.31)) == []  # within the grace: w1 may come back
    if back_at is not None:
        core.handle(WorkerToken("w1", True, back_at))
        core.handle(HostToken("w1", "h", True, back_at))
    (again,) = core.handle(Timer(0.36 if back_at else 0.61))
    assert isinstance(again, PublishPlacement)
    assert again.placement.workers == (("w0", "w1") if back_at else ("w0",))
    for w in again.placement.workers:
        ready = msgspec.json.encode(Ready(again.placement.version, 1, 1))
        core.handle(ReadyIn(w, KEYS.ready(w), ready, 0.7))
    (event,) = core.recoveries
    assert event.event == ("reconnected" if back_at else "lost")
    assert (event.actors_moved == 0) is bool(back_at)
    assert event.ticks_replayed == 16  # in flight when it went: driven again either way


def test_a_worker_back_after_its_re_placement_was_made_is_placed_on_next(ur5: Schema) -> None:
    """The router restarts: both workers go, w0 is back first and placed alone; w1, back
    while w0 takes that placement, is placed on by the next one (it was once left idle)."""
    core = _driver(ur5, "balanced")
    core.begin(40, 0.2)
    core.handle(Timer(0.2))
    for w in ("w0", "w1"):
        core.handle(WorkerToken(w, False, 0.3))
    core.handle(WorkerToken("w0", True, 0.4))
    core.handle(HostToken("w0", "h", True, 0.4))
    (alone,) = core.handle(Timer(0.4))
    assert isinstance(alone, PublishPlacement) and alone.placement.workers == ("w0",)
    core.handle(WorkerToken("w1", True, 0.45))
    ready = msgspec.json.encode(Ready(alone.placement.version, 1, 1))
    core.handle(ReadyIn("w0", KEYS.ready("w0"), ready, 0.5))
    (both,) = [i for i in core.handle(Timer(0.5)) if isinstance(i, PublishPlacement)]
    assert both.placement.workers == ("w0", "w1")
    assert [(r.worker, r.event) for r in core.recoveries] == [("w0", "reconnected"), ("w1", "lost")]


def test_a_router_restart_waits_for_every_worker_then_moves_nothing(ur5: Schema) -> None:
    """One router, restarted: every worker went at once, so once one is back the recovery
    waits up to the grace for the others, and places them all where they were (the old
    assignment itself, renumbered: no policy is run again)."""
    core = _driver(ur5, "balanced", grace=0.3)
    old = core.placement
    assert old is not None
    core.begin(40, 0.2)
    core.handle(Timer(0.2))
    core.handle(WorkerToken("w1", False, 0.3))  # the driver sees the losses apart:
    core.handle(HostToken("w1", "h", False, 0.3))
    (alone,) = core.handle(Timer(0.3))  # w0 is still there, so it is placed alone
    assert isinstance(alone, PublishPlacement) and alone.placement.workers == ("w0",)
    core.handle(WorkerToken("w0", False, 0.5))  # ... until it goes too: all went at once
    core.handle(HostToken("w0", "h", False, 0.5))
    assert core.handle(Timer(0.6)) == []
    core.handle(WorkerToken("w0", True, 1.3))
    core.handle(HostToken("w0", "h", True, 1.3))
    assert core.handle(Timer(1.4)) == []  # w1 may be back any moment
    core.handle(WorkerToken("w1", True, 1.5))
    core.handle(HostToken("w1", "h", True, 1.5))
    (again,) = core.handle(Timer(1.5))
    assert isinstance(again, PublishPlacement) and again.placement.workers == ("w0", "w1")
    assert again.placement.assign is old.assign and again.placement.version > old.version
    for w in again.placement.workers:
        ready = msgspec.json.encode(Ready(again.placement.version, 1, 1))
        core.handle(ReadyIn(w, KEYS.ready(w), ready, 1.6))
    assert [(r.event, r.actors_moved) for r in core.recoveries] == [("reconnected", 0)] * 2


def test_every_worker_a_re_placement_takes_in_is_a_joined_event(ur5: Schema) -> None:
    """Two workers of a healed host come back one after the other: the re-placement waits
    for the first one's host, takes both, and records both (it once recorded the first)."""
    core = _driver(ur5)
    core.begin(40, 0.2)
    core.handle(Timer(0.2))
    core.handle(WorkerToken("w2", True, 0.3))
    assert core.handle(Timer(0.3)) == []  # w2's host not known yet
    core.handle(WorkerToken("w3", True, 0.35))
    core.handle(HostToken("w3", "h2", True, 0.35))
    core.handle(HostToken("w2", "h2", True, 0.4))
    (again,) = core.handle(Timer(0.4))
    assert isinstance(again, PublishPlacement)
    assert again.placement.workers == ("w0", "w1", "w2", "w3")
    for w in again.placement.workers:
        ready = msgspec.json.encode(Ready(again.placement.version, 1, 1))
        out = core.handle(ReadyIn(w, KEYS.ready(w), ready, 0.5))
    assert out[0] == Placed(again.placement)
    assert [(r.worker, r.event) for r in core.recoveries] == [("w2", "joined"), ("w3", "joined")]
