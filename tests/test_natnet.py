"""OptiTrack NatNet: real captures decoded (../shared/fixtures/natnet, read when present),
cross-checked against the SDK's SampleClient printout; every NatNet version's layout round
trips; bad packets are counted by reason; and the client against the project's NatNet server
on loopback (unicast, multicast, a body by name, a capture replayed)."""

from __future__ import annotations

import json
import math
import re
import socket
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from drivers.errors import LinkLost, UriError
from drivers.natnet import codec
from drivers.natnet.client import NatNetPoseSource
from drivers.natnet.codec import MessageId, NatNetDecodeError, Version
from drivers.natnet.emulator import (
    BodyPose,
    NatNetServer,
    NatNetServerCore,
    circle_poses,
    enu_to_motive,
    read_lenprefixed,
)
from drivers.natnet.session import NatNetSession, parse_uri
from drivers.registry import pose_source
from tests.conftest import SHARED

NATNET = SHARED / "fixtures" / "natnet"
MJE = NATNET / "mje-nz_python_natnet" / "test_data"
PCAP = NATNET / "extracted_from_traffic_pcapng"
NORD = NATNET / "nordmoen_natnet-decode"
V3 = Version(3, 0)


def fixture(path: Path) -> bytes:
    if not path.exists():
        pytest.skip(f"NatNet fixtures not present ({NATNET} is absent: no ../shared/)")
    return path.read_bytes()


# --- real captures -----------------------------------------------------------------------------


def test_serverinfo_of_motive_2_1() -> None:
    info = codec.decode(fixture(MJE / "serverinfo_packet_v3.bin"))
    assert isinstance(info, codec.ServerInfo)
    assert info.app_name == "Motive"
    assert info.app_version == Version(2, 1, 0, 0)
    assert info.natnet_version == Version(3, 0, 0, 0)
    assert info.clock_hz == 3312787
    assert (info.data_port, info.multicast, info.multicast_address) == (
        1511,
        True,
        "239.255.42.99",
    )


@pytest.mark.parametrize("name", ["connect_packet_v3.bin", "discovery_packet_v3.bin"])
def test_connect_and_discovery(name: str) -> None:
    msg = codec.decode(fixture(MJE / name))
    assert msg == codec.Connect("NatNetLib", Version(3, 0), Version(3, 0))


def test_modeldef_names_the_rigid_body() -> None:
    msg = codec.decode(fixture(MJE / "modeldef_packet_v3.bin"), V3)
    assert isinstance(msg, codec.ModelDef)
    assert [(rb.name, rb.id, rb.parent_id) for rb in msg.rigid_bodies] == [("RaceQuad", 2, -1)]
    rb = msg.rigid_bodies[0]
    assert rb.offset_m == (0.0, 0.0, 0.0)
    assert len(rb.marker_positions_m) == 5
    np.testing.assert_allclose(
        rb.marker_positions_m[0], (0.16115899, 0.0350516, -0.0321813), atol=1e-7
    )
    assert dict(msg.marker_sets) == {
        "RaceQuad": tuple(f"Marker{i}" for i in range(1, 6)),
        "all": tuple(f"RaceQuad_{i}" for i in range(1, 6)),
    }
    assert msg.body_id("RaceQuad") == 2 and msg.body_id("nothing") is None


def test_frame_of_motive_2_1() -> None:
    f = codec.decode(fixture(MJE / "mocapframe_packet_v3.bin"), V3)
    assert isinstance(f, codec.Frame)
    assert f.frame_number == 162734
    assert f.marker_sets == () and f.n_other_markers == 5
    (rb,) = f.rigid_bodies
    assert rb.id == 2 and rb.tracking_valid is True
    np.testing.assert_allclose(rb.position_m, (0.1744466, 1.4471314, -0.7343040), atol=1e-7)
    np.testing.assert_allclose(
        rb.quaternion_xyzw, (-0.05459423, 0.5099482, 0.04370357, -0.8573577), atol=1e-7
    )
    assert rb.mean_error_m == pytest.approx(0.0005152203, rel=1e-6)
    assert f.skeleton_bodies == () and f.n_labeled_markers == 6
    assert (f.n_force_plates, f.n_devices, f.timecode, f.timecode_sub) == (0, 0, 0, 0)
    assert f.timestamp_s == pytest.approx(1356.1166666666666, abs=1e-9)
    assert (f.mid_exposure, f.data_received, f.transmit) == (
        1416497730518,
        1416497745808,
        1416497748722,
    )
    assert f.params == 0 and f.recording is False and f.models_changed is False
    # the SDK's SampleClient printed 0.88 ms software and 5.50 ms system latency for this frame
    assert f.software_latency_s(3312787) * 1e3 == pytest.approx(0.88, abs=0.005)
    assert f.system_latency_s(3312787) * 1e3 == pytest.approx(5.50, abs=0.005)


def test_frame_with_an_occluded_marker() -> None:
    f = codec.decode(fixture(MJE / "mocapframe_packet_occluded_v3.bin"), V3)
    assert isinstance(f, codec.Frame)
    assert f.frame_number == 269007
    assert f.marker_sets == (("FakeTree", 5), ("all", 5))
    assert [(rb.id, rb.tracking_valid) for rb in f.rigid_bodies] == [(7, True)]
    assert f.n_labeled_markers == 4
    assert f.timestamp_s == pytest.approx(8966.9, abs=1e-6)


def test_echo_and_command_channel_packets() -> None:
    assert codec.decode(fixture(MJE / "echorequest_packet_v3.bin")) == codec.EchoRequest(278554190)
    assert codec.decode(fixture(MJE / "echoresponse_packet_v3.bin")) == codec.EchoResponse(
        278554190, 1416498545924
    )
    req = codec.decode(fixture(MJE / "requestmodeldef_packet_v3.bin"))
    assert req == codec.Other(MessageId.REQUEST_MODELDEF, b"")
    assert codec.decode(fixture(PCAP / "cmd_006_request_client_to_server.bin")) == codec.Request(
        "FrameRate"
    )
    rate = codec.decode(fixture(PCAP / "cmd_008_response_server_to_client.bin"))
    assert isinstance(rate, codec.Response) and rate.as_float == 120.0
    unrec = codec.decode(fixture(PCAP / "cmd_018_unrecognized_server_to_client.bin"))
    # Motive 2.1 sends whatever was in its buffer after the id (here a stale model definition)
    assert isinstance(unrec, codec.Other)
    assert unrec.message_id == MessageId.UNRECOGNIZED_REQUEST


def test_every_fixture_decodes() -> None:
    """Every captured packet, command channel and frames, in every version: none is refused."""
    files = sorted(p for p in NATNET.rglob("*.bin") if "lenprefixed" not in p.name)
    if not files:
        pytest.skip(f"NatNet fixtures not present ({NATNET} is absent: no ../shared/)")
    versions = {"1.5.0": Version(2, 5), "1.7.2": Version(2, 7), "1.9.0": Version(2, 9)}
    for path in files:
        m = re.search(r"motive-(\d\.\d\.\d)", path.name)
        v = versions[m.group(1)] if m else V3
        msg = codec.decode(path.read_bytes(), v)
        assert not isinstance(msg, codec.Other) or msg.message_id in iter(MessageId), path.name


def test_the_index_of_the_capture() -> None:
    index = json.loads(fixture(PCAP / "index.json"))
    for name, want in index.items():
        f = codec.decode((PCAP / name).read_bytes(), V3)
        assert isinstance(f, codec.Frame)
        assert f.frame_number == want["frame"]
        assert f.timestamp_s == pytest.approx(want["timestamp"], abs=1e-9)
        rb = f.body(want["rb_id"])
        assert rb is not None and rb.tracking_valid is want["tracking_valid"]
        np.testing.assert_allclose(rb.position_m, want["pos"], atol=1e-9)
        np.testing.assert_allclose(rb.quaternion_xyzw, want["quat_xyzw"], atol=1e-9)
        assert rb.mean_error_m == pytest.approx(want["mean_error"], rel=1e-9)
        assert (f.n_labeled_markers, f.n_other_markers) == (want["n_labeled"], want["n_other"])


def _sample_client_frames(text: str) -> dict[int, dict[str, object]]:
    """What the SDK's SampleClient printed, frame by frame."""
    out: dict[int, dict[str, object]] = {}
    cur: dict[str, object] | None = None
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if line.startswith("FrameID : "):
            cur = {"bodies": []}
            out[int(line.split(":")[1])] = cur
        elif cur is None:
            continue
        elif line.startswith("Timestamp : "):
            cur["timestamp"] = float(line.split(":")[1])
        elif line.startswith("Software latency : "):
            cur["software_ms"] = float(line.split(":")[1].split()[0])
        elif line.startswith("System latency : "):
            cur["system_ms"] = float(line.split(":")[1].split()[0])
        elif line.startswith("Rigid Body [ID="):
            m = re.match(r"Rigid Body \[ID=(\d+)\s+Error=([\d.]+)\s+Valid=(\d)\]", line)
            assert m, line
            vals = [float(x) for x in lines[i + 2].split()]
            cur["bodies"].append((int(m.group(1)), m.group(3) == "1", vals))  # type: ignore[union-attr]
    return out


def test_518_frames_against_the_sdk_sample_client() -> None:
    """The whole captured session: 518 frames in order, and every frame the SDK's own client
    printed agrees with ours to its two decimals (pose, timestamp, both latencies)."""
    frames = read_lenprefixed(fixture(PCAP / "all_518_frames_v3.lenprefixed.bin"))
    printed = _sample_client_frames(
        fixture(MJE / "raw" / "SampleClient_output.txt").decode("utf-8", "replace")
    )
    assert len(frames) == 518
    numbers = []
    compared = 0
    for packet in frames:
        f = codec.decode(packet, V3)
        assert isinstance(f, codec.Frame)
        numbers.append(f.frame_number)
        (rb,) = f.rigid_bodies
        assert rb.id == 2 and rb.tracking_valid
        want = printed.get(f.frame_number)
        if want is None:
            continue
        compared += 1
        assert f.timestamp_s == pytest.approx(want["timestamp"], abs=0.005 + 1e-9)
        assert f.software_latency_s(3312787) * 1e3 == pytest.approx(want["software_ms"], abs=0.0051)
        assert f.system_latency_s(3312787) * 1e3 == pytest.approx(want["system_ms"], abs=0.0051)
        ((bid, valid, vals),) = want["bodies"]  # type: ignore[misc]
        assert (bid, valid) == (2, True)
        np.testing.assert_allclose([*rb.position_m, *rb.quaternion_xyzw], vals, atol=0.0051)
    assert numbers == list(range(162734, 163252))
    assert compared == 251  # frames 162734..162984 were printed


@pytest.mark.parametrize(
    ("name", "version", "frame", "body", "pos", "timestamp"),
    [
        ("frame-motive-1.5.0-001.bin", Version(2, 5), 92881, 1, (-0.2632, 0.0391, 1.1235), None),
        (
            "frame-motive-1.7.2-001.bin",
            Version(2, 7),
            411213,
            1,
            (0.0060, 0.0958, -1.4076),
            3426.775,
        ),
        (
            "frame-motive-1.9.0-001.bin",
            Version(2, 9),
            11823217,
            2,
            (0.2453, 0.0170, 0.2202),
            98526.808,
        ),
    ],
)
def test_natnet_2x_frames(
    name: str,
    version: Version,
    frame: int,
    body: int,
    pos: tuple[float, float, float],
    timestamp: float | None,
) -> None:
    f = codec.decode(fixture(NORD / name), version)
    assert isinstance(f, codec.Frame)
    assert f.frame_number == frame
    (rb,) = f.rigid_bodies
    assert rb.id == body
    np.testing.assert_allclose(rb.position_m, pos, atol=5e-5)
    names = [n for n, _ in f.marker_sets]
    assert "all" in names
    assert (f.n_other_markers, f.n_labeled_markers) == ((0, 3) if body == 2 else (2, 3))
    # the tracking flag and the timestamp are 2.6's and 2.7's
    assert rb.tracking_valid is (None if version < Version(2, 6) else True)
    if timestamp is None:
        assert f.timestamp_s is None
    else:
        assert f.timestamp_s == pytest.approx(timestamp, abs=5e-4)


@pytest.mark.parametrize("release", ["1.5.0", "1.7.2", "1.9.0"])
def test_natnet_2x_ping_reply(release: str) -> None:
    msg = codec.decode(fixture(NORD / f"frame-motive-{release}-000.bin"))
    assert isinstance(msg, codec.ServerInfo) and msg.clock_hz is None
    want = {"1.5.0": Version(2, 5), "1.7.2": Version(2, 7), "1.9.0": Version(2, 9)}[release]
    assert msg.natnet_version == want


# --- layouts of every version ------------------------------------------------------------------

VERSIONS = [
    Version(2, 5),
    Version(2, 6),
    Version(2, 7),
    Version(2, 9),
    Version(2, 11),
    Version(3, 0),
    Version(3, 1),
    Version(4, 0),
    Version(4, 1),
]


@pytest.mark.parametrize("v", VERSIONS, ids=str)
def test_frames_round_trip_in_every_version(v: Version) -> None:
    bodies = (
        codec.RigidBody(4, (0.5, 1.25, -2.0), (0.0, 0.6, 0.0, 0.8), 0.001, True),
        codec.RigidBody(9, (3.0, 0.5, 1.0), (0.0, 0.0, 0.0, 1.0), 0.002, False),
    )
    frame = codec.Frame(
        77,
        bodies,
        timestamp_s=12.5,
        mid_exposure=100,
        data_received=150,
        transmit=200,
        params=2,
        precision_timestamp=(5, 6),
    )
    got = codec.decode(codec.encode_frame(frame, v), v)
    assert isinstance(got, codec.Frame)
    assert got.frame_number == 77
    assert [b.id for b in got.rigid_bodies] == [4, 9]
    np.testing.assert_allclose(got.rigid_bodies[0].position_m, (0.5, 1.25, -2.0))
    np.testing.assert_allclose(got.rigid_bodies[0].quaternion_xyzw, (0.0, 0.6, 0.0, 0.8), atol=1e-7)
    has_flags = v >= Version(2, 6)
    assert [b.tracking_valid for b in got.rigid_bodies] == (
        [True, False] if has_flags else [None, None]
    )
    assert got.timestamp_s == (None if v < Version(2, 6) else pytest.approx(12.5))
    assert (got.transmit is not None) is (v.major >= 3)
    assert (got.precision_timestamp == (5, 6)) is (v >= Version(4, 1))
    assert got.models_changed is (True if has_flags else None)
    desc = [codec.RigidBodyDescription("Drone", 4, -1, (0.0, 0.0, 0.0), ((0.1, 0.0, 0.0),))]
    m = codec.decode(codec.encode_modeldef(desc, v), v)
    assert isinstance(m, codec.ModelDef) and m.body_id("Drone") == 4


def test_natnet_4_1_section_sizes_are_checked() -> None:
    """4.1's per-section byte counts must match what the items took: a wrong one is a bad
    packet, not a misread pose."""
    v = Version(4, 1)
    frame = codec.Frame(1, (codec.RigidBody(1, (1.0, 2.0, 3.0), (0, 0, 0, 1.0), 0.0, True),))
    packet = bytearray(codec.encode_frame(frame, v))
    # frame number, marker sets (count, size), other markers (count, size), bodies (count, size)
    size_at = 4 + 4 + 8 + 8 + 4
    assert struct.unpack_from("<i", packet, size_at)[0] == 38
    struct.pack_into("<i", packet, size_at, 40)
    with pytest.raises(NatNetDecodeError) as e:
        codec.decode(bytes(packet), v)
    assert e.value.reason == "count"


def test_natnet_4_1_modeldef_steps_over_what_it_does_not_read() -> None:
    """A 4.1 model definition with a camera (a kind we do not decode) before the rigid
    body: the byte count lets the body be found."""
    v = Version(4, 1)
    camera = b"Cam\0" + struct.pack("<3f4f", 0, 0, 0, 0, 0, 0, 1)
    body = b"Drone\0" + struct.pack("<ii3fi", 3, -1, 0, 0, 0, 0)
    payload = struct.pack("<i", 2)
    payload += struct.pack("<ii", 5, len(camera)) + camera
    payload += struct.pack("<ii", 1, len(body)) + body
    m = codec.decode(struct.pack("<HH", 5, len(payload)) + payload, v)
    assert isinstance(m, codec.ModelDef)
    assert m.body_id("Drone") == 3 and m.skipped == ("camera",)


# --- bad packets -------------------------------------------------------------------------------


def test_every_truncation_of_a_frame_is_a_counted_error() -> None:
    frame = codec.Frame(5, (codec.RigidBody(1, (1.0, 2.0, 3.0), (0, 0, 0, 1.0), 0.0, True),))
    for v in VERSIONS:
        packet = codec.encode_frame(frame, v)
        for n in range(len(packet)):
            cut = packet[:n]
            with pytest.raises(NatNetDecodeError):
                codec.decode(cut, v)
            # the header patched to the cut length: the layout itself runs short
            if n >= 4:
                patched = struct.pack("<HH", 7, n - 4) + cut[4:]
                with pytest.raises(NatNetDecodeError) as e:
                    codec.decode(patched, v)
                assert e.value.reason in ("truncated", "count", "string", "trailing")


@given(st.binary(max_size=400), st.sampled_from(VERSIONS))
def test_random_bytes_never_raise_anything_but_a_decode_error(data: bytes, v: Version) -> None:
    for packet in (
        data,
        struct.pack("<HH", 7, len(data)) + data,
        struct.pack("<HH", 5, len(data)) + data,
    ):
        try:
            codec.decode(packet, v)
        except NatNetDecodeError:
            pass


def test_the_session_counts_and_drops_by_reason() -> None:
    s = NatNetSession(parse_uri("natnet://127.0.0.1?body=4&version=3.0"))
    good = codec.Frame(10, (codec.RigidBody(4, (1.0, 2.0, 3.0), (0, 0, 0, 1.0), 0.0, True),))
    assert s.on_packet(codec.encode_frame(good, V3), 1.0) is not None
    assert s.on_packet(codec.encode_frame(good, V3), 1.01) is None  # the same frame again
    lost = codec.Frame(11, (codec.RigidBody(4, (1.0, 2.0, 3.0), (0, 0, 0, 1.0), 0.0, False),))
    assert s.on_packet(codec.encode_frame(lost, V3), 1.02) is None
    other = codec.Frame(12, (codec.RigidBody(5, (1.0, 2.0, 3.0), (0, 0, 0, 1.0), 0.0, True),))
    assert s.on_packet(codec.encode_frame(other, V3), 1.03) is None
    nan = codec.Frame(13, (codec.RigidBody(4, (math.nan, 2.0, 3.0), (0, 0, 0, 1.0), 0, True),))
    assert s.on_packet(codec.encode_frame(nan, V3), 1.04) is None
    assert s.on_packet(b"\x07\x00\x10\x00abc", 1.05) is None  # header says 16, has 3
    assert s.on_packet(b"\x07\x00", 1.06) is None
    assert s.on_packet(b"\xff\x00\x00\x00", 1.07) is None
    assert {k: v for k, v in s.counts.items() if k != "packets"} == {
        "old_frame": 1,
        "not_tracked": 1,
        "body_absent": 1,
        "nonfinite": 1,
        "bad_length": 1,
        "bad_truncated": 1,
        "bad_message": 1,
    }
    assert s.counts["packets"] == 8


def test_frames_before_the_servers_version_are_counted_not_guessed() -> None:
    s = NatNetSession(parse_uri("natnet://127.0.0.1"))
    frame = codec.Frame(1, (codec.RigidBody(1, (1.0, 2.0, 3.0), (0, 0, 0, 1.0), 0.0, True),))
    assert s.on_packet(codec.encode_frame(frame, V3), 0.0) is None
    assert s.counts["before_server_info"] == 1
    (connect,) = s.due(0.0)
    assert codec.decode(connect) == codec.Connect("groundstation", Version(1, 0), V3)
    assert s.due(0.5) == []  # not again before a second
    assert len(s.due(1.0)) == 1
    info = codec.ServerInfo("Motive", Version(2, 1), V3, 1000, 1511, True, "239.255.42.99")
    s.on_packet(codec.encode_server_info(info), 1.1)
    assert s.version == V3 and s.multicast_group == "239.255.42.99"
    assert codec.decode(s.due(1.2)[0]) == codec.Request("FrameRate")
    assert s.on_packet(codec.encode_frame(frame, V3), 1.3) is not None


def test_a_body_named_is_found_in_the_models_and_several_bodies_need_a_name() -> None:
    s = NatNetSession(parse_uri("natnet://127.0.0.1?body=Drone&version=3.0"))
    out = s.due(0.0)
    assert codec.encode_simple(MessageId.REQUEST_MODELDEF) in out
    two = codec.Frame(
        1,
        (
            codec.RigidBody(1, (1.0, 2.0, 3.0), (0, 0, 0, 1.0), 0.0, True),
            codec.RigidBody(6, (4.0, 5.0, 6.0), (0, 0, 0, 1.0), 0.0, True),
        ),
    )
    assert s.on_packet(codec.encode_frame(two, V3), 0.1) is None
    assert s.counts["awaiting_models"] == 1
    desc = [
        codec.RigidBodyDescription("Wand", 1, -1, (0, 0, 0)),
        codec.RigidBodyDescription("Drone", 6, -1, (0, 0, 0)),
    ]
    s.on_packet(codec.encode_modeldef(desc, V3), 0.2)
    two = codec.Frame(2, two.rigid_bodies)
    sample = s.on_packet(codec.encode_frame(two, V3), 0.3)
    assert sample is not None
    np.testing.assert_allclose(sample.position_m, (4.0, -6.0, 5.0))  # Y up to ENU
    anon = NatNetSession(parse_uri("natnet://127.0.0.1?version=3.0"))
    assert anon.on_packet(codec.encode_frame(two, V3), 0.0) is None
    assert anon.counts["ambiguous_body"] == 1


def test_latency_comes_from_the_frames_stamps() -> None:
    s = NatNetSession(parse_uri("natnet://127.0.0.1?body=2"))
    s.on_packet(fixture(MJE / "serverinfo_packet_v3.bin"), 0.0)
    sample = s.on_packet(fixture(MJE / "mocapframe_packet_v3.bin"), 100.0)
    assert sample is not None
    assert sample.latency_s == pytest.approx(5.50e-3, abs=5e-6)
    assert sample.capture_t_s == pytest.approx(100.0 - 5.50e-3, abs=5e-6)
    # the captured pose, Y up, in ENU
    np.testing.assert_allclose(sample.position_m, (0.1744466, 0.7343040, 1.4471314), atol=1e-6)


# --- frames ------------------------------------------------------------------------------------


def test_motive_y_up_to_enu_is_a_rotation_of_poses() -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        p = rng.normal(size=3)
        q = Rotation.random(random_state=rng).as_quat()
        v_body = rng.normal(size=3)
        pe, qe = codec.motive_to_enu(p, q, "y")
        c = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=float)
        np.testing.assert_allclose(pe, c @ p, atol=1e-12)
        # the body's vector seen in the world: the same physical vector in both frames
        np.testing.assert_allclose(
            Rotation.from_quat(qe).apply(c @ v_body),
            c @ Rotation.from_quat(q).apply(v_body),
            atol=1e-9,
        )
        p2, q2 = enu_to_motive(pe, qe)
        np.testing.assert_allclose(p2, p, atol=1e-12)
        np.testing.assert_allclose(q2, q, atol=1e-12)
    # a turn about Motive's up axis is a yaw in ENU
    a = 0.7
    _, qe = codec.motive_to_enu((0, 0, 0), (0, math.sin(a / 2), 0, math.cos(a / 2)))
    np.testing.assert_allclose(qe, (0, 0, math.sin(a / 2), math.cos(a / 2)), atol=1e-12)
    pz, _ = codec.motive_to_enu((1, 2, 3), (0, 0, 0, 1), "z")
    np.testing.assert_allclose(pz, (1, 2, 3))


def test_uri_errors_name_what_is_wrong() -> None:
    with pytest.raises(UriError, match="no server"):
        parse_uri("natnet://?body=1")
    with pytest.raises(UriError, match="unknown parameter 'bdy'"):
        parse_uri("natnet://10.0.0.1?bdy=1")
    with pytest.raises(UriError, match="not a multicast group"):
        parse_uri("natnet://10.0.0.1?multicast=10.0.0.2")
    with pytest.raises(UriError, match=r"2\.5 to 4\.1"):
        parse_uri("natnet://10.0.0.1?version=5.0")
    with pytest.raises(UriError, match="up must be one of y, z"):
        parse_uri("natnet://10.0.0.1?up=x")
    with pytest.raises(UriError, match="known schemes are"):
        pose_source("mocap://10.0.0.1")
    a = parse_uri("natnet://10.0.0.1?body=Drone&multicast=off&command_port=1600&up=z")
    assert (a.body, a.unicast, a.command_port, a.up) == ("Drone", True, 1600, "z")
    assert parse_uri("natnet://10.0.0.1?body=12").body == 12


# --- loopback ----------------------------------------------------------------------------------


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _can_join_multicast_on_loopback() -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.setsockopt(
                socket.IPPROTO_IP,
                socket.IP_ADD_MEMBERSHIP,
                struct.pack(
                    "=4s4s", socket.inet_aton("239.255.42.99"), socket.inet_aton("127.0.0.1")
                ),
            )
        except OSError:
            return False
    return True


async def _serve(core: NatNetServerCore) -> tuple[NatNetServer, int]:
    server = NatNetServer(core, "127.0.0.1", 0)
    return server, await server.start()


@pytest.mark.asyncio
@pytest.mark.parametrize("version", ["2.5", "3.0", "4.1"])
async def test_client_and_server_unicast(version: str) -> None:
    v = Version.parse(version)
    core = NatNetServerCore(
        {3: "Drone"}, circle_poses(3, (1.0, 2.0, 1.5)), version=v, multicast=None, latency_s=0.004
    )
    server, port = await _serve(core)
    try:
        async with NatNetPoseSource(
            f"natnet://127.0.0.1?command_port={port}&body=Drone&multicast=off"
        ) as src:
            samples = [await src.next_pose(5.0) for _ in range(5)]
            status = src.status()
    finally:
        await server.close()
    for s in samples:
        assert s.source == "natnet"
        assert abs(math.hypot(s.position_m[0] - 1.0, s.position_m[1] - 2.0) - 1.0) < 1e-5
        assert s.position_m[2] == pytest.approx(1.5, abs=1e-6)
        if v.major >= 3:
            assert s.latency_s == pytest.approx(0.004, abs=1e-6)
        else:
            assert s.latency_s is None and s.capture_t_s == s.t_s
    seqs = [s.seq for s in samples]
    assert seqs == sorted(seqs) and len(set(seqs)) == 5
    assert status["models"] == {"Drone": 3} and status["version"] == str(v)
    assert status["frame_rate_hz"] == 120.0
    assert status["transport"] == "unicast"


@pytest.mark.asyncio
async def test_a_rehearsal_decodes_the_newest_frame_and_keeps_nothing() -> None:
    """PoseSource.rehearse (before a `fly --tick pose` tick): the newest frame's datagram
    through a session of its own; the source's pose, counts and frame order are untouched
    and no listener hears of it."""
    core = NatNetServerCore(
        {3: "Drone"}, circle_poses(3, (1.0, 2.0, 1.5)), version=Version(4, 1), multicast=None
    )
    server, port = await _serve(core)
    heard: list[object] = []
    try:
        async with NatNetPoseSource(
            f"natnet://127.0.0.1?command_port={port}&body=Drone&multicast=off"
        ) as src:
            src.rehearse()  # before any frame: nothing to decode
            assert src._rehearsal.counts["packets"] == 0
            await src.next_pose(5.0)
            src.listeners.append(heard.append)
            for _ in range(3):
                # (no await between: no datagram is taken in meanwhile)
                latest, counts, last = src.latest, dict(src.counts), src.session.last_frame
                n_heard = len(heard)
                src.rehearse()
                assert src.latest is latest and dict(src.counts) == counts
                assert len(heard) == n_heard
                assert src.session.last_frame == last
                await src.next_pose(5.0)
    finally:
        await server.close()
    assert src._rehearsal.counts["packets"] == 3  # it decoded, each time
    assert src._rehearsal.last_frame is not None  # a frame with the body: a pose made
    assert len(heard) >= 3  # the real poses


@pytest.mark.asyncio
async def test_client_and_server_multicast() -> None:
    if not _can_join_multicast_on_loopback():
        pytest.skip("this kernel does not join multicast groups on the loopback interface")
    port = _free_port()
    core = NatNetServerCore(
        {1: "Quad"}, circle_poses(1, (0.0, 0.0, 1.0)), data_port=port, version=Version(4, 1)
    )
    server, cmd = await _serve(core)
    try:
        async with pose_source(f"natnet://127.0.0.1?command_port={cmd}") as src:
            samples = [await src.next_pose(5.0) for _ in range(3)]
            status = src.status()
    finally:
        await server.close()
    assert server.clients == {}  # a multicast server sends no unicast copies
    assert status["transport"] == f"multicast 239.255.42.99:{port}"
    assert all(s.latency_s is not None for s in samples)
    assert len({s.seq for s in samples}) == 3


@pytest.mark.asyncio
async def test_a_body_that_loses_tracking_gives_no_pose() -> None:
    def poses(t: float) -> list[BodyPose]:
        return [BodyPose(2, np.array([1.0, 1.0, 1.0]), np.array([0, 0, 0, 1.0]), tracked=False)]

    core = NatNetServerCore({2: "Quad"}, poses, multicast=None, rate_hz=200)
    server, port = await _serve(core)
    try:
        async with NatNetPoseSource(
            f"natnet://127.0.0.1?command_port={port}&body=2&multicast=off"
        ) as src:
            with pytest.raises(LinkLost, match="not_tracked"):
                await src.next_pose(0.5)
            assert src.latest is None and src.counts["not_tracked"] > 10
    finally:
        await server.close()


@pytest.mark.asyncio
async def test_the_captured_session_replayed_through_the_server() -> None:
    """The 518 real frames, served by the emulator, read by the client: the captured body's
    pose in ENU, frame after frame."""
    frames = read_lenprefixed(fixture(PCAP / "all_518_frames_v3.lenprefixed.bin"))
    core = NatNetServerCore(
        {2: "RaceQuad"}, replay=frames, multicast=None, rate_hz=500, clock_hz=3312787
    )
    server, port = await _serve(core)
    try:
        async with NatNetPoseSource(
            f"natnet://127.0.0.1?command_port={port}&body=RaceQuad&multicast=off"
        ) as src:
            samples = [await src.next_pose(5.0) for _ in range(20)]
    finally:
        await server.close()
    for s in samples:
        assert 162734 <= (s.seq or 0) <= 163251
        np.testing.assert_allclose(s.position_m, (0.1744, 0.7343, 1.4471), atol=2e-4)
        # the server says the capture's clock (Motive's 3312787 Hz): the stamps' 4-7 ms
        assert s.latency_s is not None and 0.004 < s.latency_s < 0.007
