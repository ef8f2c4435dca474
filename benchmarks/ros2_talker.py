"""A ROS 2 node as rmw_zenoh makes one, without ROS and without zendyn: JointStates out at a
rate, efforts read back, the time between them measured at this session.

It follows rmw_zenoh's design document (Jazzy 0.2.4 and later) on its own: the data keys
`<domain>/<topic>/<DDS type>/<RIHS01 hash>`, the 33-byte attachment (zenoh-ext: int64
sequence number, int64 source time, a 16-byte gid), CDR through rosbags, and it waits for
the answering node's subscriber token before it publishes. tests/test_ros2_live.py runs
it against `zendyn run --sources ros2`; `bench_ros2_live.py` times it.

    python benchmarks/ros2_talker.py --connect tcp/127.0.0.1:7447 --joints a,b --rate 500 \\
        --count 1000 --out talk.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import threading
import time

import numpy as np
import zenoh
import zenoh.ext
from rosbags.typesys import Stores, get_typestore

STATE_KEY = "{domain}/joint_states/sensor_msgs::msg::dds_::JointState_/RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"  # noqa: E501
EFFORT_KEY = "{domain}/zendyn/joint_effort/sensor_msgs::msg::dds_::JointState_/RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"  # noqa: E501
ANSWERER = "@ros2_lv/{domain}/*/*/*/MS/%/%/zendyn/%joint_states/**"
STORE = get_typestore(Stores.ROS2_JAZZY)
JointState = STORE.types["sensor_msgs/msg/JointState"]
Header = STORE.types["std_msgs/msg/Header"]
Time = STORE.types["builtin_interfaces/msg/Time"]


def joint_state(stamp_ns: int, names: list[str], q: np.ndarray, dq: np.ndarray | None) -> bytes:
    """A JointState's CDR bytes (rosbags)."""
    header = Header(stamp=Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id="")
    velocity = np.zeros(0) if dq is None else np.ascontiguousarray(dq, dtype=float)
    message = JointState(header=header, name=names, position=np.ascontiguousarray(q, dtype=float),
                         velocity=velocity, effort=np.zeros(0))  # fmt: skip
    return bytes(STORE.serialize_cdr(message, "sensor_msgs/msg/JointState"))


def attachment(seq: int, gid: bytes) -> bytes:
    values = (zenoh.ext.Int64(seq), zenoh.ext.Int64(time.time_ns()), gid)
    return zenoh.ext.z_serialize(values).to_bytes()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--connect", required=True)
    p.add_argument("--domain", type=int, default=0)
    p.add_argument("--joints", required=True, help="comma-separated joint names")
    p.add_argument("--rate", type=float, default=500.0)
    p.add_argument("--count", type=int, default=1000)
    p.add_argument("--no-velocity", action="store_true", help="publish positions only")
    p.add_argument(
        "--extra",
        action="store_true",
        help="also publish one message of each bad kind (counted, not answered)",
    )
    p.add_argument("--wait", type=float, default=30.0, help="seconds to wait for the answerer")
    p.add_argument("--out", required=True, help="JSON: what was sent and what came back")
    args = p.parse_args()
    names = args.joints.split(",")
    n = len(names)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    sent: dict[int, float] = {}
    back: dict[int, dict] = {}
    lock = threading.Lock()
    everything = threading.Event()

    def on_effort(sample: zenoh.Sample) -> None:
        arrived = time.perf_counter()
        m = STORE.deserialize_cdr(sample.payload.to_bytes(), "sensor_msgs/msg/JointState")
        stamp = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
        raw = sample.attachment.to_bytes() if sample.attachment is not None else b""
        seq, _source_ns, gid = zenoh.ext.z_deserialize(
            tuple[zenoh.ext.Int64, zenoh.ext.Int64, bytes], zenoh.ZBytes(raw)
        )
        with lock:
            back[stamp] = {
                "arrived": arrived, "names": list(m.name), "position": m.position.tolist(),
                "velocity": m.velocity.tolist(), "effort": m.effort.tolist(),
                "attachment": {"size": len(raw), "seq": int(seq), "gid": bytes(gid).hex()},
            }  # fmt: skip
            if len(back) >= args.count:
                everything.set()

    with zenoh.open(conf) as session:
        session.declare_subscriber(EFFORT_KEY.format(domain=args.domain), on_effort)
        deadline = time.monotonic() + args.wait
        while not any(True for _ in session.liveliness().get(ANSWERER.format(domain=args.domain),
                                                                timeout=1.0)):  # fmt: skip
            if time.monotonic() > deadline:
                raise SystemExit(f"no zendyn node subscribes to joint_states within {args.wait} s")
            time.sleep(0.1)
        time.sleep(0.2)  # the answerer's publisher of efforts reaches this session's subscriber
        block = zenoh.CongestionControl.BLOCK  # reliable, as ROS 2's default QoS
        key = STATE_KEY.format(domain=args.domain)
        pub = session.declare_publisher(key, express=True, congestion_control=block)
        gid = os.urandom(16)
        if args.extra:  # each of these is counted by the answerer and never answered
            other = STATE_KEY.format(domain=args.domain).rsplit("/", 1)[0] + "/RIHS01_" + "0" * 64
            session.put(other, joint_state(1, names, np.zeros(n), np.zeros(n)))
            pub.put(joint_state(2, names[:-1], np.zeros(n - 1), np.zeros(n - 1)))
            pub.put(joint_state(3, names, np.full(n, math.nan), np.zeros(n)))
            pub.put(b"\x00\x01\x00\x00 not a joint state")
        period = 1.0 / args.rate
        stamp0 = 1_766_400_000 * 10**9  # 2025-12-22, an epoch where float seconds lose 1e-7 s
        states = []
        start = time.perf_counter()
        for i in range(args.count):
            due = start + i * period
            if (ahead := due - time.perf_counter()) > 0:
                time.sleep(ahead)  # no spinning: the answerer needs the machine's cores
            t = i * period
            stamp = stamp0 + round(t * 1e9)
            q = 0.4 * np.sin(2 * np.pi * 0.5 * t + np.arange(n))
            dq = 0.4 * np.pi * np.cos(2 * np.pi * 0.5 * t + np.arange(n))
            raw = joint_state(stamp, names, q, None if args.no_velocity else dq)
            with lock:
                sent[stamp] = time.perf_counter()
            pub.put(raw, attachment=attachment(i + 1, gid))
            states.append({"stamp": stamp, "q": q.tolist(), "dq": dq.tolist()})
        everything.wait(timeout=60.0)  # a first run's workers may still compile kernels
        with lock:
            latency = [1e3 * (back[s]["arrived"] - sent[s]) for s in sent if s in back]
            replies = [dict(back[s], stamp=s) for s in sorted(back)]
    result = {
        "sent": len(sent), "answered": len(latency), "rate_hz": args.rate,
        "latency_ms": {
            "p50": float(np.percentile(latency, 50)) if latency else None,
            "p99": float(np.percentile(latency, 99)) if latency else None,
        },
        "latencies_ms": latency,
        "states": states, "replies": replies,
    }  # fmt: skip
    with open(args.out, "w") as f:
        json.dump(result, f)


if __name__ == "__main__":
    main()
