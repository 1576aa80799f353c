"""The AR.Drone session and emulator cores, driven by hand with explicit `now` (no sockets)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from avoidance import ArDroneModel, ArDroneParams
from drivers.ardrone import codec
from drivers.ardrone.codec import CtrlState, Demo, State
from drivers.ardrone.driver import parse_uri
from drivers.ardrone.emulator import ArDroneEmulatorCore, EmulatorConfig
from drivers.ardrone.session import (
    ArDroneSession,
    SessionConfig,
    pcmd_values,
    telemetry_from_navdata,
)
from drivers.errors import DriverError, UriError
from drivers.sim import SimVehicle
from drivers.types import FlightState

NONE = State(0)


def _nav(state: State = NONE, seq: int = 1, demo: Demo | None = None) -> bytes:
    return codec.encode_navdata(int(state), seq, 0, demo)


def _commands(grams: list[bytes]) -> list[codec.AtCommand]:
    cmds, errors = codec.parse_at(b"".join(grams))
    assert errors == []
    return cmds


def test_one_sequence_for_all_commands_and_the_latest_resent_at_30_hz() -> None:
    s = ArDroneSession(SessionConfig(), now=0.0)
    s.set_input(np.array([0.0, 0.0, 0.35]))
    seqs, pcmds = [], []
    for k in range(1000):  # 1 s polled every millisecond
        for c in _commands(s.at_datagrams(k * 1e-3)):
            seqs.append(c.seq)
            if c.name == "PCMD":
                pcmds.append(c.args)
    assert seqs == list(range(1, len(seqs) + 1))
    assert 30 <= len(pcmds) <= 35
    # pitch 0.35 rad nose down is the full forward stick: PCMD pitch -1
    assert all(p == ("1", "0", str(codec.float_bits(-1.0)), "0", "0") for p in pcmds)
    s.hover()
    assert _commands(s.at_datagrams(2.0))[-1].args == ("0", "0", "0", "0", "0")


def test_model_input_maps_to_pcmd_through_the_configured_limits() -> None:
    cfg = SessionConfig(euler_angle_max_rad=0.35, vz_max_m_s=0.7, yaw_rate_max_rad_s=1.0)
    roll, pitch, gaz, yaw = pcmd_values(np.array([0.35, 0.175, -0.35]), 0.5, cfg)
    assert (roll, pitch, gaz, yaw) == pytest.approx((0.5, 1.0, 0.5, -0.5))
    assert pcmd_values(np.array([5.0, -3.0, 3.0]), -9.0, cfg) == (-1.0, -1.0, 1.0, 1.0)
    with pytest.raises(DriverError, match="finite"):
        ArDroneSession(cfg).set_input(np.array([math.nan, 0, 0]))


def test_watchdog_bit_brings_comwdg_until_it_clears() -> None:
    s = ArDroneSession(SessionConfig(), now=0.0)
    s.receive_navdata(_nav(State.COM_WATCHDOG), 0.01)
    assert "COMWDG" in [c.name for c in _commands(s.at_datagrams(0.02))]
    assert s.stats.watchdog_trips == 1
    s.receive_navdata(_nav(State(0), 2), 0.04)
    assert "COMWDG" not in [c.name for c in _commands(s.at_datagrams(0.06))]


def test_config_handshake_keeps_one_config_outstanding() -> None:
    s = ArDroneSession(SessionConfig(), now=0.0)
    assert [c.name for c in _commands(s.at_datagrams(0.0))] == ["REF", "PCMD"]  # no link yet
    s.receive_navdata(_nav(State.NAVDATA_BOOTSTRAP), 0.01)
    first = _commands(s.at_datagrams(0.03))
    assert [c.name for c in first[:2]] == ["CONFIG_IDS", "CONFIG"]
    assert first[1].args == ("general:navdata_demo", "TRUE")
    assert first[0].seq + 1 == first[1].seq
    # no acknowledgement yet: nothing new goes out
    s.receive_navdata(_nav(State(0), 2), 0.04)
    assert "CONFIG" not in [c.name for c in _commands(s.at_datagrams(0.06))]
    # ack: CTRL 5,0 until the bit clears
    for k, t in enumerate((0.07, 0.10)):
        s.receive_navdata(_nav(State.COMMAND_ACK, 3 + k), t)
        names = [(c.name, c.args) for c in _commands(s.at_datagrams(t + 0.02))]
        assert ("CTRL", ("5", "0")) in names and "CONFIG" not in [n for n, _ in names]
    s.receive_navdata(_nav(State(0), 5), 0.13)
    nxt = _commands(s.at_datagrams(0.15))
    assert nxt[1].name == "CONFIG" and nxt[1].args[0] == "control:euler_angle_max"
    assert float(nxt[1].args[1]) == pytest.approx(0.35)
    assert s.stats.configs_acked == 1
    # an unanswered CONFIG is resent after the timeout, then given up
    t = 0.15
    sent = 1
    while t < 10.0 and not s.stats.configs_failed:
        t += 0.03
        s.receive_navdata(_nav(State(0), int(t * 100)), t)
        cmds = _commands(s.at_datagrams(t))
        sent += sum(c.name == "CONFIG" and c.args[0] == "control:euler_angle_max" for c in cmds)
    assert s.stats.configs_failed == ["control:euler_angle_max"]
    assert sent == SessionConfig().config_retries


def test_navdata_wakeup_and_reconnect_after_a_second_of_silence() -> None:
    s = ArDroneSession(SessionConfig(), now=0.0)
    assert s.navdata_datagrams(0.0) == [codec.NAVDATA_WAKEUP]
    assert s.navdata_datagrams(0.5) == []
    s.handle_timer(1.0)
    assert s.navdata_datagrams(1.0) == [codec.NAVDATA_WAKEUP]  # nothing came: again
    s.receive_navdata(_nav(), 1.2)
    assert s.link_up
    s.handle_timer(2.1)
    assert s.link_up and s.navdata_datagrams(2.1) == []
    s.handle_timer(2.3)
    assert not s.link_up and s.stats.link_losses == 1
    assert s.navdata_datagrams(2.3) == [codec.NAVDATA_WAKEUP]
    assert s.receive_navdata(b"garbage", 2.4) is None
    assert s.stats.navdata_dropped["packet of 7 bytes is shorter than header and checksum"] == 1
    assert not s.link_up


def test_navdata_becomes_flu_enu_telemetry() -> None:
    # 10 degrees nose down, 5 degrees right wing down, heading 90 degrees clockwise (south),
    # 1 m/s forward and 0.5 m/s to the right
    demo = Demo(0x30000, 80, -10000.0, 5000.0, 90000.0, 1234, 1000.0, 500.0, 0.0)
    t = telemetry_from_navdata(codec.decode_navdata(_nav(State.FLYING, 1, demo)), 3.0)
    assert t.flight_state == FlightState.FLYING
    assert t.yaw_rad == pytest.approx(-math.pi / 2)
    assert t.velocity_m_s is not None and t.attitude_xyzw is not None
    # forward is -y (south), right is -x (west)
    assert t.velocity_m_s == pytest.approx([-0.5, -1.0, 0.0], abs=1e-9)
    assert t.altitude_m == pytest.approx(1.234)
    assert t.position_m is None and t.battery_pct == 80
    from scipy.spatial.transform import Rotation

    yaw, pitch, roll = Rotation.from_quat(t.attitude_xyzw).as_euler("ZYX", degrees=True)
    assert (yaw, pitch, roll) == pytest.approx((-90.0, 10.0, 5.0))
    emergency = codec.decode_navdata(_nav(State.EMERGENCY | State.FLYING, 2, demo))
    assert telemetry_from_navdata(emergency, 3.1).flight_state == FlightState.EMERGENCY


# -- the emulator core --------------------------------------------------------------------------
def _emulator(**kw: float) -> ArDroneEmulatorCore:
    plant = ArDroneModel(ArDroneParams(max_tilt_rad=0.52, max_vz_m_s=2.0))
    vehicle = SimVehicle(plant, np.zeros(12), rng=np.random.default_rng(1))
    return ArDroneEmulatorCore(vehicle, EmulatorConfig(**kw), now=0.0)


def _decoded(em: ArDroneEmulatorCore, now: float) -> codec.Navdata:
    em.advance_to(now)
    return codec.decode_navdata(em.packet(now))


def test_emulator_ignores_old_sequence_numbers_and_resets_on_one() -> None:
    em = _emulator()
    em.receive_at(codec.at_ref(10, takeoff=True), 0.01)
    em.receive_at(codec.at_ref(9), 0.02)  # stale: ignored, so no landing
    assert em.stats.stale_sequence == 1 and em.ctrl == CtrlState.TAKING_OFF
    em.receive_at(codec.at_ref(1), 0.03)  # 1 resets the counter and is applied
    assert em.stats.sequence_resets == 1 and em.ctrl == CtrlState.LANDING
    em.receive_at(codec.at_ref(2, takeoff=True), 0.04)
    assert em.ctrl == CtrlState.TAKING_OFF


def test_emulator_watchdog_trips_after_two_seconds_and_comwdg_clears_it() -> None:
    em = _emulator()
    em.receive_at(codec.at_ref(1), 0.0)
    assert not _decoded(em, 1.9).state & State.COM_WATCHDOG
    assert _decoded(em, 2.1).state & State.COM_WATCHDOG
    em.receive_at(codec.at_comwdg(2), 2.2)
    assert not _decoded(em, 2.2).state & State.COM_WATCHDOG
    assert em.stats.watchdog_trips == 1


def test_emulator_config_ack_and_ctrl_clear() -> None:
    em = _emulator()
    assert _decoded(em, 0.0).state & State.NAVDATA_BOOTSTRAP
    em.receive_at(codec.at_config(1, "general:navdata_demo", "TRUE"), 0.01)
    nav = _decoded(em, 0.02)
    assert nav.state & State.COMMAND_ACK and nav.state & State.NAVDATA_DEMO
    assert not nav.state & State.NAVDATA_BOOTSTRAP and nav.demo is not None
    em.receive_at(codec.at_ctrl(2, 5, 0), 0.03)
    assert not _decoded(em, 0.04).state & State.COMMAND_ACK
    em.receive_at(codec.at_config(3, "control:euler_angle_max", "0.9"), 0.05)  # > 0.52
    assert em.stats.configs_rejected == ["control:euler_angle_max"]
    assert not _decoded(em, 0.06).state & State.COMMAND_ACK


def test_emulator_takes_off_flies_the_pcmd_and_lands() -> None:
    em = _emulator()
    em.receive_at(codec.at_config(1, "general:navdata_demo", "TRUE"), 0.0)
    seq, t = 2, 0.0
    while em.ctrl != CtrlState.HOVERING and t < 5.0:
        t += 0.03
        em.receive_at(codec.at_ref(seq, takeoff=True), t)
        seq += 1
    assert em.ctrl == CtrlState.HOVERING
    nav = _decoded(em, t)
    assert nav.state & State.FLYING and nav.demo is not None
    assert nav.demo.altitude_mm >= 800
    for _ in range(40):  # 1.2 s of full forward stick
        t += 0.03
        em.receive_at(codec.at_ref(seq, takeoff=True) + codec.at_pcmd(seq + 1, 0, -1, 0, 0), t)
        seq += 2
    nav = _decoded(em, t)
    assert nav.demo is not None and em.ctrl == CtrlState.FLYING
    assert nav.demo.vx_mm_s > 1000 and nav.demo.theta_mdeg < -10000  # nose down, forward
    assert em.vehicle.state[0] > 0.5
    while em.ctrl != CtrlState.LANDED and t < 15.0:
        t += 0.03
        em.receive_at(codec.at_ref(seq), t)
        seq += 1
    assert em.ctrl == CtrlState.LANDED and em.vehicle.on_ground


def test_emulator_emergency_toggles_on_the_rising_edge() -> None:
    em = _emulator()
    em.receive_at(codec.at_ref(1, takeoff=True), 0.0)
    em.advance_to(0.5)
    for k in range(5):  # the bit held for several REFs is one toggle
        em.receive_at(codec.at_ref(2 + k, emergency=True), 0.5 + 0.03 * k)
    assert _decoded(em, 0.7).state & State.EMERGENCY and not em.vehicle.motors_on
    assert em.stats.emergencies == 1
    em.advance_to(2.0)
    assert em.vehicle.on_ground  # it fell
    em.receive_at(codec.at_ref(10), 2.0)
    em.receive_at(codec.at_ref(11, emergency=True), 2.03)
    assert not _decoded(em, 2.1).state & State.EMERGENCY


def test_two_emergency_toggles_are_two_rising_edges() -> None:
    s = ArDroneSession(SessionConfig(emergency_refs=3), now=0.0)
    s.emergency()
    s.emergency()
    bits = []
    for k in range(12):
        for c in _commands(s.at_datagrams(k * 0.03 + 1e-9)):
            if c.name == "REF":
                bits.append(int(c.args[0]) >> 8 & 1)
    assert bits == [1, 1, 1, 0, 1, 1, 1, 0, 0, 0, 0, 0]


def test_uri_grammar() -> None:
    a = parse_uri("ardrone://192.168.1.1")
    assert (a.host, a.at_port, a.navdata_port, a.local_navdata_port, a.demo) == (
        "192.168.1.1",
        5556,
        5554,
        5554,
        True,
    )
    assert parse_uri("ardrone://10.0.0.2?demo=false&at_port=7000").at_port == 7000
    with pytest.raises(UriError, match="unknown parameter 'speed'"):
        parse_uri("ardrone://1.2.3.4?speed=3")
    with pytest.raises(UriError, match="port number"):
        parse_uri("ardrone://1.2.3.4?at_port=abc")
    with pytest.raises(UriError, match="no host"):
        parse_uri("ardrone://")


@pytest.mark.parametrize("stall_s", [0.02, 2.5])
def test_a_stalled_emulator_still_stops_its_take_off_at_the_take_off_height(
    stall_s: float,
) -> None:
    # the emulator advances on its process's clock: once (a cold compile, a loaded CI
    # machine) 2.2 s passed between two calls during a take-off, and the whole interval was
    # climbed at 0.7 m/s, 1.5 m past the take-off height toward the lab's ceiling. A real
    # AR.Drone stops at its take-off height whatever the ground station's timing
    plant = ArDroneModel(ArDroneParams(max_tilt_rad=0.52, max_vz_m_s=2.0))
    vehicle = SimVehicle(plant, np.zeros(12), rng=np.random.default_rng(3))
    core = ArDroneEmulatorCore(vehicle, EmulatorConfig(watchdog_s=10.0))
    core.receive_at(codec.at_ref(1, takeoff=True), 0.0)
    assert core.ctrl == CtrlState.TAKING_OFF
    t = 0.0
    while core.ctrl == CtrlState.TAKING_OFF and t < 1.0:  # part of the climb on time
        t += 0.02
        core.advance_to(t)
    assert core.ctrl == CtrlState.TAKING_OFF and vehicle.state[2] < 0.8
    core.advance_to(t + stall_s)  # then one call after the stall
    core.advance_to(t + stall_s + 2.0)
    assert core.ctrl == CtrlState.HOVERING
    height = EmulatorConfig().takeoff_altitude_m
    # (the climb rate decays after the switch to hover: about 15 cm on, with or without a stall)
    assert height <= vehicle.state[2] < height + 0.25, vehicle.state[2]
