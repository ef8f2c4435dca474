"""The run's thread while its run streams (zendyn.actors.shells.run): a trajectory's batches
sent as the window allows and its deliveries yielded in tick order (`stream`), or a live
source's states sent as they come and each delivery answered where it is made
(`answer_live`); with what was streamed, as the summary reads it."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
from zendyn.schema import RunError

from ..core.driver_core import DriverCore
from ..core.events import Arrived, StopSending, Timer
from ..core.hosting import SourceLinks
from ..core.options import RunOptions
from ..core.recovery import Chaos
from ..data.trajectory import Cursor, Source
from .driver import Driver

__all__ = ["Streams"]

# how often the run's thread tells the core the time while streaming: its timers are a
# redrive (seconds), a placement sent again (a second), a recovery's grace (0.3 s)
TIMER_EVERY_S = 0.02
# an in-process live state computed in its source's thread waited behind the previous one
# when its callback began this soon after that one's computing ended (Zenoh's next turn)
QUEUED_WITHIN_S = 50e-6


class Streams:
    """The streams of the run that `driver` drives (`n` joints); `kill(chaos)`: the chaos
    option's fault, a local worker killed (see `stream`)."""

    def __init__(
        self, driver: Driver, options: RunOptions, n: int, kill: Callable[[Chaos], None]
    ) -> None:
        self.driver, self.options, self.n, self.kill = driver, options, n, kill
        self.results: list[tuple[int, np.ndarray]] = []  # (first tick, (count, n)) in order
        self.deliveries: list[tuple[float, int]] = []  # (time, ticks) per delivered batch
        self.seconds = 0.0  # spent streaming
        self.started_at = 0.0  # when streaming began (driver's clock)
        self._arrived = self._told = 0  # a live source's states, and those told to the core
        self._arriving = threading.Lock()  # sources' threads tell `_arrived` in turn
        # in-process live (see `arrived`): whether the run's thread gathers the states, and
        # when the source's thread last finished computing one
        self._gathering = False
        self._computed = -1.0
        self._timed = 0.0  # when the core was last told the time

    @property
    def core(self) -> DriverCore:
        return self.driver.core

    def stream(
        self,
        trajectory: Source,
        progress: Callable[[int, int], None] | None = None,
        stop: Callable[[], bool] = lambda: False,
    ) -> Iterator[tuple[int, np.ndarray]]:
        """Drive the trajectory through the run; yield (first tick, Q_D (count, n)) in order.
        `progress(done, total)` after each delivery, and every half second while none comes
        (a scenario's faults due at a time fire during a stall too). Once `stop()`, no new
        batch goes out, and the stream ends after those in flight (a live source:
        `answer_live`)."""
        self._begin(trajectory, live=False)
        chaos = Chaos(self.options.chaos, -(-trajectory.ticks // self.options.batch),
                      self.options.chaos_seed)  # fmt: skip
        t0 = time.perf_counter()
        delivered, done, stopping = 0, 0, False
        told = time.monotonic()  # when `progress` was last called
        try:
            self.driver.handle(Timer(time.time()))  # the first window
            while not self.core.complete:
                stopping = self._step(stop, stopping)
                if progress is not None and time.monotonic() - told > 0.5:
                    told = time.monotonic()
                    progress(done, trajectory.ticks)
                while self.driver.delivered:
                    first, tau = self.driver.delivered.popleft()
                    self.results.append((first, tau))
                    self.deliveries.append((time.time(), len(tau)))
                    yield first, tau
                    delivered += 1
                    done = min(first + len(tau), trajectory.ticks)
                    if progress is not None:
                        told = time.monotonic()
                        progress(done, trajectory.ticks)
                    if chaos.due(delivered):
                        self.kill(chaos)
        finally:
            with self.driver.turn:
                self.core.streaming = False
        self.seconds += time.perf_counter() - t0

    def answer_live(
        self, source: Source, answer: Callable[[int, np.ndarray], None],
        stop: Callable[[], bool] = lambda: False,
    ) -> None:  # fmt: skip
        """Serve a live `source` (its states told by `arrived`; a batch goes out once its
        ticks have all come, or with `RunOptions.live` those that have) until `stop()` and
        those in flight are delivered, or all its ticks are. Each delivery goes to
        `answer(first, Q_D)` at once, in the thread of the result that completed it, and each
        state to the core in the thread that tells of it (but see `arrived`): no hop to the
        run's thread either way, which keeps the time. Nothing is kept (a live source may
        run for days)."""
        self._begin(source, live=True)
        self.driver.answer = answer
        t0 = time.perf_counter()
        stopping = False
        try:
            self.driver.handle(Timer(time.time()))
            while not self.core.complete:
                stopping = self._step(stop, stopping)
        finally:
            with self.driver.turn:
                self.core.streaming = False
                self.driver.answer = None
        self.seconds += time.perf_counter() - t0

    def _begin(self, trajectory: Source, live: bool) -> None:
        """Check `trajectory` and start streaming it (see `stream`)."""
        if trajectory.n != self.n:
            msg = f"trajectory has {trajectory.n} joints, the robot {self.n}"
            raise RunError(msg)
        if self.core.ticks_sent:  # ticks are the run's ids: a second trajectory would reuse them
            msg = f"run {self.driver.id} has streamed a trajectory already; start another Run"
            raise RunError(msg)
        block = max(4096, self.options.batch * self.options.window)
        # a live source's states beyond the batch may not have come: no block ahead
        self.driver.trajectory = SourceLinks(
            self.driver.id, Cursor(trajectory, 1 if live else block)
        )
        self.started_at = self.started_at or time.time()
        self.core.begin(trajectory.ticks, time.time(), live)

    def _step(self, stop: Callable[[], bool], stopping: bool) -> bool:
        """One turn of the run's thread while streaming: tell the core of a `stop()` (once),
        of what arrived (half a second at most), and of the time (every TIMER_EVERY_S: a
        live source wakes this thread for each state); returns whether stopping."""
        if stop() and not stopping:
            stopping = True
            self.driver.handle(StopSending(time.time()))
        self.driver.pump(0.5)
        if (told := self._newest()) is not None:  # what came meanwhile goes together
            self.driver.handle(Arrived(told, time.time()))
            with self._arriving:  # nothing came while it was computed: kept up again
                self._gathering = self._arrived > self._told
        if (now := time.time()) - self._timed >= TIMER_EVERY_S:
            self._timed = now
            self.driver.handle(Timer(now))
        return stopping

    def arrived(self, ticks: int, since: float | None = None) -> None:
        """A live stream's source has its first `ticks` states (any thread may say so;
        `since`: when, by `time.perf_counter`, the caller's thread began to take the newest).
        With `answer_live` the core takes them in the caller's thread, which then only
        publishes the batch. With the workers in this process (`in_process`) that publish
        computes it too (`LocalBus`): the caller's thread does so while it keeps up (no hop
        to the run's thread: 80 µs of a state's latency at p50, and most of its tail); once a
        state's callback begins right as computing the previous one ends (it waited behind
        it in the source's socket), the run's thread takes them, and the states that come
        while it computes wait in a batch of their own, until one batch finds none waiting."""
        if self.driver.answer is None:
            self.driver.inbox.put(Arrived(ticks, time.time()))
            return
        if not self.options.in_process:
            self.driver.handle_here(Arrived(ticks, time.time()))
            return
        began = time.perf_counter() if since is None else since
        with self._arriving:
            self._arrived = max(self._arrived, ticks)
            self._gathering = self._gathering or began - self._computed < QUEUED_WITHIN_S
            told = None if self._gathering else self._newest_locked()
        if told is None:
            self.driver.inbox.put(None)  # a wake: the run's thread gathers
            return
        self.driver.handle_here(Arrived(told, time.time()))
        self._computed = time.perf_counter()

    def _newest(self) -> int | None:
        """The newest count of states not yet told to the core (now told), if any."""
        with self._arriving:
            return self._newest_locked()

    def _newest_locked(self) -> int | None:
        if self._arrived <= self._told:
            return None
        self._told = self._arrived
        return self._told
