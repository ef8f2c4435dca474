"""ROS 2 bags in and out, through rosbags as the independent writer and reader: a bag's
JointStates (joints by name, in any order, with extra ones) to efforts equal to
Pinocchio's rnea, every time difference from the stamps' integer nanoseconds."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import CLI
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from zendyn.actors.ros2 import jointstate_cdr, mcap_scan, rosbag
from zendyn.actors.ros2.rosbag import EFFORT_TOPIC, read_joint_states
from zendyn.schema import InputError, build_schema, load_robot, pinocchio_tau

STORE = get_typestore(Stores.ROS2_JAZZY)
STATE, HEADER, TIME = (STORE.types[t] for t in (
    "sensor_msgs/msg/JointState", "std_msgs/msg/Header", "builtin_interfaces/msg/Time"))  # fmt: skip
EPOCH_NS = 1_766_400_000_123_456_789  # 2025-12-22: float seconds keep only 1e-7 s here
UR5 = load_robot("ur5")
FIELDS = ("position", "velocity", "effort")


def write_bag(
    path: Path, count: int, velocity: bool = True, storage: StoragePlugin = StoragePlugin.MCAP,
    names: list[str] | None = None, topic: str = "/joint_states", bad_at: int | None = None,
    compression: CompressionMode = CompressionMode.NONE,
) -> np.ndarray:  # fmt: skip
    """A bag of UR5 JointStates at about 500 Hz (jittered stamps), its joints reversed and
    a gripper's added; returns the stamps (int64 ns)."""
    names = names or [*UR5.coordinates[::-1], "gripper"]
    rng = np.random.default_rng(count)
    stamps = EPOCH_NS + np.cumsum(rng.integers(1_900_000, 2_100_000, count))
    bag = Writer(path, version=9, storage_plugin=storage)
    if compression != CompressionMode.NONE:
        bag.set_compression(compression, CompressionFormat.ZSTD)
    with bag as writer:
        connection = writer.add_connection(topic, STATE.__msgtype__, typestore=STORE)
        for i, ns in enumerate(int(s) for s in stamps):
            t = (ns - EPOCH_NS) * 1e-9
            q, dq = np.sin(t + np.arange(len(names))), np.cos(t + np.arange(len(names)))
            if i == bad_at:
                q[0] = np.nan
            message = STATE(header=HEADER(stamp=TIME(sec=ns // 10**9, nanosec=ns % 10**9),
                                          frame_id="base"), name=names, position=q,
                            velocity=dq if velocity else np.zeros(0), effort=np.zeros(0))  # fmt: skip
            writer.write(connection, ns, STORE.serialize_cdr(message, STATE.__msgtype__))
    return stamps


def expected(stamps: np.ndarray, velocity: bool) -> tuple[np.ndarray, ...]:
    """q, dq, ddq in UR5's order: the sines and cosines written, differenced here over the
    integer-nanosecond steps (central inside, one-sided at the ends)."""
    t = (stamps - EPOCH_NS) * 1e-9
    order = np.arange(6)[::-1]  # the bag's joints are reversed
    q = np.sin(t[:, None] + order)
    dq = np.cos(t[:, None] + order)

    def slope(x: np.ndarray) -> np.ndarray:
        i = np.arange(len(x))
        a, b = np.minimum(i + 1, len(x) - 1), np.maximum(i - 1, 0)
        return (x[a] - x[b]) / ((stamps[a] - stamps[b]) * 1e-9)[:, None]

    dq = dq if velocity else slope(q)
    return q, dq, slope(dq)


def efforts(path: Path) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """The stamps, efforts and joint names of an output bag, read back with rosbags."""
    stamps, tau = [], []
    with AnyReader([path], default_typestore=STORE) as reader:
        (connection,) = reader.connections
        assert (connection.topic, connection.msgtype) == (EFFORT_TOPIC, STATE.__msgtype__)
        for _, _, raw in reader.messages():
            m = reader.deserialize(raw, connection.msgtype)
            stamps.append(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec)
            tau.append(m.effort)
            names = list(m.name)
    return np.array(stamps), np.array(tau), names


@pytest.mark.parametrize(
    ("storage", "velocity"), [(StoragePlugin.MCAP, True), (StoragePlugin.SQLITE3, False)]
)
def test_a_bag_in_efforts_out_equal_to_pinocchio(
    tmp_path: Path, storage: StoragePlugin, velocity: bool
) -> None:
    bag, out = tmp_path / "in", tmp_path / "effort.mcap"
    stamps = write_bag(bag, 1500, velocity, storage)
    checked = 1500 if velocity else 700  # --pinocchio-ticks: the first 700 against Pinocchio
    run = subprocess.run([*CLI, "run", "--robot", "ur5", "--trajectory", str(bag), "--out",
                          str(out), "--json", "-", "--quiet", "--pinocchio-ticks", str(checked)],
                         capture_output=True, text=True, check=True, timeout=300)  # fmt: skip
    summary = json.loads(run.stdout)
    assert summary["completed"] == 1500 and summary["max_abs_diff_pinocchio"] <= 1e-9
    assert summary["pinocchio_checked_ticks"] == checked
    got_stamps, tau, names = efforts(out)
    assert (got_stamps == stamps).all() and names == list(UR5.coordinates)
    q, dq, ddq = expected(stamps, velocity)
    ref = pinocchio_tau(build_schema(UR5), q, dq, ddq)
    assert np.max(np.abs(tau - ref) / np.maximum(1, np.abs(ref))) <= 1e-9


def test_a_single_mcap_file_reads_as_its_folder(tmp_path: Path) -> None:
    stamps = write_bag(tmp_path / "bag", 50)
    (single,) = (tmp_path / "bag").glob("*.mcap")
    states = read_joint_states(single, UR5)
    q, dq, ddq = expected(stamps, True)
    assert (states.stamps == stamps).all()
    np.testing.assert_allclose(states.q, q, rtol=0, atol=1e-15)
    np.testing.assert_allclose(states.dq, dq, rtol=0, atol=1e-15)
    np.testing.assert_allclose(states.ddq, ddq, rtol=1e-12, atol=1e-9)
    assert states.rate_hz == pytest.approx(500, rel=0.05)


def _rosbags_messages(path: Path) -> list[bytes]:
    with AnyReader([path], default_typestore=STORE) as reader:
        return [bytes(raw) for _, _, raw in reader.messages()]


@pytest.mark.parametrize("compression", [CompressionMode.NONE, CompressionMode.STORAGE])
def test_an_mcap_is_scanned_to_the_messages_rosbags_reads(
    tmp_path: Path, compression: CompressionMode
) -> None:
    """Several chunks (1 MiB each, as rosbags writes them), uncompressed or zstd: the same
    messages in the same order as rosbags' reader; and the same joint states from them."""
    write_bag(tmp_path / "bag", 8000, compression=compression)
    (file,) = (tmp_path / "bag").glob("*.mcap")
    scanned = mcap_scan.scan(file)
    assert scanned is not None and len(scanned.chunks) >= 3
    ((channel, (topic, schema)),) = scanned.channels.items()
    assert (topic, schema) == ("/joint_states", "sensor_msgs/msg/JointState")
    assert scanned.counts == {channel: 8000}
    blocks = list(scanned.messages({channel}))
    assert all(isinstance(b, np.ndarray) for b in blocks)  # one layout: rows, chunk by chunk
    assert [bytes(m) for b in blocks for m in b] == _rosbags_messages(file)


def test_efforts_are_written_as_rosbags_writes_them_one_by_one(tmp_path: Path) -> None:
    """The rows written a chunk at a time (`mcap_rows`) are the bytes rosbags' `write` of
    each message gives: records, chunk boundaries, indexes, summary, across chunks."""
    count = 8000  # over 1 MiB of records: several chunks
    rng = np.random.default_rng(5)
    stamps = EPOCH_NS + np.cumsum(rng.integers(1_900_000, 2_100_000, count))
    q, dq, tau = (rng.standard_normal((count, UR5.n)) for _ in range(3))
    rosbag.write_efforts(tmp_path / "rows.mcap", UR5, stamps, q, dq, tau)
    layout = jointstate_cdr.Layout.of(b"", tuple(c.encode() for c in UR5.coordinates), (6, 6, 6))
    rows = jointstate_cdr.encode(layout, stamps, (q, dq, tau))
    one_by_one = tmp_path / "oracle" / "bag"  # the name write_efforts gives its bag (metadata)
    one_by_one.parent.mkdir()
    with Writer(one_by_one, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection(EFFORT_TOPIC, STATE.__msgtype__, typestore=STORE)
        for ns, row in zip(stamps.tolist(), rows, strict=True):
            writer.write(connection, ns, row.tobytes())
    (one,) = one_by_one.glob("*.mcap")
    assert (tmp_path / "rows.mcap").read_bytes() == one.read_bytes()
    assert len(mcap_scan.scan(one).chunks) >= 3


def test_a_bag_compressed_message_by_message_is_read_by_rosbags(tmp_path: Path) -> None:
    """rosbag2's per-message compression is not the scan's: rosbags reads such a bag, to
    the same joint states as the same bag uncompressed."""
    write_bag(tmp_path / "plain", 40)
    write_bag(tmp_path / "each", 40, compression=CompressionMode.MESSAGE)
    assert rosbag._mcap_file(tmp_path / "each") is None
    (single,) = (tmp_path / "each").glob("*.mcap")  # its own metadata says so too
    assert mcap_scan.scan(single) is None
    plain, each = (
        read_joint_states(tmp_path / "plain", UR5),
        read_joint_states(tmp_path / "each", UR5),
    )
    assert (plain.stamps == each.stamps).all() and (plain.q == each.q).all()


def test_a_file_that_is_not_mcap_is_refused_in_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + b"\x01" + b"\xff" * 20)  # a record longer than the file
    with pytest.raises(InputError, match=r"cannot read bag .*bad\.mcap"):
        read_joint_states(bad, UR5)


@pytest.mark.parametrize(
    ("kwargs", "read", "why"),
    [
        ({"names": ["a", "b"]}, {}, "message 0 on /joint_states has no joint 'shoulder_pan_joint' of ur5"),
        ({}, {"topic": "/states"}, "no topic /states (topics: /joint_states)"),
        ({"bad_at": 7}, {}, "message 7 on /joint_states has a non-finite position or velocity"),
    ],
)  # fmt: skip
def test_a_bad_bag_is_refused_in_one_line(
    tmp_path: Path, kwargs: dict, read: dict, why: str
) -> None:
    write_bag(tmp_path / "bag", 20, **kwargs)
    with pytest.raises(InputError, match="^" + re.escape(f"{tmp_path / 'bag'}: {why}") + "$"):
        read_joint_states(tmp_path / "bag", UR5, **read)


def test_a_bag_missing_a_joint_exits_2_in_one_line(tmp_path: Path) -> None:
    write_bag(tmp_path / "bag", 20, names=list(UR5.coordinates[:5]))
    run = subprocess.run([*CLI, "run", "--robot", "ur5", "--trajectory", str(tmp_path / "bag")],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert run.returncode == 2
    assert run.stderr.strip().splitlines()[-1].endswith("has no joint 'wrist_3_joint' of ur5")


@pytest.mark.parametrize("frame", ["", "base_link"])
@pytest.mark.parametrize("counts", [(3, 3, 0), (3, 0, 0), (3, 3, 3), (0, 0, 0)])
def test_the_cdr_codec_is_rosbags_byte_for_byte(frame: str, counts: tuple[int, int, int]) -> None:
    rng = np.random.default_rng(len(frame) + sum(counts))
    names = ["j1", "joint_two", "x"] if counts[0] else []
    messages = [STATE(header=HEADER(stamp=TIME(sec=1_766_400_000 + i, nanosec=999_999_999 - i),
                                    frame_id=frame), name=names,
                      **{f: rng.normal(size=c) for f, c in zip(FIELDS, counts, strict=True)})
                for i in range(4)]  # fmt: skip
    raws = [bytes(STORE.serialize_cdr(m, STATE.__msgtype__)) for m in messages]
    layout, stamps, rows = jointstate_cdr.decode(raws)
    assert layout.names == tuple(n.encode() for n in names) and layout.counts == counts
    assert stamps.tolist() == [(1_766_400_000 + i) * 10**9 + 999_999_999 - i for i in range(4)]
    arrays = tuple(layout.values(rows, f) for f in range(3))
    for f, name in enumerate(FIELDS):
        assert (arrays[f] == np.array([getattr(m, name) for m in messages]).reshape(4, -1)).all()
    assert [row.tobytes() for row in jointstate_cdr.encode(layout, stamps, arrays)] == raws
    for k, raw in enumerate(raws):  # one message at a time, as a live topic's come
        assert layout.fits(raw)
        stamp, position, velocity = layout.one(raw)
        assert stamp == stamps[k] and (position == arrays[0][k]).all()
        assert (velocity == arrays[1][k]).all()
        assert layout.message(stamp, tuple(a[k] for a in arrays)) == raw
    other = STATE(header=HEADER(stamp=TIME(sec=0, nanosec=0), frame_id=frame + "x"), name=names,
                  position=np.zeros(counts[0]), velocity=np.zeros(counts[1]),
                  effort=np.zeros(counts[2]))  # fmt: skip
    other_raw = bytes(STORE.serialize_cdr(other, STATE.__msgtype__))
    assert jointstate_cdr.decode([*raws, other_raw]) is None and not layout.fits(other_raw)


def test_messages_that_change_their_joints_are_read_one_by_one(tmp_path: Path) -> None:
    """Half the bag names its joints in one order, half in another (and with no gripper):
    no shared layout, so rosbags decodes each; the states are the same."""
    a, b = tmp_path / "a", tmp_path / "b"
    stamps = write_bag(a, 40)
    with Writer(b, version=9, storage_plugin=StoragePlugin.MCAP) as writer, AnyReader(
        [a], default_typestore=STORE
    ) as reader:  # fmt: skip
        connection = writer.add_connection("/joint_states", STATE.__msgtype__, typestore=STORE)
        for i, (_, ns, raw) in enumerate(reader.messages()):
            m = reader.deserialize(raw, STATE.__msgtype__)
            if i >= 20:
                keep = slice(0, 6)  # drop the gripper, names still reversed
                m = STATE(header=m.header, name=m.name[keep], position=m.position[keep],
                          velocity=m.velocity[keep], effort=m.effort)  # fmt: skip
            writer.write(connection, ns, STORE.serialize_cdr(m, STATE.__msgtype__))
    fast, slow = read_joint_states(a, UR5), read_joint_states(b, UR5)
    assert (slow.stamps == stamps).all()
    for x, y in ((fast.q, slow.q), (fast.dq, slow.dq), (fast.ddq, slow.ddq)):
        assert (x == y).all()


def test_reading_and_writing_a_long_bag_says_how_far_it_is(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(rosbag, "PROGRESS", 10)  # a line every 10 messages, not 100,000
    write_bag(tmp_path / "bag", 25)
    said: list[str] = []
    states = rosbag.read_joint_states(tmp_path / "bag", UR5, say=said.append)
    out = tmp_path / "effort.mcap"
    rosbag.write_efforts(out, UR5, states.stamps, states.q, states.dq, states.q, said.append)
    assert said == [f"reading {tmp_path / 'bag'}: 10 of 25 messages",
                    f"reading {tmp_path / 'bag'}: 20 of 25 messages",
                    f"writing {out}: 10 of 25 messages", f"writing {out}: 20 of 25 messages"]  # fmt: skip
