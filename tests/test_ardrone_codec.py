"""AR.Drone AT-command encoding and navdata decoding: SDK-derived vectors, real captures from
`../shared/fixtures/` (read when present), and property tests."""

from __future__ import annotations

import hashlib
import json
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.ardrone import codec
from drivers.ardrone.codec import AtError, NavdataError, State
from tests.conftest import SHARED

NAVDATA = SHARED / "fixtures" / "ardrone-navdata"


# -- AT commands: wire text from the SDK's format strings (at_msgs.h) ------------------------
def test_float_arguments_are_the_bits_of_an_ieee_single() -> None:
    # the value every independent implementation asserts, and the ones the SDK doc lists
    assert codec.float_bits(-0.8) == -1085485875
    assert codec.float_bits(0.8) == 1061997773
    assert codec.float_bits(1.0) == 1065353216
    assert codec.float_bits(-1.0) == -1082130432
    assert codec.float_bits(0.5) == 1056964608
    assert codec.float_bits(0.0) == 0
    assert codec.float_bits(-0.0) == 0  # never -2147483648
    assert codec.bits_float(-1085485875) == pytest.approx(-0.8)
    with pytest.raises(AtError, match="not finite"):
        codec.float_bits(float("nan"))


def test_ref_takeoff_land_and_emergency() -> None:
    assert codec.at_ref(26, takeoff=True) == b"AT*REF=26,290718208\r"
    assert codec.at_ref(4) == b"AT*REF=4,290717696\r"
    assert codec.at_ref(7, emergency=True) == b"AT*REF=7,290717952\r"


def test_pcmd_with_negative_floats_and_hover() -> None:
    assert codec.at_pcmd(5, 0.0, -1.0, 0.0, 0.0) == b"AT*PCMD=5,1,0,-1082130432,0,0\r"
    assert codec.at_pcmd(6, -1.0, 0.0, 0.0, 0.0) == b"AT*PCMD=6,1,-1082130432,0,0,0\r"
    assert codec.at_pcmd(7, 0.0, 0.0, 0.0, 1.0) == b"AT*PCMD=7,1,0,0,0,1065353216\r"
    assert codec.at_pcmd(8, 0.0, 0.0, 0.5, 0.0) == b"AT*PCMD=8,1,0,0,1056964608,0\r"
    assert codec.at_pcmd(10, 0.0, 0.8, 0.0, 0.0) == b"AT*PCMD=10,1,0,1061997773,0,0\r"
    assert codec.at_pcmd(3, -0.8, -0.8, -0.8, -0.8) == (
        b"AT*PCMD=3,1,-1085485875,-1085485875,-1085485875,-1085485875\r"
    )
    assert codec.at_hover(9) == b"AT*PCMD=9,0,0,0,0,0\r"
    with pytest.raises(AtError, match="pitch"):
        codec.at_pcmd(1, 0.0, 1.5, 0.0, 0.0)


def test_config_ids_comwdg_ctrl_ftrim() -> None:
    assert codec.at_config(1, "general:navdata_demo", "TRUE") == (
        b'AT*CONFIG=1,"general:navdata_demo","TRUE"\r'
    )
    assert codec.at_config_ids(2, "ad1efdac", "992f7f4f", "510acf97") == (
        b'AT*CONFIG_IDS=2,"ad1efdac","992f7f4f","510acf97"\r'
    )
    assert codec.at_comwdg(100) == b"AT*COMWDG=100\r"
    assert codec.at_ctrl(3, 5, 0) == b"AT*CTRL=3,5,0\r"
    assert codec.at_ftrim(12) == b"AT*FTRIM=12\r"
    with pytest.raises(AtError, match="quotes"):
        codec.at_config(1, 'bad"key', "x")
    with pytest.raises(AtError, match="sequence"):
        codec.at_ref(0)


def test_datagrams_hold_at_most_1024_bytes_in_order() -> None:
    cmds = [codec.at_pcmd(i, -0.8, -0.8, -0.8, -0.8) for i in range(1, 60)]
    grams = codec.pack_datagrams(cmds)
    assert len(grams) > 1
    assert all(len(g) <= 1024 for g in grams)
    assert b"".join(grams) == b"".join(cmds)


def test_parse_at_reads_what_the_encoder_writes() -> None:
    data = (
        codec.at_ref(3, takeoff=True)
        + codec.at_config(4, "control:flight_anim", "0,1000")
        + codec.at_pcmd(5, -0.8, 0.0, 0.5, 0.0)
    )
    cmds, errors = codec.parse_at(data)
    assert errors == []
    assert [(c.name, c.seq) for c in cmds] == [("REF", 3), ("CONFIG", 4), ("PCMD", 5)]
    assert cmds[0].args == ("290718208",)
    assert cmds[1].args == ("control:flight_anim", "0,1000")  # the comma inside quotes stays
    assert codec.bits_float(int(cmds[2].args[1])) == pytest.approx(-0.8)
    cmds, errors = codec.parse_at(b"AT*REF=1,290717696\nAT*COMWDG=2\r")
    assert cmds == [] and len(errors) == 1 and "LF" in errors[0]
    cmds, errors = codec.parse_at(b"AT*COMWDG=x\rAT*COMWDG=3\rAT*REF=4")
    assert [c.seq for c in cmds] == [3] and len(errors) == 2


# -- navdata: real captures -------------------------------------------------------------------
def _fixtures() -> dict[str, dict[str, object]]:
    if not NAVDATA.is_dir():
        pytest.skip(f"navdata fixtures not present ({NAVDATA} is absent: no ../shared/)")
    return dict(json.loads((NAVDATA / "decoded.json").read_text()))


def test_real_captures_decode_to_the_values_other_implementations_assert() -> None:
    expected = _fixtures()
    good = {k: v for k, v in expected.items() if v["checksum"]["valid"]}  # type: ignore[index]
    assert len(good) == 5
    for name, exp in good.items():
        data = (NAVDATA / name).read_bytes()
        assert hashlib.sha256(data).hexdigest() == exp["sha256"]
        nav = codec.decode_navdata(data)
        assert int(nav.state) == int(str(exp["state"]), 16), name
        bits = [b for b in range(32) if int(nav.state) >> b & 1]
        assert bits == exp["state_bits_set"], name
        assert nav.sequence == exp["seq"] and nav.vision_flag == exp["vision"], name
        opts = [{"tag": o.tag, "size": len(o.payload) + 4, "offset": o.offset} for o in nav.options]
        assert opts == exp["options"][:-1], name  # type: ignore[index]
        assert nav.checksum == exp["checksum"]["field"], name  # type: ignore[index]
        demo = exp.get("demo")
        if demo is None:
            assert nav.demo is None
            continue
        assert isinstance(demo, dict) and nav.demo is not None
        assert nav.demo.ctrl_state == int(demo["ctrl_state_raw"], 16)
        assert codec.CtrlState(nav.demo.major).name == demo["major"]
        assert nav.demo.minor == demo["minor"]
        assert nav.demo.battery_pct == demo["bat"]
        assert nav.demo.theta_mdeg == demo["theta_mdeg"]
        assert nav.demo.phi_mdeg == demo["phi_mdeg"]
        assert nav.demo.psi_mdeg == demo["psi_mdeg"]
        assert nav.demo.altitude_mm == demo["alt_mm"]
        assert nav.demo.vx_mm_s == pytest.approx(demo["vx"], rel=1e-7)
        assert nav.demo.vy_mm_s == pytest.approx(demo["vy"], rel=1e-7)
        assert nav.demo.vz_mm_s == demo["vz"]


def test_named_values_of_the_node_fixture_and_the_in_flight_packet() -> None:
    _fixtures()
    node = codec.decode_navdata((NAVDATA / "node-ar-drone_navdata_HEAD_2120B.bin").read_bytes())
    assert node.checksum == 46179
    assert node.state & State.COM_WATCHDOG and node.state & State.COMMAND_ACK
    assert not node.state & State.FLYING and not node.state & State.NAVDATA_DEMO
    t = node.option(codec.TIME_TAG)
    assert t is not None
    (raw,) = struct.unpack("<I", t.payload)
    assert (raw >> 21) * 1000 + (raw & 0x1FFFFF) / 1000 == pytest.approx(362979.125)
    flight = codec.decode_navdata(
        (NAVDATA / "uav-pilot_inflight_demo_seq6069_500B.bin").read_bytes()
    )
    assert flight.state & State.FLYING and flight.state & State.NAVDATA_DEMO
    assert flight.demo is not None
    assert (flight.demo.theta_mdeg, flight.demo.phi_mdeg, flight.demo.psi_mdeg) == (
        -92.0,
        -440.0,
        14668.0,
    )
    boot = codec.decode_navdata(
        (NAVDATA / "parrot-forum-4546_bootstrap_fw1.7.11_24B.bin").read_bytes()
    )
    assert boot.state & State.NAVDATA_BOOTSTRAP and boot.options == () and boot.checksum == 678


def test_doctored_and_damaged_packets_are_rejected_for_their_checksum() -> None:
    expected = _fixtures()
    bad = [k for k, v in expected.items() if not v["checksum"]["valid"]]  # type: ignore[index]
    assert len(bad) == 3
    for name in bad:
        with pytest.raises(NavdataError, match="bad checksum"):
            codec.decode_navdata((NAVDATA / name).read_bytes())
    data = bytearray((NAVDATA / "node-ar-drone_navdata_2012_original_1916B.bin").read_bytes())
    flipped = bytearray(data)
    flipped[20] ^= 0x01  # go-ardrone's test: expected 36359, got 36358
    with pytest.raises(NavdataError, match="says 36358, bytes sum to 36359"):
        codec.decode_navdata(bytes(flipped))
    bumped = bytearray(data)
    bumped[23] = (bumped[23] + 1) & 0xFF  # node-ar-drone's test
    with pytest.raises(NavdataError):
        codec.decode_navdata(bytes(bumped))
    with pytest.raises(NavdataError, match="no checksum option"):
        codec.decode_navdata(bytes(data[:-8]))


# -- navdata: the project's own packets ---------------------------------------------------------
def test_encoded_navdata_round_trips() -> None:
    demo = codec.Demo(0x30000, 76, -92.0, -440.0, 14668.0, 534, 268.5, -195.25, 0.0)
    packet = codec.encode_navdata(
        int(State.FLYING | State.NAVDATA_DEMO),
        6069,
        1,
        demo,
        ((codec.TIME_TAG, codec.time_option(12.5)),),
    )
    nav = codec.decode_navdata(packet)
    assert nav.demo == demo
    assert [o.tag for o in nav.options] == [0, 1]
    assert len(nav.options[0].payload) + 4 == codec.DEMO_SIZE
    assert nav.sequence == 6069 and nav.vision_flag == 1
    assert nav.checksum == sum(packet[:-8])


def test_size_rules_are_enforced() -> None:
    head = struct.pack("<IIII", codec.NAVDATA_HEADER, 0, 1, 0)
    zero = head + struct.pack("<HH", 5, 0)
    with pytest.raises(NavdataError, match="size 0"):
        codec.decode_navdata(zero + struct.pack("<HHI", 0xFFFF, 8, sum(zero)))
    short_demo = head + struct.pack("<HH", 0, 8) + bytes(4)
    with pytest.raises(NavdataError, match="demo option of size 8"):
        codec.decode_navdata(short_demo + struct.pack("<HHI", 0xFFFF, 8, sum(short_demo)))
    with pytest.raises(NavdataError, match="bad header"):
        codec.decode_navdata(b"\x00" * 24)
    with pytest.raises(NavdataError, match="shorter"):
        codec.decode_navdata(b"\x88\x77\x66\x55")


@given(st.binary(max_size=600))
def test_any_bytes_decode_or_are_rejected_with_a_reason(data: bytes) -> None:
    try:
        codec.decode_navdata(data)
    except NavdataError as exc:
        assert str(exc)


@given(
    st.lists(st.tuples(st.integers(0, 2383), st.integers(0, 255)), max_size=8), st.integers(0, 2384)
)
def test_damaged_real_packets_decode_or_are_rejected(
    edits: list[tuple[int, int]], cut: int
) -> None:
    path = NAVDATA / "node-ar-drone_navdata_2013_gps247_2384B.bin"
    if not path.exists():
        demo = codec.Demo(0x20000, 50, 1.0, 2.0, 3.0, 0, 0.0, 0.0, 0.0)
        base = bytearray(codec.encode_navdata(0, 1, 0, demo, ((27, bytes(476)),)))
    else:
        base = bytearray(path.read_bytes())
    for i, b in edits:
        base[i % len(base)] = b
    try:
        codec.decode_navdata(bytes(base[:cut]))
    except NavdataError as exc:
        assert str(exc)


@given(st.binary(max_size=300))
def test_any_bytes_on_the_at_port_parse_or_are_reported(data: bytes) -> None:
    cmds, errors = codec.parse_at(data)
    assert all(isinstance(c.seq, int) for c in cmds)
    assert all(isinstance(e, str) and e for e in errors)
