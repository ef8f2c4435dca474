"""Raw Zenoh between this process and another, without the runtime: what the transport
alone costs here, measured beside the runtime in `zendyn bench`.

- `message_rate`: 64-byte puts from this process to a subscriber in another, the
  message-rate ceiling of this machine;
- `round_trips`: a frame the size of a batch-1 source frame sent to an echo process and
  back, `window` of them in flight (1: one at a time, as a single tick's; the run's window:
  as a stream's), with each side's CPU per round trip split by thread as the runtime's
  `cpu_us_per_batch` is (zendyn.actors.shells.cpu). A round trip is what a batch costs the
  driver and a worker in messages (one frame out, one result back), so these are the
  floors under their `zenoh` and `callbacks` parts.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from typing import Any

import zenoh
from zendyn.schema import ZendynError

from ..data.transport import loopback_endpoint, zenoh_config
from ..shells.cpu import cpu_us, thread_times

__all__ = ["echo", "message_rate", "round_trips"]

BLOCK = zenoh.CongestionControl.BLOCK


def _count_messages(endpoint: str, key: str, seconds: float) -> None:
    """The receiving side of `message_rate` (run in its own process)."""
    count = [0]
    with zenoh.open(zenoh_config(listen=[endpoint])) as session:
        session.declare_subscriber(key, lambda _s: count.__setitem__(0, count[0] + 1))
        print("ready", flush=True)
        time.sleep(seconds)
        print(count[0], flush=True)


def _process(call: str) -> subprocess.Popen[str]:
    """`call`, a function of this module, in a Python process of its own (once it says
    "ready" on its standard output)."""
    code = f"import zendyn.actors.measure.raw_zenoh as raw; raw.{call}"
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    if proc.stdout.readline().strip() != "ready":
        proc.kill()
        msg = f"raw Zenoh measurement: {call} did not start"
        raise ZendynError(msg)
    return proc


def message_rate(seconds: float) -> float:
    """64-byte puts per second from this process to a subscriber in another."""
    endpoint, key = loopback_endpoint(), "zendyn/bench/raw"
    sink = _process(f"_count_messages({endpoint!r}, {key!r}, {seconds + 2.0})")
    try:
        assert sink.stdout is not None
        with zenoh.open(zenoh_config(connect=[endpoint])) as session:
            pub = session.declare_publisher(key, congestion_control=BLOCK)
            time.sleep(0.5)
            payload, t0 = b"x" * 64, time.perf_counter()
            sent = 0
            while time.perf_counter() - t0 < seconds:
                for _ in range(1000):
                    pub.put(payload)
                sent += 1000
            elapsed = time.perf_counter() - t0
        received = int(sink.stdout.readline())
    finally:
        sink.wait(timeout=30)
    return min(sent, received) / elapsed


def echo(endpoint: str, key: str, seconds: float) -> None:
    """The far side of `round_trips` (its own process): every frame on `key`/ping back on
    `key`/pong, in the subscriber's callback; its thread times answered on `key`/cpu."""
    with zenoh.open(zenoh_config(listen=[endpoint])) as session:
        pong = session.declare_publisher(f"{key}/pong", congestion_control=BLOCK)
        session.declare_subscriber(f"{key}/ping", lambda s: pong.put(s.payload))
        session.declare_queryable(
            f"{key}/cpu", lambda q: q.reply(q.key_expr, json.dumps(thread_times()))
        )
        print("ready", flush=True)
        time.sleep(seconds)


def round_trips(windows: tuple[int, ...], size: int, seconds: float) -> list[dict[str, Any]]:
    """For each window: round trips per second of a `size`-byte frame through an echo
    process with `window` in flight for about `seconds`, and each side's CPU per round
    trip (`sender`: this process, as a driver; `echo`: the other, as a worker)."""
    endpoint, key = loopback_endpoint(), "zendyn/bench/echo"
    far = _process(f"echo({endpoint!r}, {key!r}, {len(windows) * (seconds + 2.0) + 5.0})")
    rows = []
    try:
        with zenoh.open(zenoh_config(connect=[endpoint])) as session:
            ping = session.declare_publisher(f"{key}/ping", congestion_control=BLOCK)
            payload = bytes(size)
            state = {"back": 0, "stop": False}
            done = threading.Event()

            def on_pong(_sample: zenoh.Sample) -> None:  # the next frame out, until stopped
                state["back"] += 1
                if not state["stop"]:
                    state["sent"] += 1
                    ping.put(payload)
                elif state["back"] == state["sent"]:
                    done.set()

            session.declare_subscriber(f"{key}/pong", on_pong)
            time.sleep(0.5)  # the subscriber known to the echo's session

            def far_cpu() -> dict[str, float]:
                for reply in session.get(f"{key}/cpu", timeout=10.0):
                    if reply.ok is not None:
                        return dict(json.loads(reply.ok.payload.to_bytes()))
                msg = "raw Zenoh round trips: the echo process did not tell its CPU"
                raise ZendynError(msg)

            for window in windows:
                state.update(back=0, sent=window, stop=False)
                done.clear()
                near0, far0, t0 = thread_times(), far_cpu(), time.perf_counter()
                for _ in range(window):
                    ping.put(payload)
                time.sleep(seconds)
                state["stop"] = True
                if not done.wait(10.0):
                    msg = f"raw Zenoh round trips: {state['sent'] - state['back']} frames lost"
                    raise ZendynError(msg)
                elapsed, near1, far1 = time.perf_counter() - t0, thread_times(), far_cpu()
                trips = state["back"]
                rows.append({
                    "window": window, "bytes": size, "round_trips": trips,
                    "round_trips_per_s": trips / elapsed,
                    "cpu_us_per_round_trip": {"sender": cpu_us(near0, near1, trips),
                                              "echo": cpu_us(far0, far1, trips)},
                })  # fmt: skip
    finally:
        far.kill()
        far.wait(timeout=30)
    return rows
