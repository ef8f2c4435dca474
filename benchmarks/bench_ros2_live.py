"""Live ROS 2 topic to efforts: `zendyn run --sources ros2` beside a one-process responder.

Through one `zendyn router` on loopback, `ros2_talker.py` publishes UR5 JointStates at each
rate for `--seconds` and measures, at its own session, the time from a message's
publication to its effort's arrival. The answerers, back to back at each rate:
- zendyn: `zendyn run --robot ur5 --sources ros2 --workers W` (the driver and W workers);
- zendyn-in-process: the same with `--in-process` (the W workers threads of the driver's
  process: no socket between them);
- the anchor: one Python process, one Zenoh session, rosbags' CDR and Pinocchio's rnea
  (`--responder`, below), the least a Python answerer can do.

    python benchmarks/bench_ros2_live.py --rates 500,1000 --seconds 60 --json live.json
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
TALKER = HERE / "ros2_talker.py"
CLI = [sys.executable, "-m", "zendyn.actors.cli"]
ANSWERERS = ("zendyn", "zendyn-in-process", "anchor")


def responder(connect: str) -> None:
    """The anchor: answer every JointState with its rnea, in the subscriber's callback."""
    import threading

    import pinocchio as pin
    import zenoh
    import zenoh.ext
    from ros2_talker import EFFORT_KEY, STATE_KEY, STORE, JointState
    from zendyn.schema import load_robot

    robot = load_robot("ur5")
    model = pin.buildModelFromUrdf(str(robot.urdf))
    data, gid, last = model.createData(), os.urandom(16), {}
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([connect]))
    with zenoh.open(conf) as session:
        block = zenoh.CongestionControl.BLOCK
        pub = session.declare_publisher(EFFORT_KEY.format(domain=0), express=True,
                                        congestion_control=block)  # fmt: skip

        def on_state(sample: zenoh.Sample) -> None:
            m = STORE.deserialize_cdr(sample.payload.to_bytes(), "sensor_msgs/msg/JointState")
            stamp = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
            q, dq = m.position, m.velocity
            dt = (stamp - last["t"]) * 1e-9 if last else 0.0
            ddq = (dq - last["dq"]) / dt if last else np.zeros_like(dq)
            last.update(t=stamp, dq=dq)
            tau = pin.rnea(model, data, q, dq, ddq)
            out = JointState(header=m.header, name=m.name, position=q, velocity=dq, effort=tau)
            seq = last["seq"] = last.get("seq", 0) + 1
            head = (zenoh.ext.Int64(seq), zenoh.ext.Int64(time.time_ns()), gid)
            att = zenoh.ext.z_serialize(head)
            pub.put(bytes(STORE.serialize_cdr(out, "sensor_msgs/msg/JointState")), attachment=att)

        sub = session.declare_subscriber(STATE_KEY.format(domain=0), on_state)
        token = "@ros2_lv/0/anchor/0/1/MS/%/%/zendyn/%joint_states/x"  # the talker waits for it
        alive = session.liveliness().declare_token(token)
        threading.Event().wait(float(os.environ.get("ANCHOR_SECONDS", "600")))
        alive.undeclare()
        sub.undeclare()


def one(answerer: str, rate: float, seconds: float, workers: int) -> dict:
    """Talk to one answerer at `rate` for `seconds` through a fresh router."""
    from zendyn.actors.data.transport import free_port
    from zendyn.schema import load_robot

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    count = int(rate * seconds)
    zendyn = answerer.startswith("zendyn")
    joints = ",".join(load_robot("ur5").coordinates)
    procs = [subprocess.Popen([*CLI, "router", "--listen", endpoint, "--seconds",
                               str(seconds + 120)], stdout=subprocess.DEVNULL)]  # fmt: skip
    time.sleep(0.5)
    with tempfile.TemporaryDirectory() as tmp:
        if zendyn:
            cmd = [*CLI, "run", "--robot", "ur5", "--sources", "ros2", "--connect", endpoint,
                   "--ticks", str(count), "--workers", str(workers), "--quiet",
                   "--json", f"{tmp}/run.json"]  # fmt: skip
            cmd += ["--in-process"] if answerer == "zendyn-in-process" else []
        else:
            cmd = [sys.executable, __file__, "--responder", endpoint]
        path = os.pathsep.join(filter(None, (str(HERE), os.environ.get("PYTHONPATH"))))
        env = dict(os.environ, ANCHOR_SECONDS=str(seconds + 60), PYTHONPATH=path)
        procs.append(subprocess.Popen(cmd, env=env))
        try:
            subprocess.run([sys.executable, str(TALKER), "--connect", endpoint, "--joints", joints,
                            "--rate", str(rate), "--count", str(count), "--wait", "120",
                            "--out", f"{tmp}/talk.json"], check=True)  # fmt: skip
            talked = json.loads(Path(f"{tmp}/talk.json").read_text())
            if zendyn:  # it exits once it has answered `count` (the anchor waits to be ended)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    procs[-1].wait(timeout=30)
        finally:
            for p in reversed(procs):
                p.terminate()
                p.wait(timeout=30)
        if zendyn:  # SIGTERM'd or not, the run wrote its summary
            bridge = json.loads(Path(f"{tmp}/run.json").read_text())["bridge_latency_ms"]
    return {
        "answerer": answerer, "rate_hz": rate, "seconds": seconds, "sent": talked["sent"],
        "answered": talked["answered"], "latency_ms": talked["latency_ms"],
        "workers": workers if zendyn else 0,
        # from a state's arrival in zendyn to its effort's put, as the run's summary says
        **({"bridge_latency_ms": bridge} if zendyn else {}),
    }  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rates", default="500,1000")
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--workers", type=int, default=1, help="zendyn's workers (default 1)")
    p.add_argument("--json", help="write the rows to FILE")
    p.add_argument("--responder", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.responder:
        responder(args.responder)
        return
    rows = []
    for rate in (float(r) for r in args.rates.split(",")):
        for answerer in ANSWERERS:
            row = one(answerer, rate, args.seconds, args.workers)
            rows.append(row)
            lat = row["latency_ms"]
            print(f"{answerer:>17} {rate:>6.0f} Hz: answered {row['answered']}/{row['sent']},"
                  f" p50 {lat['p50']:.2f} ms, p99 {lat['p99']:.2f} ms", flush=True)  # fmt: skip
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows}, indent=1))


if __name__ == "__main__":
    main()
