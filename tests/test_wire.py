"""The wire format: round trips, every validation, and random damage never escaping."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from zendyn.actors.data.wire import MAGIC, decode, encode
from zendyn.schema import MalformedPayloadError


def test_round_trip_ticks_first_and_ticks_last() -> None:
    values = np.random.default_rng(0).normal(size=(5, 3, 4))
    frame = decode(encode("r1", 40, values), "r1", (3, 4))
    assert frame.first == 40 and frame.count == 5 and frame.run == "r1"
    np.testing.assert_array_equal(frame.values, values)
    stored = np.ascontiguousarray(np.moveaxis(values, 0, -1))  # (3, 4, ticks)
    frame = decode(encode("r1", 40, stored, ticks_last=True), "r1", (3, 4))
    np.testing.assert_array_equal(frame.values, values)


def test_header_is_the_documented_layout() -> None:
    payload = encode("abc", 7, np.arange(6.0).reshape(2, 3))
    magic, version, dtype, ndim, flags, rlen, first, count = struct.unpack_from(
        "<4sBBBBHQI", payload
    )
    assert (magic, version, dtype, ndim, flags, rlen, first, count) == (MAGIC, 1, 1, 1, 0, 3, 7, 2)
    assert struct.unpack_from("<I", payload, 22) == (3,)
    assert payload[26:29] == b"abc"
    np.testing.assert_array_equal(np.frombuffer(payload[29:], "<f8"), np.arange(6.0))


@pytest.mark.parametrize(
    ("payload", "kwargs", "message"),
    [
        (b"short", {}, "shorter than"),
        (b"XXXX" + encode("r", 0, np.zeros((1, 2)))[4:], {}, "bad magic"),
        (encode("r", 0, np.zeros((1, 2)))[:4] + b"\x09" + encode("r", 0, np.zeros((1, 2)))[5:], {}, "version"),
        (encode("other", 0, np.zeros((1, 2))), {"run": "r"}, "of run 'other'"),
        (encode("r", 0, np.zeros((1, 2))), {"shape": (3,)}, r"shape \(2,\)"),
        (encode("r", 0, np.zeros((1, 2)))[:-3], {}, "bytes of values"),
        (encode("r", 0, np.array([[1.0, np.nan]])), {}, "non-finite"),
    ],
)  # fmt: skip
def test_malformed_payloads_are_named(payload: bytes, kwargs: dict, message: str) -> None:
    with pytest.raises(MalformedPayloadError, match=message):
        decode(payload, **kwargs)


def test_random_damage_raises_only_malformed_payload() -> None:
    rng = np.random.default_rng(1)
    good = encode("run", 3, rng.normal(size=(4, 6)))
    for _ in range(2000):
        bad = bytearray(good)
        for at in rng.integers(0, len(bad), rng.integers(1, 6)):
            bad[at] = rng.integers(0, 256)
        cut = bytes(bad[: rng.integers(0, len(bad) + 1)]) if rng.random() < 0.3 else bytes(bad)
        try:
            frame = decode(cut, "run", (6,))
        except MalformedPayloadError:
            continue
        assert frame.values.shape == (frame.count, 6) and np.isfinite(frame.values).all()


def test_every_key_a_run_builds_parses_back() -> None:
    """RunKeys builds the keys and takes them apart again (no key is split by hand)."""
    from zendyn.actors.data.keys import RunKeys
    from zendyn.schema import NodeId

    k = RunKeys("r1")
    assert k.parse(k.worker("w2")).worker == "w2"
    token = k.parse(k.host("lab2", "lab2-w0"))
    assert (token.control, token.host, token.worker) == ("hosts", "lab2", "lab2-w0")
    link = k.parse(k.link("w0", "sink"))
    assert (link.control, link.worker, link.receiver) == ("link", "w0", "sink")
    assert k.parse(k.ready("w1")).worker == "w1" and k.parse(k.stats("w1")).control == "stats"
    assert k.parse(k.telemetry("w3", "counters")).worker == "w3"
    node = k.parse(k.node(NodeId.parse("c/3/2/1")))
    assert node.control == "" and node.kind == "c" and node.chunks == ("c", "3", "2", "1")
    assert node.node == NodeId.parse("c/3/2/1") and k.parse(k.node(NodeId("q"))).node == NodeId("q")
    assert k.nodes("H") == "zendyn/r1/H/**" and k.nodes("base", indexed=False) == "zendyn/r1/base"
    assert k.under("@link/w0/sink") == k.link("w0", "sink") and k.under("QD/3") == "zendyn/r1/QD/3"
    with pytest.raises(MalformedPayloadError, match="not a node's key"):
        _ = k.parse(k.ready("w1")).node
    for bad in ("zendyn/r2/@ready/w1", "zendyn/r1", "other/r1/q", "zendyn/r1/"):
        with pytest.raises(MalformedPayloadError):
            k.parse(bad)
    with pytest.raises(MalformedPayloadError, match="no chunk"):
        _ = k.parse(k.stop).worker


def test_a_channel_s_key_is_its_sender_s_link_or_part_or_the_source_key() -> None:
    """A worker's typed input channels map to the keys its senders publish on: the whole
    link, the part of one depth (a cycle of workers), the source's public key; and their
    telemetry names stay `w:<sender>[~<depth>]`, `src:<kind>`."""
    from zendyn.actors.core.state import Channel, Dest
    from zendyn.actors.data.keys import RunKeys

    k = RunKeys("r1")
    assert k.channel(Channel("w0"), "w1") == k.link("w0", Dest("w1")) == "zendyn/r1/@link/w0/w1"
    assert k.channel(Channel("w0", 3), "w1") == k.link("w0", Dest("w1", 3))
    assert k.parse(k.channel(Channel("w0", 3), "w1")).receiver == "w1~3"
    assert k.channel(Channel("q", key=True), "w1") == "zendyn/r1/q"
    assert [str(c) for c in (Channel("src"), Channel("w2", 4), Channel("fext", key=True))] == [
        "w:src", "w:w2~4", "src:fext"
    ]  # fmt: skip
    assert str(Dest("sink")) == "sink" and str(Dest("w2", 5)) == "w2~5"
