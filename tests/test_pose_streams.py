"""The UDP pose stream and zenoh: the documented format's bytes, the sequence rules, the
allow-list, on real sockets on 127.0.0.1 and real zenoh sessions on the loopback interface."""

from __future__ import annotations

import asyncio
import json
import math
import socket
import struct
import uuid

import numpy as np
import pytest

from drivers.errors import LinkLost, UriError
from drivers.registry import pose_source
from drivers.udppose import (
    MAGIC,
    RESTART_AFTER,
    SIZE,
    PoseFormatError,
    PoseStream,
    decode,
    encode,
    encode_json,
    parse_uri,
    wire_pose,
)
from drivers.zenohpose import ZenohPosePublisher
from drivers.zenohpose import parse_uri as parse_zenoh


def test_the_binary_format_is_the_documented_one() -> None:
    """Written by hand from the table in drivers.udppose, not by the encoder."""
    raw = (
        b"GSP1"
        + struct.pack("<I", 7)
        + struct.pack("<d", 12.5)
        + struct.pack("<f", 0.004)
        + struct.pack("<I", 1)
        + struct.pack("<3d", 1.0, 2.0, 0.5)
        + struct.pack("<4d", 0.0, 0.0, math.sin(0.25), math.cos(0.25))
    )
    assert len(raw) == SIZE == 80
    w = decode(raw)
    assert (w.seq, w.position_m, w.stamp_s) == (7, (1.0, 2.0, 0.5), 12.5)
    assert w.age_s == pytest.approx(0.004)
    assert w.attitude_xyzw == (0.0, 0.0, math.sin(0.25), math.cos(0.25))
    assert encode(w) == raw
    no_att = raw[:20] + struct.pack("<I", 0) + raw[24:]
    assert decode(no_att).attitude_xyzw is None


def test_json_lines() -> None:
    w = decode(b'{"seq": 3, "p": [1, 2, 3], "q": [0, 0, 0, 1], "age": 0.01}\n')
    assert (w.seq, w.position_m, w.attitude_xyzw, w.age_s) == (3, (1, 2, 3), (0, 0, 0, 1), 0.01)
    w = decode(b'{"seq": 1, "p": [0, 0, 0]}\n{"seq": 2, "p": [4, 5, 6]}')
    assert (w.seq, w.position_m, w.attitude_xyzw) == (2, (4, 5, 6), None)
    assert decode(encode_json(wire_pose(9, (1, 2, 3), (0, 0, 1, 0)))).seq == 9


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"GSP2" + bytes(76), "magic"),
        (MAGIC + bytes(10), "size"),
        (b"{not json", "json"),
        (b'{"p": [1, 2, 3]}', "json_field"),
        (b'{"seq": 1, "p": [1, 2]}', "json_field"),
        (b'{"seq": -1, "p": [1, 2, 3]}', "json_field"),
        (b'{"seq": 1}', "json_field"),
        (b"[1, 2]", "size"),
    ],
)
def test_bad_datagrams_name_why(data: bytes, reason: str) -> None:
    with pytest.raises(PoseFormatError) as e:
        decode(data)
    assert e.value.reason == reason


def test_the_sequence_rules() -> None:
    s = PoseStream("udp")
    assert s.take(encode(wire_pose(10, (0, 0, 1))), 1.0) is not None
    assert s.take(encode(wire_pose(10, (0, 0, 1))), 1.1) is None  # duplicate
    assert s.take(encode(wire_pose(9, (0, 0, 1))), 1.2) is None  # behind
    assert s.take(encode(wire_pose(12, (0, 0, 1))), 1.3) is not None  # a gap is fine
    nan = s.take(encode(wire_pose(13, (math.nan, 0, 1))), 1.4)
    skew = s.take(encode(wire_pose(14, (0, 0, 1), (0, 0, 0, 2.0))), 1.5)
    old = s.take(encode(wire_pose(15, (0, 0, 1), age_s=3.0)), 1.6)
    assert nan is skew is old is None
    aged = s.take(encode(wire_pose(16, (0, 0, 1), age_s=0.02)), 2.0)
    assert aged is not None and aged.capture_t_s == pytest.approx(1.98)
    assert {k: v for k, v in s.counts.items() if k != "packets"} == {
        "duplicate": 1,
        "out_of_order": 1,
        "nonfinite": 1,
        "bad_quaternion": 1,
        "bad_age": 1,
    }
    # wrapping at 2^32 is counting up
    w = PoseStream("udp")
    assert w.take(encode(wire_pose(2**32 - 1, (0, 0, 1))), 0.0) is not None
    assert w.take(encode(wire_pose(0, (0, 0, 1))), 0.1) is not None


def test_a_restarted_sender_is_followed_a_stuck_one_is_not() -> None:
    s = PoseStream("udp")
    assert s.take(encode(wire_pose(5000, (0, 0, 1))), 0.0) is not None
    got = [s.take(encode(wire_pose(i, (0, 0, 1))), 0.1 * i) for i in range(1, RESTART_AFTER + 2)]
    assert all(g is None for g in got[: RESTART_AFTER - 1])
    assert got[RESTART_AFTER - 1] is not None and s.counts["restarts"] == 1
    stuck = PoseStream("udp")
    for i in range(3 * RESTART_AFTER):
        out = stuck.take(encode(wire_pose(77, (0, 0, 1))), 0.1 * i)
        assert (out is not None) is (i == 0)


def test_uri_grammar() -> None:
    assert parse_uri("udp://9000") == parse_uri("udp://0.0.0.0:9000")
    a = parse_uri("udp://127.0.0.1:9001?allow=127.0.0.1,10.0.0.5")
    assert (a.host, a.port, a.allow) == ("127.0.0.1", 9001, ("127.0.0.1", "10.0.0.5"))
    with pytest.raises(UriError, match="no port"):
        parse_uri("udp://127.0.0.1")
    with pytest.raises(UriError, match="allow must be an IP address"):
        parse_uri("udp://9000?allow=bob")
    with pytest.raises(UriError, match="unknown parameter"):
        parse_uri("udp://9000?from=1.2.3.4")
    with pytest.raises(UriError, match="no key expression"):
        parse_zenoh("zenoh://")
    with pytest.raises(UriError, match="not PROTO/ADDRESS"):
        parse_zenoh("zenoh://gs/pose?connect=127.0.0.1:7447")
    z = parse_zenoh("zenoh://gs/drone1/pose?connect=tcp/10.0.0.2:7447&scouting=off")
    assert (z.key, z.connect, z.scouting) == ("gs/drone1/pose", ("tcp/10.0.0.2:7447",), False)


def _send(port: int, packets: list[bytes], bind: str = "127.0.0.1") -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((bind, 0))
        for p in packets:
            s.sendto(p, ("127.0.0.1", port))


@pytest.mark.asyncio
async def test_udp_poses_on_loopback() -> None:
    async with pose_source("udp://127.0.0.1:0?allow=127.0.0.1") as src:
        port = src.port  # type: ignore[attr-defined]
        _send(port, [encode(wire_pose(1, (1.0, 2.0, 3.0), (0, 0, 0, 1), age_s=0.005))])
        first = await src.next_pose(2.0)
        _send(port, [encode_json(wire_pose(2, (1.5, 2.0, 3.0)))])
        second = await src.next_pose(2.0)
    np.testing.assert_allclose(first.position_m, (1.0, 2.0, 3.0))
    assert first.latency_s == pytest.approx(0.005) and first.yaw_rad == 0.0
    assert second.seq == 2 and second.attitude_xyzw is None


@pytest.mark.asyncio
async def test_a_rehearsal_takes_the_newest_pose_again_and_keeps_nothing() -> None:
    """PoseSource.rehearse (before a `fly --tick pose` tick): the newest pose's datagram
    through a stream of its own; the source's pose, counts and sequence are untouched."""
    heard: list[object] = []
    async with pose_source("udp://127.0.0.1:0") as src:
        port = src.port  # type: ignore[attr-defined]
        src.rehearse()  # before any pose: nothing to take
        _send(port, [encode(wire_pose(7, (1.0, 2.0, 3.0), (0, 0, 0, 1)))])
        first = await src.next_pose(2.0)
        src.listeners.append(heard.append)
        counts = dict(src.counts)
        for _ in range(2):
            src.rehearse()  # (the same datagram twice: no duplicate counted, anywhere)
        assert src.latest is first and dict(src.counts) == counts and heard == []
        assert src.stream.last_seq == 7  # type: ignore[attr-defined]
        rehearsal = src._rehearsal  # type: ignore[attr-defined]
        assert rehearsal.counts["packets"] == 2 and rehearsal.counts["duplicate"] == 0
        _send(port, [encode(wire_pose(8, (1.5, 2.0, 3.0)))])
        second = await src.next_pose(2.0)  # the next real one is taken as before
    assert second.seq == 8 and len(heard) == 1


@pytest.mark.asyncio
async def test_a_sender_outside_the_allow_list_is_rejected_and_counted() -> None:
    async with pose_source("udp://0.0.0.0:0?allow=127.0.0.1") as src:
        port = src.port  # type: ignore[attr-defined]
        # 127.0.0.2 is loopback too (all of 127/8), but not the address allowed
        _send(port, [encode(wire_pose(i, (0, 0, 1))) for i in range(5)], bind="127.0.0.2")
        with pytest.raises(LinkLost, match="rejected_sender 5"):
            await src.next_pose(0.5)
        assert src.latest is None
        assert src.status()["senders"] == {"rejected 127.0.0.2": 5}


@pytest.mark.asyncio
async def test_udp_port_in_use_is_a_clear_error() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        src = pose_source(f"udp://127.0.0.1:{port}")
        with pytest.raises(Exception, match=f"cannot listen on 127.0.0.1:{port}"):
            await src.open()


@pytest.mark.asyncio
async def test_zenoh_poses_from_another_session_on_loopback() -> None:
    """Two zenoh peers on this machine (scouting on the loopback interface only): poses put
    by one arrive at the other, in order, with the sequence rules."""
    key = f"gs/test/{uuid.uuid4().hex[:8]}/pose"
    async with pose_source(f"zenoh://{key}") as src:
        pub = ZenohPosePublisher(f"zenoh://{key}")
        await asyncio.to_thread(pub.open)
        try:
            got = []
            seq = 0
            loop = asyncio.get_running_loop()
            deadline = loop.time() + 10.0
            while len(got) < 3 and loop.time() < deadline:
                seq += 1
                pub.put(wire_pose(seq, (0.1 * seq, 0.0, 1.0), (0, 0, 0, 1)))
                try:
                    got.append(await src.next_pose(0.2))
                except LinkLost:
                    continue  # the peers still finding each other
            pub.put(wire_pose(1, (9.0, 9.0, 9.0)))  # behind: dropped
            await asyncio.sleep(0.3)
            status = src.status()
        finally:
            await asyncio.to_thread(pub.close)
    assert len(got) == 3
    seqs = [g.seq for g in got]
    assert seqs == sorted(seqs)
    for g in got:
        assert g.source == "zenoh"
        assert g.position_m[0] == pytest.approx(0.1 * (g.seq or 0))
    assert src.latest is not None and src.latest.position_m[0] != 9.0
    assert status["counts"]["out_of_order"] == 1  # type: ignore[index]
    assert status["key"] == key
    assert json.dumps(status)  # the CLI prints it
