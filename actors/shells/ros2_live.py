"""Live ROS 2 topics: a run answers each JointState rmw_zenoh carries with its efforts.

`Ros2Bridge` joins a ROS 2 graph's Zenoh (rmw_zenohd's router, or any session of it) as
a node `zendyn` with a subscriber of the joint states and a publisher of
`/zendyn/joint_effort`, declared with the liveliness tokens rmw_zenoh's graph reads
(`rmw_zenoh`). Each message becomes the next tick of a live stream (`zendyn.actors.ros2.states`,
`LiveStates`): the run's driver sends it to the workers as it sends any trajectory's
ticks, with the same exactly-once delivery under faults, in a batch of the messages
waiting when the window has room (`RunOptions.live`: one while the run keeps up, a
backlog caught up in few batches), and each batch's Q_D comes back in tick order to
`answer`, which publishes per message a JointState with the input's stamp, the robot's
coordinates, the q and dq used and effort = Q_D.
"""

from __future__ import annotations

import collections
import logging
import os
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import zenoh
from zendyn.schema import NodeId, RunError

from ..ros2 import jointstate_cdr
from ..ros2.rmw_zenoh import JOINT_STATE, Attachment, Entity, data_key, dds_type, liveliness_token
from ..ros2.rosbag import EFFORT_TOPIC
from ..ros2.states import JointStateStream, State, StateError
from .run import Run

__all__ = ["LiveStates", "Ros2Bridge"]

log = logging.getLogger("zendyn.ros2")
NODE = "zendyn"
ENDLESS = 1 << 62  # the ticks of a stream that runs until it is stopped
LATENCIES = 1_000_000  # the bridge's own latencies kept for the summary (the newest)


class LiveStates:
    """A live stream's states as a run's source (`trajectory.Source`): tick k is the k-th
    message taken. A ring of `keep` ticks holds what the run may still send or send again
    (the window in flight, a batch driven again after a fault) and what `answer` needs."""

    def __init__(self, n: int, loads: tuple[int, ...], ticks: int, keep: int) -> None:
        self.n, self.ticks, self.keep = n, ticks, keep
        self.count = 0
        self.stamps = np.zeros(keep, dtype=np.int64)
        self.arrived = np.zeros(keep)  # perf_counter at arrival
        self.q, self.dq, self.ddq = (np.zeros((keep, n)) for _ in range(3))
        self._loads = np.zeros((keep, *loads))

    def append(self, state: State, arrived: float) -> int:
        """Take the next tick's state; the ticks now held."""
        at = self.count % self.keep
        self.stamps[at], self.arrived[at] = state.stamp, arrived
        self.q[at], self.dq[at], self.ddq[at] = state.q, state.dq, state.ddq
        self.count += 1
        return self.count

    def row(self, tick: int) -> int:
        """Ring position of `tick`, which must still be held."""
        self._held(tick, tick + 1)
        return tick % self.keep

    def rows(self, start: int, stop: int) -> np.ndarray:
        """Ring positions of ticks [start, stop), which must still be held."""
        self._held(start, stop)
        return np.arange(start, stop) % self.keep

    def slice(self, start: int, stop: int) -> tuple[np.ndarray, ...]:
        """(q, dq, ddq, fext) of ticks [start, stop): views of the ring where they do not
        wrap round it (a live batch is mostly one tick: fancy indexing was most of it)."""
        lo = start % self.keep
        hi = lo + stop - start
        if hi > self.keep:
            at: slice | np.ndarray = self.rows(start, stop)
        else:
            self._held(start, stop)
            at = slice(lo, hi)
        return self.q[at], self.dq[at], self.ddq[at], self._loads[: stop - start]

    def _held(self, start: int, stop: int) -> None:
        if stop > self.count or start < self.count - self.keep:
            held = f"{max(0, self.count - self.keep)}..{self.count}"
            msg = f"ticks {start}..{stop} are not held (the ring has {held})"
            raise RunError(msg)


class Ros2Bridge:
    """One run's link to a ROS 2 graph on `session` (see the module docstring)."""

    def __init__(self, run: Run, session: zenoh.Session, topic: str = "/joint_states",
                 domain: int = 0, limit: int | None = None) -> None:  # fmt: skip
        """A bridge of the started `run` to `topic` of domain `domain` on `session`; it
        takes `limit` messages at most (default: until stopped)."""
        if run.session is None:
            msg = "the run must be started before a bridge joins it"
            raise RunError(msg)
        self.run, self.ros, self.topic, self.domain = run, session, topic, domain
        robot, opt = run.schema.robot, run.options
        keep = max(4096, 4 * opt.batch * opt.window)
        loads = run.schema.node(NodeId("fext")).shape
        self.states = LiveStates(robot.n, loads, ENDLESS if limit is None else limit, keep)
        # a message that finds this many ticks waiting is not taken: the ring must still
        # hold every tick in flight, which a fault may send again
        self._margin = 2 * opt.batch * opt.window
        self.stream = JointStateStream(robot)
        names = tuple(c.encode() for c in robot.coordinates)
        self._effort = jointstate_cdr.Layout.of(b"", names, (robot.n, robot.n, robot.n))
        self._lock = threading.Lock()
        self.received = self.answered = 0
        self.faults: collections.Counter[str] = collections.Counter()
        self.latencies: collections.deque[float] = collections.deque(maxlen=LATENCIES)
        self._gid = os.urandom(16)
        self._declared: list[Any] = []

    def _on_state(self, sample: zenoh.Sample) -> None:
        """A message on the topic (the ROS session's thread): the next tick, if a state."""
        arrived = time.perf_counter()
        key = str(sample.key_expr)
        with self._lock:
            if self.states.count >= self.states.ticks:
                return  # `limit` taken: the rest is not this run's
            self.received += 1
            try:
                if key != self._state_key:
                    raise StateError("type", "/".join(key.rsplit("/", 2)[-2:]))
                state = self.stream.state(sample.payload.to_bytes())
            except StateError as fault:
                self._fault(fault)
                return
            if self.states.count - self.answered >= self.states.keep - self._margin:
                self._fault(StateError("overrun", f"{self.states.count - self.answered} waiting"))
                return
            held = self.states.append(state, arrived)
        self.run.arrived(held, arrived)

    def _fault(self, fault: StateError) -> None:
        """(Under the lock.) Count a message that is no tick; warn of its kind once."""
        self.faults[fault.kind] += 1
        if self.faults[fault.kind] == 1:
            log.warning("%s: skipped %s (warned once; counted in the summary)", self.topic, fault)

    def answer(self, first: int, tau: np.ndarray) -> None:
        """One JointState of efforts per tick of a delivered batch (in tick order), each
        timed from its state's arrival to its put."""
        s = self.states
        for tick, effort in enumerate(tau, start=first):
            row = s.row(tick)
            message = self._effort.message(int(s.stamps[row]), (s.q[row], s.dq[row], effort))
            attachment = Attachment(tick + 1, time.time_ns(), self._gid).encode()
            self._efforts.put(message, attachment=attachment)
            self.latencies.append(time.perf_counter() - s.arrived[row])
        with self._lock:
            self.answered += len(tau)

    def start(self) -> None:
        """Join the ROS 2 graph: the effort publisher, the topic's subscriber, the tokens."""
        self._state_key = data_key(self.domain, self.topic, JOINT_STATE)
        self._efforts = self.ros.declare_publisher(
            data_key(self.domain, EFFORT_TOPIC, JOINT_STATE),
            express=True,
            congestion_control=zenoh.CongestionControl.BLOCK,  # reliable, as ROS 2's default
        )
        self._declared.append(self._efforts)
        pattern = f"{self.domain}/{self.topic.strip('/')}/*/*"  # any type: to count others
        self._declared.append(self.ros.declare_subscriber(pattern, self._on_state))
        zid = str(self.ros.zid())
        for entity in (
            Entity("NN", 0),
            Entity("MS", 1, self.topic, JOINT_STATE),
            Entity("MP", 2, EFFORT_TOPIC, JOINT_STATE),
        ):
            token = liveliness_token(self.domain, zid, 0, NODE, "", entity)
            self._declared.append(self.ros.liveliness().declare_token(token))

    def serve(self, stop: Callable[[], bool]) -> None:
        """Answer the topic until `stop()` or `limit` messages, then those in flight."""
        self.run.answer_live(self.states, self.answer, stop)

    def close(self) -> None:
        for declared in reversed(self._declared):
            declared.undeclare()
        self._declared.clear()

    def summary(self) -> dict[str, Any]:
        """What the bridge did: messages received, answered, skipped (by fault) and stopped
        (states that came after the stop, or before it in a batch not yet sent)."""
        lat = np.asarray(self.latencies) * 1e3
        with self._lock:
            stopped = max(0, self.states.count - self.run.core.ticks_sent)
        return {
            "topic": self.topic,
            "domain": self.domain,
            "type": dds_type(JOINT_STATE),
            "received": self.received,
            "answered": self.answered,
            "skipped": dict(self.faults),
            "stopped": stopped,
            "batches": self.run.core.batches_sent,  # fewer than answered: backlogs gathered
            "bridge_latency_ms": {
                "p50": float(np.percentile(lat, 50)) if len(lat) else 0.0,
                "p99": float(np.percentile(lat, 99)) if len(lat) else 0.0,
            },
        }
