"""The ground station's end of a MAVLink link, as a pure state machine.

Feed it bytes with `receive(data, now)` (it returns events), call `handle_timer(now)` at or
after `get_timer()`, and send what `datagrams_to_send(now)` returns. It

- sends HEARTBEAT (as a GCS) every `heartbeat_period_s`, and takes the first autopilot it
  hears as the vehicle; the vehicle counts as lost after `vehicle_timeout_s` without one;
- asks for the streams it needs with MAV_CMD_SET_MESSAGE_INTERVAL when the vehicle appears;
- runs commands (COMMAND_LONG): one outstanding per command id, resent with an incremented
  confirmation after `command_timeout_s`, finished by COMMAND_ACK (IN_PROGRESS keeps it open)
  or by running out of tries; each ends in a `CommandResult` event;
- streams the latest setpoint every `setpoint_period_s` (velocity by
  SET_POSITION_TARGET_LOCAL_NED, attitude by SET_ATTITUDE_TARGET, sticks by
  RC_CHANNELS_OVERRIDE);
- uploads a polygon inclusion fence by the mission protocol (MISSION_COUNT, the vehicle's
  MISSION_REQUEST_INT answered item by item, MISSION_ACK), ending in a `FenceUploaded` event;
- turns telemetry into `Telemetry` in ENU/FLU (LOCAL_POSITION_NED, ATTITUDE,
  ATTITUDE_QUATERNION, ODOMETRY, SYS_STATUS, EXTENDED_SYS_STATE, HEARTBEAT).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from drivers.mavlink.codec import (
    MavCodec,
    Message,
    attitude_enu_flu,
    ned_to_enu,
    quaternion_wxyz_to_rotation_enu,
)
from drivers.types import FlightState, Telemetry

FloatArray = np.ndarray
VELOCITY_ONLY = 0x0DC7  # 3527: ignore position, acceleration, yaw and yaw rate
VELOCITY_AND_YAW_RATE = 0x05C7  # the same, but use the yaw rate
VELOCITY_AND_YAW = 0x09C7  # 2503: velocity and a yaw to hold (the yaw rate ignored)
ATTITUDE_ONLY = 0x07  # ignore the body rates: quaternion and thrust
FORCE_DISARM = 21196.0
STREAMS: dict[int, float] = {
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.05,
    mav.MAVLINK_MSG_ID_ATTITUDE: 0.05,
    mav.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 0.5,
    mav.MAVLINK_MSG_ID_ODOMETRY: 0.05,
}
_LANDED = {
    mav.MAV_LANDED_STATE_ON_GROUND: FlightState.LANDED,
    mav.MAV_LANDED_STATE_IN_AIR: FlightState.FLYING,
    mav.MAV_LANDED_STATE_TAKEOFF: FlightState.TAKING_OFF,
    mav.MAV_LANDED_STATE_LANDING: FlightState.LANDING,
}
RESULT_NAMES = {
    mav.MAV_RESULT_ACCEPTED: "accepted",
    mav.MAV_RESULT_TEMPORARILY_REJECTED: "temporarily rejected",
    mav.MAV_RESULT_DENIED: "denied",
    mav.MAV_RESULT_UNSUPPORTED: "unsupported",
    mav.MAV_RESULT_FAILED: "failed",
    mav.MAV_RESULT_IN_PROGRESS: "in progress",
}


def command_name(command: int) -> str:
    entry = mav.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD {command}"


def mode_name(autopilot: int, vehicle_type: int, custom_mode: int, base_mode: int = 0) -> str:
    """The flight mode by name: ArduPilot's names for an ArduPilot vehicle, PX4's (OFFBOARD,
    POSCTL, LAND, ...) for PX4; the number otherwise."""
    if autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA:
        mapping = mavutil.mode_mapping_bynumber(vehicle_type) or {}
        if custom_mode in mapping:
            return str(mapping[custom_mode])
    if autopilot == mav.MAV_AUTOPILOT_PX4:
        return str(mavutil.interpret_px4_mode(base_mode, custom_mode))
    return str(custom_mode)


def set_mode_params(autopilot: int, mode: str) -> tuple[float, float, float] | None:
    """MAV_CMD_DO_SET_MODE's (param1, param2, param3) for a mode name, None when unknown:
    ArduPilot (custom mode flag, mode number, 0) or PX4 (base mode, main mode, sub mode)."""
    name = mode.upper()
    if autopilot == mav.MAV_AUTOPILOT_PX4:
        entry = mavutil.px4_map.get(name)
        if entry is None:
            return None
        base, main, sub = entry
        return float(base), float(main), float(sub)
    numbers = {n: num for num, n in mavutil.mode_mapping_acm.items()}
    if name not in numbers:
        return None
    return float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(numbers[name]), 0.0


# -- events ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class VehicleFound:
    system_id: int
    component_id: int
    autopilot: int
    vehicle_type: int


@dataclass(frozen=True)
class VehicleLost:
    silent_s: float


@dataclass(frozen=True)
class CommandResult:
    """The end of a command: result is a MAV_RESULT value, or None when no ack came."""

    command: int
    result: int | None

    @property
    def accepted(self) -> bool:
        return self.result == mav.MAV_RESULT_ACCEPTED

    def describe(self) -> str:
        if self.result is None:
            return "no COMMAND_ACK"
        return RESULT_NAMES.get(self.result, f"result {self.result}")


@dataclass(frozen=True)
class StatusText:
    severity: int
    text: str


@dataclass(frozen=True)
class ParamValue:
    name: str
    value: float


@dataclass(frozen=True)
class TelemetryUpdated:
    telemetry: Telemetry


@dataclass(frozen=True)
class FenceUploaded:
    """The end of a fence upload: result is the MISSION_ACK's MAV_MISSION_RESULT."""

    result: int

    @property
    def accepted(self) -> bool:
        return self.result == mav.MAV_MISSION_ACCEPTED

    def describe(self) -> str:
        entry = mav.enums["MAV_MISSION_RESULT"].get(self.result)
        return entry.name if entry is not None else f"result {self.result}"


Event = (
    VehicleFound
    | VehicleLost
    | CommandResult
    | StatusText
    | ParamValue
    | TelemetryUpdated
    | FenceUploaded
)
RC_IGNORE = 0xFFFF  # RC_CHANNELS_OVERRIDE: leave this channel to the radio
FENCE = mav.MAV_MISSION_TYPE_FENCE


@dataclass(frozen=True)
class MavlinkConfig:
    """Ids, timers and the streams requested (message id -> interval s)."""

    system_id: int = 255
    component_id: int = mav.MAV_COMP_ID_MISSIONPLANNER
    heartbeat_period_s: float = 1.0
    vehicle_timeout_s: float = 3.0
    setpoint_period_s: float = 0.05
    command_timeout_s: float = 1.0
    command_tries: int = 3
    streams: tuple[tuple[int, float], ...] = tuple(STREAMS.items())


@dataclass
class _Pending:
    params: tuple[float, ...]
    sent_s: float
    tries: int


@dataclass
class SessionStats:
    messages: int = 0
    dropped: Counter[str] = field(default_factory=Counter)
    other_systems: int = 0
    vehicle_losses: int = 0
    setpoints: int = 0
    status_texts: list[str] = field(default_factory=list)


class MavlinkSession:
    """One GCS link to one vehicle (see the module docstring)."""

    def __init__(self, codec: MavCodec, config: MavlinkConfig | None = None, now: float = 0.0):
        self.codec = codec
        self.config = config or MavlinkConfig()
        self.stats = SessionStats()
        self.vehicle: VehicleFound | None = None
        self.link_up = False
        self._last_heartbeat_s = -math.inf
        self._next_heartbeat_s = now
        self._next_setpoint_s = now
        self._pending: dict[int, _Pending] = {}
        self._waiting: list[tuple[int, tuple[float, ...]]] = []
        self._queue: list[bytes] = []
        self._setpoint: Message | None = None
        self._armed: bool | None = None
        self._mode: str | None = None
        self._landed = FlightState.UNKNOWN
        self._battery: float | None = None
        self._position: FloatArray | None = None
        self._velocity: FloatArray | None = None
        self._position_t: float | None = None  # when each was last measured (receipt time)
        self._velocity_t: float | None = None
        self._attitude: FloatArray | None = None
        self._yaw: float | None = None
        self.telemetry: Telemetry | None = None
        self._boot_ms0 = now
        self._fence: list[tuple[int, int]] | None = None  # (lat, lon) 1e-7 deg, being uploaded

    # -- commands and setpoints ------------------------------------------------------------------
    def _target(self) -> tuple[int, int]:
        v = self.vehicle
        return (v.system_id, v.component_id) if v is not None else (1, 1)

    def command(self, command: int, params: tuple[float, ...], now: float) -> None:
        """Send COMMAND_LONG (7 params, missing ones 0); the result comes as an event. An ack
        names only the command id, so a command whose id is still outstanding waits its turn."""
        p = tuple(float(x) for x in params) + (0.0,) * (7 - len(params))
        if command in self._pending:
            self._waiting.append((command, p[:7]))
            return
        self._pending[command] = _Pending(p[:7], now, 1)
        self._queue.append(self._encode_command(command, p[:7], 0))

    def _finished(self, command: int, result: int | None, now: float) -> CommandResult:
        del self._pending[command]
        for i, (c, params) in enumerate(self._waiting):
            if c == command:
                del self._waiting[i]
                self.command(c, params, now)
                break
        return CommandResult(command, result)

    def _encode_command(self, command: int, p: tuple[float, ...], confirmation: int) -> bytes:
        sys_id, comp_id = self._target()
        msg = self.codec.mav.command_long_encode(
            target_system=sys_id,
            target_component=comp_id,
            command=command,
            confirmation=confirmation,
            param1=p[0],
            param2=p[1],
            param3=p[2],
            param4=p[3],
            param5=p[4],
            param6=p[5],
            param7=p[6],
        )
        return self.codec.encode(msg)

    def set_velocity_ned(
        self, v_ned: FloatArray, yaw_rate_rad_s: float, now: float, yaw_ned: float | None = None
    ) -> None:
        """Stream a velocity setpoint (m/s, LOCAL_NED) and a yaw rate (rad/s, clockwise); with
        a yaw rate of 0 and yaw_ned (rad, clockwise from north) the heading to hold, so that
        ArduCopter does not turn the nose by WP_YAW_BEHAVIOR (its default: toward the
        velocity)."""
        sys_id, comp_id = self._target()
        if yaw_rate_rad_s != 0.0:
            mask = VELOCITY_AND_YAW_RATE
        elif yaw_ned is not None and math.isfinite(yaw_ned):
            mask = VELOCITY_AND_YAW
        else:
            mask = VELOCITY_ONLY
        self._setpoint = self.codec.mav.set_position_target_local_ned_encode(
            time_boot_ms=self._boot_ms(now),
            target_system=sys_id,
            target_component=comp_id,
            coordinate_frame=mav.MAV_FRAME_LOCAL_NED,
            type_mask=mask,
            x=0.0,
            y=0.0,
            z=0.0,
            vx=float(v_ned[0]),
            vy=float(v_ned[1]),
            vz=float(v_ned[2]),
            afx=0.0,
            afy=0.0,
            afz=0.0,
            yaw=float(yaw_ned) if mask == VELOCITY_AND_YAW else 0.0,  # type: ignore[arg-type]
            yaw_rate=float(yaw_rate_rad_s),
        )
        self._next_setpoint_s = now  # out on the next call, then at the stream rate

    def set_attitude(self, q_wxyz: list[float], thrust: float, now: float) -> None:
        """Stream an attitude target: a unit quaternion (w, x, y, z; FRD in NED) and thrust
        in [0, 1] (0.5: hold the climb rate at zero, in ArduCopter's default)."""
        sys_id, comp_id = self._target()
        self._setpoint = self.codec.mav.set_attitude_target_encode(
            time_boot_ms=self._boot_ms(now),
            target_system=sys_id,
            target_component=comp_id,
            type_mask=ATTITUDE_ONLY,
            q=q_wxyz,
            body_roll_rate=0.0,
            body_pitch_rate=0.0,
            body_yaw_rate=0.0,
            thrust=float(thrust),
        )
        self._next_setpoint_s = now

    def set_rc_override(self, pwm: tuple[int, int, int, int]) -> None:
        """Stream RC_CHANNELS_OVERRIDE for channels 1-4 (roll, pitch, throttle, yaw in
        ArduCopter's default map; PWM us, 1500 centred); the others are left to the radio.
        ArduCopter takes it only from the GCS id its SYSID_MYGCS names (default 255, ours)."""
        sys_id, comp_id = self._target()
        for ch, v in enumerate(pwm, 1):
            if not 800 <= int(v) <= 2200:
                raise ValueError(f"RC channel {ch}: PWM {v} outside 800-2200 us")
        channels = {f"chan{i}_raw": int(v) for i, v in enumerate(pwm, 1)}
        channels.update({f"chan{i}_raw": RC_IGNORE for i in range(5, 9)})
        self._setpoint = self.codec.mav.rc_channels_override_encode(
            target_system=sys_id, target_component=comp_id, **channels
        )

    def upload_fence(self, vertices_e7: list[tuple[int, int]]) -> None:
        """Start uploading one inclusion polygon, its vertices (latitude, longitude) in 1e-7
        degrees in order around it; it replaces the vehicle's fence. The vehicle asks for
        each vertex; the end comes as a FenceUploaded event."""
        if len(vertices_e7) < 3:
            raise ValueError(f"an inclusion fence needs 3 or more vertices, got {len(vertices_e7)}")
        self._fence = [(int(a), int(b)) for a, b in vertices_e7]
        sys_id, comp_id = self._target()
        msg = self.codec.mav.mission_count_encode(
            target_system=sys_id,
            target_component=comp_id,
            count=len(self._fence),
            mission_type=FENCE,
        )
        self._queue.append(self.codec.encode(msg))

    def _fence_item(self, seq: int) -> bytes | None:
        if self._fence is None or not 0 <= seq < len(self._fence):
            return None
        lat, lon = self._fence[seq]
        sys_id, comp_id = self._target()
        msg = self.codec.mav.mission_item_int_encode(
            target_system=sys_id,
            target_component=comp_id,
            seq=seq,
            frame=mav.MAV_FRAME_GLOBAL,
            command=mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
            current=0,
            autocontinue=0,
            param1=float(len(self._fence)),  # the polygon's vertex count
            param2=0.0,
            param3=0.0,
            param4=0.0,
            x=lat,
            y=lon,
            z=0.0,
            mission_type=FENCE,
        )
        return self.codec.encode(msg)

    def param_request(self, name: str) -> None:
        """PARAM_REQUEST_READ by name; the answer comes as a ParamValue event."""
        sys_id, comp_id = self._target()
        msg = self.codec.mav.param_request_read_encode(
            target_system=sys_id, target_component=comp_id, param_id=name.encode(), param_index=-1
        )
        self._queue.append(self.codec.encode(msg))

    def param_set(self, name: str, value: float) -> None:
        """PARAM_SET (as a float); the vehicle answers with PARAM_VALUE."""
        sys_id, comp_id = self._target()
        msg = self.codec.mav.param_set_encode(
            target_system=sys_id,
            target_component=comp_id,
            param_id=name.encode(),
            param_value=float(value),
            param_type=mav.MAV_PARAM_TYPE_REAL32,
        )
        self._queue.append(self.codec.encode(msg))

    def stop_setpoints(self) -> None:
        self._setpoint = None

    @property
    def streaming(self) -> bool:
        return self._setpoint is not None

    def _boot_ms(self, now: float) -> int:
        return int((now - self._boot_ms0) * 1000) & 0xFFFFFFFF

    # -- input -----------------------------------------------------------------------------------
    def receive(self, data: bytes, now: float, *, datagram: bool = False) -> list[Event]:
        """Bytes from the link (`datagram`: one whole UDP datagram) -> events."""
        events: list[Event] = []
        for msg in self.codec.decode(data, datagram=datagram):
            events.extend(self._handle(msg, now))
        return events

    def _handle(self, msg: Message, now: float) -> list[Event]:
        kind = msg.get_type()
        src = msg.get_srcSystem()
        events: list[Event] = []
        if kind == "HEARTBEAT" and self.vehicle is None:
            if msg.type != mav.MAV_TYPE_GCS and msg.autopilot != mav.MAV_AUTOPILOT_INVALID:
                self.vehicle = VehicleFound(src, msg.get_srcComponent(), msg.autopilot, msg.type)
                events.append(self.vehicle)
                for msg_id, interval in self.config.streams:
                    self.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, interval * 1e6), now)
        if self.vehicle is None or src != self.vehicle.system_id:
            self.stats.other_systems += 1
            return events
        self.stats.messages += 1
        updated = False
        if kind == "HEARTBEAT":
            if msg.get_srcComponent() != self.vehicle.component_id:
                return events
            self._last_heartbeat_s = now
            if not self.link_up:
                self.link_up = True
            self._armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            self._mode = mode_name(msg.autopilot, msg.type, msg.custom_mode, msg.base_mode)
            updated = True
        elif kind == "COMMAND_ACK":
            pending = self._pending.get(msg.command)
            if pending is not None and msg.result != mav.MAV_RESULT_IN_PROGRESS:
                events.append(self._finished(msg.command, msg.result, now))
        elif kind == "LOCAL_POSITION_NED":
            self._position = ned_to_enu(np.array([msg.x, msg.y, msg.z]))
            self._velocity = ned_to_enu(np.array([msg.vx, msg.vy, msg.vz]))
            self._position_t = self._velocity_t = now
            updated = True
        elif kind == "ATTITUDE":
            r = attitude_enu_flu(msg.roll, msg.pitch, msg.yaw)
            self._attitude = r.as_quat()
            self._yaw = float(r.as_euler("ZYX")[0])
            updated = True
        elif kind == "ATTITUDE_QUATERNION":
            r = quaternion_wxyz_to_rotation_enu(np.array([msg.q1, msg.q2, msg.q3, msg.q4]))
            self._attitude = r.as_quat()
            self._yaw = float(r.as_euler("ZYX")[0])
            updated = True
        elif kind == "ODOMETRY" and msg.frame_id == mav.MAV_FRAME_LOCAL_NED:
            self._position = ned_to_enu(np.array([msg.x, msg.y, msg.z]))
            self._position_t = now
            r = quaternion_wxyz_to_rotation_enu(np.array(msg.q))
            self._attitude = r.as_quat()
            self._yaw = float(r.as_euler("ZYX")[0])
            if msg.child_frame_id == mav.MAV_FRAME_BODY_FRD:
                v_flu = np.array([msg.vx, -msg.vy, -msg.vz])
                self._velocity = r.apply(v_flu)
                self._velocity_t = now
            updated = True
        elif kind == "SYS_STATUS":
            if msg.battery_remaining >= 0:
                self._battery = float(msg.battery_remaining)
        elif kind == "EXTENDED_SYS_STATE":
            self._landed = _LANDED.get(msg.landed_state, FlightState.UNKNOWN)
            updated = True
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and msg.mission_type == FENCE:
            item = self._fence_item(msg.seq)
            if item is not None:
                self._queue.append(item)
        elif kind == "MISSION_ACK" and msg.mission_type == FENCE and self._fence is not None:
            self._fence = None
            events.append(FenceUploaded(msg.type))
        elif kind == "PARAM_VALUE":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            events.append(ParamValue(name.rstrip("\x00"), float(msg.param_value)))
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            self.stats.status_texts.append(text)
            del self.stats.status_texts[:-50]
            events.append(StatusText(msg.severity, text))
        if updated:
            state = self._landed
            if self._armed is False and state != FlightState.FLYING:
                # disarmed is on the ground, whatever a late EXTENDED_SYS_STATE still says;
                # disarmed in the air (a forced disarm) stays FLYING until it reports landing
                state = FlightState.LANDED
            self.telemetry = Telemetry(
                t_s=now,
                flight_state=state,
                position_m=self._position,
                velocity_m_s=self._velocity,
                attitude_xyzw=self._attitude,
                yaw_rad=self._yaw,
                altitude_m=None if self._position is None else float(self._position[2]),
                battery_pct=self._battery,
                armed=self._armed,
                mode=self._mode,
                position_t_s=self._position_t,
                velocity_t_s=self._velocity_t,
            )
            events.append(TelemetryUpdated(self.telemetry))
        return events

    # -- timers ----------------------------------------------------------------------------------
    def get_timer(self) -> float:
        t = self._next_heartbeat_s
        if self._setpoint is not None:
            t = min(t, self._next_setpoint_s)
        for p in self._pending.values():
            t = min(t, p.sent_s + self.config.command_timeout_s)
        if self.link_up:
            t = min(t, self._last_heartbeat_s + self.config.vehicle_timeout_s)
        return t

    def handle_timer(self, now: float) -> list[Event]:
        events: list[Event] = []
        cfg = self.config
        if self.link_up and now - self._last_heartbeat_s > cfg.vehicle_timeout_s:
            self.link_up = False
            self.stats.vehicle_losses += 1
            events.append(VehicleLost(now - self._last_heartbeat_s))
        for command, p in list(self._pending.items()):
            if now - p.sent_s < cfg.command_timeout_s:
                continue
            if p.tries >= cfg.command_tries:
                events.append(self._finished(command, None, now))
            else:
                self._queue.append(self._encode_command(command, p.params, p.tries))
                p.tries += 1
                p.sent_s = now
        return events

    def datagrams_to_send(self, now: float) -> list[bytes]:
        out, self._queue = self._queue, []
        if now >= self._next_heartbeat_s:
            self._next_heartbeat_s = now + self.config.heartbeat_period_s
            hb = self.codec.mav.heartbeat_encode(
                type=mav.MAV_TYPE_GCS,
                autopilot=mav.MAV_AUTOPILOT_INVALID,
                base_mode=0,
                custom_mode=0,
                system_status=mav.MAV_STATE_ACTIVE,
            )
            out.append(self.codec.encode(hb))
        if self._setpoint is not None and now >= self._next_setpoint_s and self.vehicle:
            self._next_setpoint_s = now + self.config.setpoint_period_s
            self.stats.setpoints += 1
            out.append(self.codec.encode(self._setpoint))
        return out
