"""MAVLink pure parts: frame conversions, the GCS session and the SITL vehicle core, driven
by hand with explicit `now` and real MAVLink bytes from pymavlink."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from avoidance import ArDroneModel, ArDroneParams, VelocityModel
from drivers.errors import UriError
from drivers.mavlink import codec
from drivers.mavlink.codec import MavCodec
from drivers.mavlink.driver import parse_uri
from drivers.mavlink.session import (
    CommandResult,
    MavlinkSession,
    TelemetryUpdated,
    VehicleFound,
    VehicleLost,
)
from drivers.mavlink.vehicle import SitlConfig, SitlVehicleCore
from drivers.sim import SimConfig, SimVehicle
from drivers.types import FlightState


def test_ned_frd_becomes_enu_flu() -> None:
    assert codec.ned_to_enu(np.array([1.0, 2.0, -3.0])) == pytest.approx([2.0, 1.0, 3.0])
    # facing east (NED yaw 90 deg), nose up 10 deg, right wing down 5 deg
    r = codec.attitude_enu_flu(math.radians(5), math.radians(10), math.radians(90))
    yaw, pitch, roll = r.as_euler("ZYX", degrees=True)
    assert (yaw, pitch, roll) == pytest.approx((0.0, -10.0, 5.0), abs=1e-9)
    assert codec.yaw_enu_from_ned(math.radians(90)) == pytest.approx(0.0)
    # the body's forward axis points east, its left axis north
    assert r.apply([1, 0, 0]) == pytest.approx(
        [math.cos(math.radians(10)), 0, math.sin(math.radians(10))], abs=1e-9
    )
    q = codec.rotation_enu_to_quaternion_wxyz(r)
    assert abs(np.linalg.norm(q) - 1) < 1e-12
    back = codec.quaternion_wxyz_to_rotation_enu(np.array(q))
    assert back.approx_equal(r)
    assert codec.attitude_ned_frd(r) == pytest.approx(
        (math.radians(5), math.radians(10), math.radians(90))
    )


def test_signing_key_files(tmp_path) -> None:  # type: ignore[no-untyped-def]
    hexkey = tmp_path / "hex.key"
    hexkey.write_text("ab" * 32 + "\n")
    assert codec.load_key(hexkey) == bytes([0xAB] * 32)
    phrase = tmp_path / "phrase.key"
    phrase.write_text("correct horse")
    assert len(codec.load_key(phrase)) == 32
    empty = tmp_path / "empty.key"
    empty.write_text("")
    with pytest.raises(codec.SigningKeyError, match="empty"):
        codec.load_key(empty)
    with pytest.raises(codec.SigningKeyError, match="cannot read"):
        codec.load_key(tmp_path / "missing.key")


def test_uri_grammar() -> None:
    a = parse_uri("mavlink:tcp:127.0.0.1:5760")
    assert (a.endpoint.kind, a.endpoint.host, a.endpoint.port, a.control) == (
        "tcp",
        "127.0.0.1",
        5760,
        "velocity",
    )
    b = parse_uri("mavlink:udpin:0.0.0.0:14550?control=attitude&key=k.key&sysid=250")
    assert (b.endpoint.kind, b.control, str(b.key_file), b.system_id) == (
        "udpin",
        "attitude",
        "k.key",
        250,
    )
    c = parse_uri("mavlink:/dev/ttyUSB0,57600")
    assert (c.endpoint.kind, c.endpoint.host, c.endpoint.port) == ("serial", "/dev/ttyUSB0", 57600)
    assert parse_uri("mavlink:/dev/ttyACM0").endpoint.port == 115200
    with pytest.raises(UriError, match="baud rate 1234"):
        parse_uri("mavlink:/dev/ttyUSB0,1234")
    with pytest.raises(UriError, match="unknown parameter 'rate'"):
        parse_uri("mavlink:tcp:127.0.0.1:5760?rate=3")
    with pytest.raises(UriError, match="control must be"):
        parse_uri("mavlink:tcp:127.0.0.1:5760?control=thrust")
    with pytest.raises(UriError, match="unknown link"):
        parse_uri("mavlink:ftp:1.2.3.4:21")


# -- a session and a vehicle core joined by bytes -----------------------------------------------
class Pair:
    """The GCS session and the SITL core, bytes carried between them by hand."""

    def __init__(self, kind: str = "velocity", key: bytes | None = None, **cfg: float) -> None:
        plant = (
            VelocityModel()
            if kind == "velocity"
            else ArDroneModel(ArDroneParams(max_tilt_rad=0.52, max_vz_m_s=2.5))
        )
        vehicle = SimVehicle(plant, np.zeros(plant.n_x), config=SimConfig(frame_s=0.01))
        self.core = SitlVehicleCore(vehicle, kind, SitlConfig(**cfg))  # type: ignore[arg-type]
        self.vcodec = MavCodec(1, 1, key=key, wall_time_s=1.7e9)
        self.gcs_codec = MavCodec(255, 190, key=key, wall_time_s=1.7e9)
        self.session = MavlinkSession(self.gcs_codec)
        self.now = 0.0
        self.events: list[object] = []
        self.to_vehicle = MavCodec(1, 1, key=key, wall_time_s=1.7e9)  # the vehicle's decoder

    def step(self, seconds: float, dt: float = 0.01) -> None:
        end = self.now + seconds
        while self.now < end - 1e-9:
            self.now += dt
            self.core.advance_to(self.now)
            for m in self.core.messages_to_send(self.now):
                self.events += self.session.receive(self.vcodec.encode(m), self.now)
            self.events += self.session.handle_timer(self.now)
            for d in self.session.datagrams_to_send(self.now):
                for m in self.to_vehicle.decode(d):
                    self.core.handle(m, self.now)

    def result(self, command: int) -> CommandResult:
        found = [e for e in self.events if isinstance(e, CommandResult) and e.command == command]
        assert found, f"no result for {command}"
        return found[-1]


def test_the_vehicle_is_found_and_its_streams_requested() -> None:
    p = Pair()
    p.step(0.5)
    found = [e for e in p.events if isinstance(e, VehicleFound)]
    assert len(found) == 1 and found[0].autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert found[0].vehicle_type == mav.MAV_TYPE_QUADROTOR
    assert p.result(mav.MAV_CMD_SET_MESSAGE_INTERVAL).accepted
    assert p.core._streams[mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED][0] == pytest.approx(0.05)
    assert p.core._streams[mav.MAVLINK_MSG_ID_SYS_STATUS][0] == pytest.approx(1.0)
    t = p.session.telemetry
    assert t is not None and t.mode == "STABILIZE" and t.armed is False
    assert t.flight_state == FlightState.LANDED and t.position_m == pytest.approx([0, 0, 0])
    heard = p.core.stats.messages["HEARTBEAT"]  # the vehicle hears our heartbeat at 1 Hz
    p.step(2.0)
    assert p.core.stats.messages["HEARTBEAT"] == heard + 2
    updates = sum(isinstance(e, TelemetryUpdated) for e in p.events)
    assert updates > 40  # position and attitude at 20 Hz


def test_prearm_checks_then_guided_takeoff_and_velocity() -> None:
    p = Pair(ready_s=1.0)
    p.step(0.2)
    p.session.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, (1,), p.now)
    p.step(0.1)
    assert p.result(mav.MAV_CMD_COMPONENT_ARM_DISARM).result == mav.MAV_RESULT_FAILED
    assert any("PreArm" in s for s in p.session.stats.status_texts)
    p.step(1.0)
    p.session.command(mav.MAV_CMD_DO_SET_MODE, (1, 4), p.now)  # GUIDED
    p.session.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, (1,), p.now)
    p.step(0.1)
    assert p.result(mav.MAV_CMD_DO_SET_MODE).accepted
    assert p.result(mav.MAV_CMD_COMPONENT_ARM_DISARM).accepted
    p.session.command(mav.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 2.0), p.now)
    p.step(4.0)
    assert p.core.vehicle.state[2] == pytest.approx(2.0, abs=0.15)
    p.session.set_velocity_ned(np.array([0.0, 1.0, 0.0]), 0.0, p.now)  # east
    p.step(2.0)
    t = p.session.telemetry
    assert t is not None and t.velocity_m_s is not None and t.velocity_m_s[0] > 0.9  # ENU x
    assert t.flight_state == FlightState.FLYING and t.mode == "GUIDED" and t.armed


def test_guided_target_times_out_and_the_vehicle_holds() -> None:
    p = Pair(ready_s=0.0)
    p.step(0.1)
    for cmd, params in (
        (mav.MAV_CMD_DO_SET_MODE, (1, 4)),
        (mav.MAV_CMD_COMPONENT_ARM_DISARM, (1,)),
    ):
        p.session.command(cmd, params, p.now)
    p.step(0.1)
    p.session.command(mav.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 1.0), p.now)
    p.step(3.0)
    p.session.set_velocity_ned(np.array([1.0, 0.0, 0.0]), 0.0, p.now)
    p.step(0.5)
    p.session.stop_setpoints()  # the ground station goes quiet
    p.step(3.0 + 6.0)
    assert p.core.stats.target_timeouts == 1
    assert np.linalg.norm(p.core.vehicle.state[3:6]) < 0.05  # stopped and holding


def test_denied_and_unsupported_commands() -> None:
    p = Pair(ready_s=0.0)
    p.step(0.1)
    p.session.command(mav.MAV_CMD_DO_SET_MODE, (1, 6), p.now)  # RTL: not simulated
    p.session.command(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, (), p.now)
    p.session.command(mav.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 1.0), p.now)  # not armed
    p.step(0.1)
    assert p.result(mav.MAV_CMD_DO_SET_MODE).result == mav.MAV_RESULT_DENIED
    assert p.result(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == mav.MAV_RESULT_UNSUPPORTED
    assert p.result(mav.MAV_CMD_NAV_TAKEOFF).result == mav.MAV_RESULT_FAILED


def test_an_unanswered_command_is_retried_then_reported() -> None:
    s = MavlinkSession(MavCodec(255, 190))
    s.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, (1,), 0.0)
    sent = MavCodec(1, 1).decode(b"".join(s.datagrams_to_send(0.0)))
    assert [m.get_type() for m in sent] == ["COMMAND_LONG", "HEARTBEAT"]
    events = []
    confirmations = [sent[0].confirmation]
    for k in range(1, 40):
        now = k * 0.1
        events += s.handle_timer(now)
        for m in MavCodec(1, 1).decode(b"".join(s.datagrams_to_send(now))):
            if m.get_type() == "COMMAND_LONG":
                confirmations.append(m.confirmation)
    assert confirmations == [0, 1, 2]
    assert [e for e in events if isinstance(e, CommandResult)] == [
        CommandResult(mav.MAV_CMD_COMPONENT_ARM_DISARM, None)
    ]


def test_vehicle_lost_after_three_seconds_of_silence() -> None:
    p = Pair()
    p.step(1.5)
    assert p.session.link_up
    last = p.session._last_heartbeat_s
    p.session.handle_timer(last + 2.9)
    assert p.session.link_up
    events = p.session.handle_timer(last + 3.1)
    assert any(isinstance(e, VehicleLost) for e in events) and not p.session.link_up


def test_land_disarms_on_touchdown_and_auto_disarm_on_the_ground() -> None:
    p = Pair(ready_s=0.0)
    p.step(0.1)
    p.session.command(mav.MAV_CMD_DO_SET_MODE, (1, 4), p.now)
    p.session.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, (1,), p.now)
    p.step(0.1)
    p.session.command(mav.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 1.0), p.now)
    p.step(3.0)
    p.session.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, (0,), p.now)  # in flight, not forced
    p.step(0.1)
    assert p.result(mav.MAV_CMD_COMPONENT_ARM_DISARM).result == mav.MAV_RESULT_FAILED
    p.session.command(mav.MAV_CMD_NAV_LAND, (), p.now)
    p.step(3.5)
    assert not p.core.armed and p.core.vehicle.on_ground
    assert "Land complete" in p.session.stats.status_texts
    # armed on the ground and left there: disarms after DISARM_DELAY (10 s)
    p.session.command(mav.MAV_CMD_DO_SET_MODE, (1, 4), p.now)
    p.session.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, (1,), p.now)
    p.step(9.0)
    assert p.core.armed
    p.step(1.5)
    assert not p.core.armed


def test_attitude_target_tilts_the_vehicle_and_a_non_unit_quaternion_holds() -> None:
    p = Pair("ardrone", ready_s=0.0)
    p.step(0.1)
    p.session.command(mav.MAV_CMD_DO_SET_MODE, (1, 4), p.now)
    p.session.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, (1,), p.now)
    p.step(0.1)
    p.session.command(mav.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 1.0), p.now)
    p.step(3.0)
    from scipy.spatial.transform import Rotation

    r = Rotation.from_euler("ZYX", [0.0, 0.0, 0.2])  # ENU/FLU: roll 0.2 rad (bank right)
    p.session.set_attitude(codec.rotation_enu_to_quaternion_wxyz(r), 0.5, p.now)
    p.step(1.0)
    t = p.session.telemetry
    assert t is not None and t.attitude_xyzw is not None and t.velocity_m_s is not None
    _, pitch, roll = Rotation.from_quat(t.attitude_xyzw).as_euler("ZYX")
    assert roll == pytest.approx(0.2, abs=0.02) and abs(pitch) < 0.02
    assert t.velocity_m_s[1] < -0.5  # banked right: moving toward -y
    z = p.core.vehicle.state[2]
    p.session.set_attitude([0.5, 0.5, 0.5, 0.1], 0.5, p.now)  # not a unit quaternion
    p.step(3.0)
    assert np.linalg.norm(p.core.vehicle.state[3:5]) < 0.2  # held position instead
    assert abs(p.core.vehicle.state[2] - z) < 0.3


def test_parameters_read_and_set() -> None:
    p = Pair()
    p.step(0.1)
    req = p.gcs_codec.mav.param_request_read_encode(
        target_system=1, target_component=1, param_id=b"GUID_TIMEOUT", param_index=-1
    )
    p.core.handle(req, p.now)
    sset = p.gcs_codec.mav.param_set_encode(
        target_system=1,
        target_component=1,
        param_id=b"DISARM_DELAY",
        param_value=5.0,
        param_type=mav.MAV_PARAM_TYPE_REAL32,
    )
    p.core.handle(sset, p.now)
    values = [m for m in p.core.messages_to_send(p.now) if m.get_type() == "PARAM_VALUE"]
    assert [(m.param_id, m.param_value) for m in values] == [
        ("GUID_TIMEOUT", 3.0),
        ("DISARM_DELAY", 5.0),
    ]
    assert p.core.params["DISARM_DELAY"] == 5.0


def test_commands_with_one_id_go_one_at_a_time() -> None:
    p = Pair()
    p.step(0.5)
    results = [
        e
        for e in p.events
        if isinstance(e, CommandResult) and e.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL
    ]
    assert len(results) == 5 and all(r.accepted for r in results)
    assert set(p.core._streams) == {
        mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        mav.MAVLINK_MSG_ID_ATTITUDE,
        mav.MAVLINK_MSG_ID_SYS_STATUS,
        mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        mav.MAVLINK_MSG_ID_ODOMETRY,
    }


def test_px4_modes_by_name() -> None:
    from drivers.mavlink.session import mode_name, set_mode_params

    # OFFBOARD is PX4 main mode 6: custom_mode = 6 << 16
    assert mode_name(mav.MAV_AUTOPILOT_PX4, mav.MAV_TYPE_QUADROTOR, 6 << 16, 29) == "OFFBOARD"
    assert set_mode_params(mav.MAV_AUTOPILOT_PX4, "offboard") == (29.0, 6.0, 0.0)
    assert set_mode_params(mav.MAV_AUTOPILOT_PX4, "LAND") == (29.0, 4.0, 6.0)
    assert set_mode_params(mav.MAV_AUTOPILOT_ARDUPILOTMEGA, "GUIDED") == (1.0, 4.0, 0.0)
    assert set_mode_params(mav.MAV_AUTOPILOT_ARDUPILOTMEGA, "OFFBOARD") is None
    assert mode_name(mav.MAV_AUTOPILOT_ARDUPILOTMEGA, mav.MAV_TYPE_QUADROTOR, 4) == "GUIDED"


def test_the_vehicle_takes_every_control_step_of_the_autopilot() -> None:
    """The SITL autopilot gives its vehicle an input every control step: a simulated vehicle
    whose frames are longer would take only some of them, and is refused by name."""
    from drivers.errors import DriverError

    plant = VelocityModel()
    with pytest.raises(DriverError, match="frame_s"):
        SitlVehicleCore(SimVehicle(plant, np.zeros(6)), "velocity", SitlConfig())
    ok = SitlVehicleCore(
        SimVehicle(plant, np.zeros(6), config=SimConfig(frame_s=0.01)), "velocity", SitlConfig()
    )
    assert ok.vehicle.config.frame_s <= ok.config.control_step_s


def _airborne_pair() -> Pair:
    p = Pair(ready_s=0.0)
    p.step(0.1)
    p.session.command(mav.MAV_CMD_DO_SET_MODE, (1, 4), p.now)  # GUIDED
    p.session.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, (1,), p.now)
    p.step(0.1)
    p.session.command(mav.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 1.5), p.now)
    p.step(3.0)
    return p


def test_a_velocity_target_without_yaw_turns_the_nose_and_a_held_yaw_keeps_it() -> None:
    """ArduCopter's default WP_YAW_BEHAVIOR turns the nose toward the velocity when a target
    leaves yaw out (type_mask 3527): the heading frame then turns under the operator. A yaw
    to hold (type_mask 2503) keeps the heading."""
    p = _airborne_pair()
    yaw0 = p.core.vehicle.yaw_rad
    north_east = np.array([1.0, 1.0, 0.0])  # NED: north and east
    p.session.set_velocity_ned(north_east, 0.0, p.now)
    p.step(3.0)
    # ENU yaw of the north-east direction is pi/4
    assert p.core.vehicle.yaw_rad == pytest.approx(math.pi / 4, abs=0.05)
    assert abs(math.remainder(p.core.vehicle.yaw_rad - yaw0, math.tau)) > 0.5

    p = _airborne_pair()
    yaw0 = p.core.vehicle.yaw_rad
    held_ned = codec.yaw_ned_from_enu(yaw0)
    p.session.set_velocity_ned(north_east, 0.0, p.now, held_ned)
    sent = [
        m
        for d in p.session.datagrams_to_send(p.now)
        for m in p.to_vehicle.decode(d)
        if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    ]
    assert sent and sent[-1].type_mask == 2503 and sent[-1].yaw == pytest.approx(held_ned)
    p.step(3.0)
    assert abs(math.remainder(p.core.vehicle.yaw_rad - yaw0, math.tau)) < 0.01
    v = p.core.vehicle.state[3:6]
    assert v[0] == pytest.approx(1.0, abs=0.1) and v[1] == pytest.approx(1.0, abs=0.1)  # ENU


def test_a_fence_upload_is_answered_item_by_item_and_a_refusal_is_named() -> None:
    from drivers.mavlink.session import FenceUploaded

    p = Pair()
    p.step(0.2)
    vertices = [(-353632610, 1491652300), (-353631712, 1491653402), (-353629915, 1491652300)]
    p.session.upload_fence(vertices)
    p.step(0.1)
    done = [e for e in p.events if isinstance(e, FenceUploaded)]
    assert len(done) == 1 and done[0].accepted
    assert p.core.fence == vertices
    with pytest.raises(ValueError, match="3 or more vertices"):
        p.session.upload_fence(vertices[:2])
    # the vehicle refuses: the event names its MAV_MISSION_RESULT
    p.session.upload_fence(vertices)
    ack = mav.MAVLink_mission_ack_message(
        target_system=255,
        target_component=190,
        type=mav.MAV_MISSION_NO_SPACE,
        mission_type=mav.MAV_MISSION_TYPE_FENCE,
    )
    events = p.session.receive(p.vcodec.encode(ack), p.now)
    refused = [e for e in events if isinstance(e, FenceUploaded)]
    assert len(refused) == 1 and not refused[0].accepted
    assert refused[0].describe() == "MAV_MISSION_NO_SPACE"
    # an ack for no upload in progress is not an event
    assert not [
        e for e in p.session.receive(p.vcodec.encode(ack), p.now) if isinstance(e, FenceUploaded)
    ]


def test_the_vehicle_refuses_missions_and_out_of_order_fence_items() -> None:
    p = Pair()
    p.step(0.1)

    def acks() -> list[int]:
        return [m.type for m in p.core.messages_to_send(p.now) if m.get_type() == "MISSION_ACK"]

    count = p.gcs_codec.mav.mission_count_encode(
        target_system=1, target_component=1, count=2, mission_type=mav.MAV_MISSION_TYPE_MISSION
    )
    p.core.handle(count, p.now)
    assert acks() == [mav.MAV_MISSION_UNSUPPORTED]
    count.mission_type = mav.MAV_MISSION_TYPE_FENCE
    p.core.handle(count, p.now)
    p.core.messages_to_send(p.now)

    def item(seq: int, command: int) -> object:
        return p.gcs_codec.mav.mission_item_int_encode(
            target_system=1,
            target_component=1,
            seq=seq,
            frame=mav.MAV_FRAME_GLOBAL,
            command=command,
            current=0,
            autocontinue=0,
            param1=2.0,
            param2=0.0,
            param3=0.0,
            param4=0.0,
            x=1,
            y=2,
            z=0.0,
            mission_type=mav.MAV_MISSION_TYPE_FENCE,
        )

    p.core.handle(item(1, mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION), p.now)
    assert acks() == [mav.MAV_MISSION_INVALID_SEQUENCE]
    p.core.handle(item(0, mav.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION), p.now)
    assert acks() == [mav.MAV_MISSION_UNSUPPORTED]
    assert p.core.fence == []


def test_a_local_point_on_the_map_is_as_far_from_the_origin_as_a_great_circle_says() -> None:
    """enu_to_latlon_e7 against the haversine distance and bearing on a sphere of ArduPilot's
    radius (6,378,100 m): a fence put on the map lands where the local frame has it."""
    origin = (-35.363261, 149.165230)
    radius = 6378100.0
    rng = np.random.default_rng(4)
    # fences of up to 100 m: the flat-earth offset is within the 1e-7 degree rounding there
    for east, north in [(0.0, 30.0), (37.0, -12.0), *rng.uniform(-100, 100, (20, 2))]:
        lat, lon = codec.enu_to_latlon_e7(east, north, origin)
        p1, p2 = math.radians(origin[0]), math.radians(lat * 1e-7)
        dl = math.radians(lon * 1e-7 - origin[1])
        h = math.sin((p2 - p1) / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
        d = 2 * radius * math.asin(math.sqrt(h))
        bearing = math.atan2(
            math.sin(dl) * math.cos(p2),
            math.cos(p1) * math.sin(p2) - math.sin(p1) * math.cos(p2) * math.cos(dl),
        )
        assert d == pytest.approx(math.hypot(east, north), abs=0.012)
        assert d * math.sin(bearing) == pytest.approx(east, abs=0.012)  # bearing from north
        assert d * math.cos(bearing) == pytest.approx(north, abs=0.012)
        assert codec.latlon_e7_to_enu(lat, lon, origin) == pytest.approx((east, north), abs=0.012)
