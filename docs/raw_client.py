"""Drive a running zendyn run from a plain Zenoh client: no zendyn import at all.

Start a run that waits for outside inputs, then run this script against it:

    zendyn run --serve --run demo --listen tcp/127.0.0.1:7447
    python docs/raw_client.py --run demo --ticks 100

A local run admits only sessions with its credentials: this script uses the client config
the run writes for its own processes (endpoints and credentials, readable by this user
only), or `--config FILE` and `--connect ENDPOINT` for another run.

It reads the run's description (zendyn/<run>/@run), subscribes to the results
(zendyn/<run>/QD/*), publishes q, dq, ddq and fext batch by batch in the documented wire
format, and prints the drive forces per tick as JSON. Any Zenoh client in any language
can do the same: the key space and the format are in docs/runtime.md.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import struct
import tempfile
import threading
import time
from pathlib import Path

import zenoh

HEAD = struct.Struct(
    "<4sBBBBHQI"
)  # magic, version, dtype, ndim, flags, run id length, first, count


def encode(run: str, first: int, rows: list[list[float]], shape: tuple[int, ...]) -> bytes:
    """A ticks-first message: header, the per-tick shape, the run id, then float64 values."""
    rid = run.encode()
    head = HEAD.pack(b"ZDYN", 1, 1, len(shape), 0, len(rid), first, len(rows))
    values = [v for row in rows for v in row]
    return (
        head
        + struct.pack(f"<{len(shape)}I", *shape)
        + rid
        + struct.pack(f"<{len(values)}d", *values)
    )


def decode(payload: bytes) -> tuple[int, list[float]]:
    """(first tick, one scalar per tick) of a result message on QD/<s>."""
    magic, _version, _dtype, ndim, _flags, rlen, first, count = HEAD.unpack_from(payload)
    assert magic == b"ZDYN" and ndim == 0
    body = payload[HEAD.size + rlen :]
    return first, list(struct.unpack(f"<{count}d", body))


def run_config(run: str) -> Path:
    """Where a local run writes its client config (see zendyn.actors.shells.credentials)."""
    base = os.environ.get("XDG_RUNTIME_DIR")
    root = Path(base) / "zendyn" if base else Path(tempfile.gettempdir()) / f"zendyn-{os.getuid()}"
    return root / "runs" / f"{run}.json5"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--connect", help="an endpoint of the run (default: its config's)")
    parser.add_argument("--config", help="a Zenoh config (default: the local run's own)")
    parser.add_argument("--run", required=True)
    parser.add_argument("--ticks", type=int, default=100)
    parser.add_argument("--batch", type=int, default=10)
    args = parser.parse_args()
    config = Path(args.config) if args.config else run_config(args.run)
    if config.is_file():
        conf = zenoh.Config.from_file(str(config))
    else:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
    if args.connect:
        conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    root = f"zendyn/{args.run}"
    with zenoh.open(conf) as session:
        info = json.loads(next(iter(session.get(f"{root}/@run"))).ok.payload.to_bytes())
        n = info["dof"]
        tau: dict[int, list[float]] = {}
        done = threading.Event()
        lock = threading.Lock()

        def on_result(sample: zenoh.Sample) -> None:
            s = int(str(sample.key_expr).rsplit("/", 1)[1])
            first, values = decode(sample.payload.to_bytes())
            with lock:
                for k, v in enumerate(values):
                    tau.setdefault(first + k, [math.nan] * n)[s - 1] = v
                if len(tau) == args.ticks and all(
                    not math.isnan(v) for r in tau.values() for v in r
                ):
                    done.set()

        session.declare_subscriber(f"{root}/QD/*", on_result)
        time.sleep(1.0)  # let the workers see the subscriber (they publish QD/<s> only then)
        block = zenoh.CongestionControl.BLOCK
        states = {}
        for first in range(0, args.ticks, args.batch):
            ticks = range(first, min(first + args.batch, args.ticks))
            q = [[0.5 * math.sin(0.01 * t + j) for j in range(n)] for t in ticks]
            dq = [[0.005 * math.cos(0.01 * t + j) for j in range(n)] for t in ticks]
            ddq = [[-0.00005 * math.sin(0.01 * t + j) for j in range(n)] for t in ticks]
            fext = [[0.0] * (6 * n) for _ in ticks]
            for key, rows, shape in (
                ("q", q, (n,)),
                ("dq", dq, (n,)),
                ("ddq", ddq, (n,)),
                ("fext", fext, (n, 6)),
            ):
                session.put(
                    f"{root}/{key}", encode(args.run, first, rows, shape), congestion_control=block
                )
            for t, a, b, c in zip(ticks, q, dq, ddq, strict=True):
                states[t] = {"q": a, "dq": b, "ddq": c}
        if not done.wait(timeout=30):
            raise SystemExit(f"only {len(tau)} of {args.ticks} ticks came back")
        print(json.dumps({"ticks": [dict(states[t], tau=tau[t]) for t in sorted(tau)]}))


if __name__ == "__main__":
    main()
