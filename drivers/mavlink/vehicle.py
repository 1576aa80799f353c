"""A MAVLink vehicle that looks like ArduCopter to a ground station: the pure core of
`groundstation sitl`, flying a `drivers.sim.SimVehicle`.

It takes decoded pymavlink messages (`handle(msg, now)`) and hands back messages to send
(`messages_to_send(now)`); the adapter owns sockets and framing. What it implements of
ArduCopter, with ArduCopter's numbers:

- HEARTBEAT as an ArduPilot quadrotor (type 2, autopilot 3), base mode with the custom-mode and
  armed flags, custom mode = the ArduCopter mode number; system status standby or active.
- Streams at the intervals asked by MAV_CMD_SET_MESSAGE_INTERVAL (or REQUEST_DATA_STREAM):
  SYS_STATUS, GPS_RAW_INT (3D fix once ready), ATTITUDE, ATTITUDE_QUATERNION,
  LOCAL_POSITION_NED, GLOBAL_POSITION_INT, EKF_STATUS_REPORT (position flags once ready),
  EXTENDED_SYS_STATE, ODOMETRY; MAV_CMD_REQUEST_MESSAGE sends one; STATUSTEXT on events.
- Modes (DO_SET_MODE or SET_MODE): GUIDED, LOITER, BRAKE, POSHOLD, ALT_HOLD, STABILIZE (the
  last five hold position: no sticks here) and LAND (descends at LAND_SPEED, disarms on
  touchdown). Others are denied.
- Arming (COMPONENT_ARM_DISARM) with pre-arm checks (position estimate ready after `ready_s`,
  an armable mode); disarming in flight only when forced (param2 21196); auto-disarm after
  DISARM_DELAY s on the ground. NAV_TAKEOFF in GUIDED, armed and on the ground, to param7 m at
  WPNAV_SPEED_UP. NAV_LAND switches to LAND.
- SET_POSITION_TARGET_LOCAL_NED velocity targets (LOCAL_NED or BODY_NED frames, with a yaw
  rate, a yaw to hold, or neither: then WP_YAW_BEHAVIOR, 2 by default, turns the nose toward
  the horizontal velocity above 0.5 m/s, as ArduCopter's look-ahead yaw does; 0 keeps the
  heading) and SET_ATTITUDE_TARGET (a unit quaternion and thrust, 0.5 = hold the climb rate at
  zero; a quaternion that is not unit holds position instead, as ArduCopter does), in GUIDED in
  the air; either times out after GUID_TIMEOUT s and the vehicle holds position.
- PARAM_REQUEST_READ (by name or index), PARAM_REQUEST_LIST, PARAM_SET; COMMAND_ACK with
  accepted / denied / unsupported / failed.
- A fence upload by the mission protocol (MISSION_COUNT of mission type FENCE, each vertex
  asked for by MISSION_REQUEST_INT, MISSION_ACK at the end; polygon inclusion vertices only,
  anything else answered UNSUPPORTED, an item out of order INVALID_SEQUENCE): kept as `fence`,
  (latitude, longitude) in 1e-7 degrees. It is stored, not flown: this vehicle has no fence
  avoidance, and other mission types are refused. RC_CHANNELS_OVERRIDE is kept as
  `rc_override` (channels 1-8) and not flown either.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav
from scipy.spatial.transform import Rotation

from drivers.errors import DriverError
from drivers.mavlink.codec import (
    Message,
    attitude_ned_frd,
    enu_to_ned,
    quaternion_wxyz_to_rotation_enu,
    rotation_enu_to_quaternion_wxyz,
    yaw_enu_from_ned,
)
from drivers.sim.core import GRAVITY_M_S2, SimVehicle
from drivers.types import rotate_z

FloatArray = np.ndarray
PlantKind = Literal["velocity", "ardrone"]
MODES: dict[str, int] = {name: num for num, name in mavutil.mode_mapping_acm.items()}
HOLDING_MODES = {"LOITER", "BRAKE", "POSHOLD", "ALT_HOLD", "STABILIZE"}
SIMULATED_MODES = HOLDING_MODES | {"GUIDED", "LAND"}
ARMABLE_MODES = HOLDING_MODES | {"GUIDED"}
STREAMABLE = (
    mav.MAVLINK_MSG_ID_SYS_STATUS,
    mav.MAVLINK_MSG_ID_GPS_RAW_INT,
    mav.MAVLINK_MSG_ID_ATTITUDE,
    mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    mav.MAVLINK_MSG_ID_ODOMETRY,
)
DEFAULT_PARAMS: dict[str, float] = {
    "ANGLE_MAX": 3000.0,  # cdeg
    "ARMING_CHECK": 1.0,
    "DISARM_DELAY": 10.0,  # s
    "GUID_TIMEOUT": 3.0,  # s
    "LAND_SPEED": 50.0,  # cm/s
    "PILOT_SPEED_UP": 250.0,  # cm/s, the climb rate of full thrust in attitude control
    "SYSID_THISMAV": 1.0,
    "WPNAV_SPEED": 500.0,  # cm/s
    "WPNAV_SPEED_UP": 250.0,  # cm/s
    # a velocity target that leaves yaw and yaw rate out: 0 keeps the heading, anything else
    # (ArduCopter's default 2) turns the nose toward the horizontal velocity
    "WP_YAW_BEHAVIOR": 2.0,
}
LOOK_AHEAD_MIN_SPEED_M_S = 0.5  # below this, the look-ahead yaw keeps the heading
EKF_READY = (
    mav.EKF_ATTITUDE
    | mav.EKF_VELOCITY_HORIZ
    | mav.EKF_VELOCITY_VERT
    | mav.EKF_POS_HORIZ_REL
    | mav.EKF_POS_HORIZ_ABS
    | mav.EKF_POS_VERT_ABS
    | mav.EKF_PRED_POS_HORIZ_REL
    | mav.EKF_PRED_POS_HORIZ_ABS
)
EARTH_RADIUS_M = 6378137.0


@dataclass(frozen=True)
class SitlConfig:
    """system_id/component_id of the vehicle; ready_s: boot time until the position estimate
    and the GPS fix are ready; home (lat deg, lon deg, alt m AMSL) of the local origin (the
    default is ArduPilot SITL's, CMAC); control_step_s: the autopilot's loop period;
    velocity_gain_rad_per_m_s: tilt per m/s of velocity error for an attitude-flown plant;
    time_constant_s: a velocity plant's time constant (to fly it by attitude);
    hold_gain_1_s: position hold, m/s per m of error."""

    system_id: int = 1
    component_id: int = mav.MAV_COMP_ID_AUTOPILOT1
    ready_s: float = 1.0
    home: tuple[float, float, float] = (-35.363261, 149.165230, 584.0)
    control_step_s: float = 0.01
    velocity_gain_rad_per_m_s: float = 0.3
    time_constant_s: float = 0.4
    hold_gain_1_s: float = 1.0


@dataclass
class SitlStats:
    messages: Counter[str] = field(default_factory=Counter)
    commands: Counter[str] = field(default_factory=Counter)
    ignored_targets: int = 0
    velocity_targets: int = 0
    attitude_targets: int = 0
    target_timeouts: int = 0


class SitlVehicleCore:
    """The vehicle's state and ArduCopter's behaviour (see the module docstring)."""

    def __init__(
        self,
        vehicle: SimVehicle,
        plant_kind: PlantKind,
        config: SitlConfig | None = None,
        now: float = 0.0,
    ) -> None:
        self.vehicle = vehicle
        self.kind = plant_kind
        self.config = config or SitlConfig()
        if vehicle.config.frame_s > self.config.control_step_s + 1e-12:
            # the autopilot's loop gives the vehicle a new input every control step: a vehicle
            # with longer frames would take only every other one
            raise DriverError(
                f"sitl: the vehicle's frame_s ({vehicle.config.frame_s} s) must be at most "
                f"the autopilot's control_step_s ({self.config.control_step_s} s)"
            )
        self.params = dict(DEFAULT_PARAMS)
        self.params["SYSID_THISMAV"] = float(self.config.system_id)
        self.stats = SitlStats()
        self.mode = "STABILIZE"
        self.armed = False
        self._boot_s = now
        self._now = now
        self._phase: Literal["ground", "takeoff", "air"] = "ground"
        self._takeoff_alt_m = 0.0
        self._hold_m = vehicle.state[:3].copy()
        self._armed_on_ground_s = now
        self._velocity_target: tuple[FloatArray, float | None, float | None, float] | None = None
        self._attitude_target: tuple[Rotation | None, float, float] | None = None
        self._accel_h = np.zeros(3)
        self._streams: dict[int, list[float]] = {}  # id -> [interval, next due]
        # fault injection: message ids the vehicle stops sending (a lost position estimate,
        # a mocap bridge that died) while the rest of the link stays alive
        self.muted: set[int] = set()
        self._outbox: list[Message] = []
        self.fence: list[tuple[int, int]] = []  # the last fence uploaded (1e-7 deg)
        self.rc_override: tuple[int, ...] | None = None  # the last RC_CHANNELS_OVERRIDE, 1-8
        self._fence_in: list[tuple[int, int]] | None = None  # one being uploaded
        self._fence_count = 0
        self._next_heartbeat_s = now
        self._ready_announced = False
        self.min_air_clearance_m = math.inf  # while flying, take-off and landing aside
        self.floor_z_m = vehicle.config.floor_z_m or 0.0
        vehicle.motors_on = False

    # -- helpers -------------------------------------------------------------------------------
    @property
    def ready(self) -> bool:
        return self._now - self._boot_s >= self.config.ready_s

    @property
    def airborne(self) -> bool:
        return self.armed and self._phase != "ground"

    def _text(self, text: str, severity: int = mav.MAV_SEVERITY_INFO) -> None:
        self._outbox.append(
            mav.MAVLink_statustext_message(
                severity=severity, text=text.encode()[:50], id=0, chunk_seq=0
            )
        )

    def _ack(self, command: int, result: int) -> None:
        self.stats.commands[f"{command}:{result}"] += 1
        self._outbox.append(
            mav.MAVLink_command_ack_message(
                command=command,
                result=result,
                progress=0,
                result_param2=0,
                target_system=0,
                target_component=0,
            )
        )

    def _set_mode(self, name: str) -> bool:
        if name not in SIMULATED_MODES:
            self._text(f"Mode change to {name} failed: not simulated", mav.MAV_SEVERITY_WARNING)
            return False
        if name != self.mode:
            self.mode = name
            self._next_heartbeat_s = self._now  # announce it now
            self._hold_m = self.vehicle.state[:3].copy()
            self._velocity_target = None
            self._attitude_target = None
        return True

    def _disarm(self, reason: str) -> None:
        if self.armed:
            self.armed = False
            self._next_heartbeat_s = self._now
            self.vehicle.motors_on = False
            self._phase = "ground"
            self._text(f"Disarming motors ({reason})")

    # -- input ---------------------------------------------------------------------------------
    def handle(self, msg: Message, now: float) -> None:
        """One message from a ground station."""
        self.advance_to(now)
        kind = msg.get_type()
        self.stats.messages[kind] += 1
        target = getattr(msg, "target_system", None)
        if target not in (None, 0, self.config.system_id):
            self.stats.ignored_targets += 1
            return
        if kind == "COMMAND_LONG":
            self._command(msg)
        elif kind == "SET_MODE":
            number = int(msg.custom_mode)
            name = mavutil.mode_mapping_acm.get(number, str(number))
            ok = bool(msg.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) and self._set_mode(
                name
            )
            self._ack(
                mav.MAVLINK_MSG_ID_SET_MODE,
                mav.MAV_RESULT_ACCEPTED if ok else mav.MAV_RESULT_DENIED,
            )
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._velocity_setpoint(msg)
        elif kind == "SET_ATTITUDE_TARGET":
            self._attitude_setpoint(msg)
        elif kind == "PARAM_REQUEST_READ":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            names = sorted(self.params)
            if msg.param_index >= 0 and msg.param_index < len(names):
                name = names[msg.param_index]
            if name in self.params:
                self._param_value(name)
        elif kind == "PARAM_REQUEST_LIST":
            for name in sorted(self.params):
                self._param_value(name)
        elif kind == "PARAM_SET":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            if name in self.params and math.isfinite(msg.param_value):
                self.params[name] = float(msg.param_value)
                self._param_value(name)
        elif kind == "RC_CHANNELS_OVERRIDE":  # kept, not flown: no pilot modes here
            self.rc_override = tuple(int(getattr(msg, f"chan{i}_raw")) for i in range(1, 9))
        elif kind == "MISSION_COUNT":
            self._mission_count(msg)
        elif kind == "MISSION_ITEM_INT":
            self._mission_item(msg)
        elif kind == "REQUEST_DATA_STREAM":
            rate = float(msg.req_message_rate)
            for msg_id in STREAMABLE:
                if msg.start_stop and rate > 0:
                    self._streams[msg_id] = [1.0 / rate, now]
                else:
                    self._streams.pop(msg_id, None)

    def _mission_ack(self, mission_type: int, result: int) -> None:
        self._outbox.append(
            mav.MAVLink_mission_ack_message(
                target_system=0,
                target_component=0,
                type=result,
                mission_type=mission_type,
            )
        )

    def _request_item(self, seq: int) -> None:
        self._outbox.append(
            mav.MAVLink_mission_request_int_message(
                target_system=0,
                target_component=0,
                seq=seq,
                mission_type=mav.MAV_MISSION_TYPE_FENCE,
            )
        )

    def _mission_count(self, msg: Message) -> None:
        if msg.mission_type != mav.MAV_MISSION_TYPE_FENCE:
            self._mission_ack(msg.mission_type, mav.MAV_MISSION_UNSUPPORTED)
            return
        self._fence_in, self._fence_count = [], int(msg.count)
        if self._fence_count == 0:  # an empty upload clears the fence
            self.fence, self._fence_in = [], None
            self._mission_ack(msg.mission_type, mav.MAV_MISSION_ACCEPTED)
        else:
            self._request_item(0)

    def _mission_item(self, msg: Message) -> None:
        if msg.mission_type != mav.MAV_MISSION_TYPE_FENCE or self._fence_in is None:
            self._mission_ack(msg.mission_type, mav.MAV_MISSION_DENIED)
            return
        if msg.seq != len(self._fence_in):
            self._mission_ack(msg.mission_type, mav.MAV_MISSION_INVALID_SEQUENCE)
            self._request_item(len(self._fence_in))
            return
        if msg.command != mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION:
            self._fence_in = None
            self._mission_ack(msg.mission_type, mav.MAV_MISSION_UNSUPPORTED)
            return
        self._fence_in.append((int(msg.x), int(msg.y)))
        if len(self._fence_in) < self._fence_count:
            self._request_item(len(self._fence_in))
        else:
            self.fence, self._fence_in = self._fence_in, None
            self._mission_ack(msg.mission_type, mav.MAV_MISSION_ACCEPTED)

    def _param_value(self, name: str) -> None:
        names = sorted(self.params)
        self._outbox.append(
            mav.MAVLink_param_value_message(
                param_id=name.encode(),
                param_value=self.params[name],
                param_type=mav.MAV_PARAM_TYPE_REAL32,
                param_count=len(names),
                param_index=names.index(name),
            )
        )

    def _command(self, msg: Message) -> None:
        c = int(msg.command)
        a = mav.MAV_RESULT_ACCEPTED
        if c == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval_us = int(msg.param1), float(msg.param2)
            if msg_id not in STREAMABLE:
                self._ack(c, mav.MAV_RESULT_UNSUPPORTED)
                return
            if interval_us < 0:
                self._streams.pop(msg_id, None)
            else:
                interval = interval_us / 1e6 if interval_us > 0 else 0.25
                self._streams[msg_id] = [max(interval, 0.005), self._now]
            self._ack(c, a)
        elif c == mav.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(msg.param1)
            if msg_id in STREAMABLE or msg_id == mav.MAVLINK_MSG_ID_HEARTBEAT:
                self._ack(c, a)
                self._outbox.append(self._message(msg_id))
            else:
                self._ack(c, mav.MAV_RESULT_UNSUPPORTED)
        elif c == mav.MAV_CMD_DO_SET_MODE:
            number = int(msg.param2)
            name = mavutil.mode_mapping_acm.get(number, str(number))
            custom = int(msg.param1) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            self._ack(c, a if custom and self._set_mode(name) else mav.MAV_RESULT_DENIED)
        elif c == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 >= 0.5:
                self._ack(c, self._arm())
            elif self.airborne and abs(msg.param2 - 21196.0) > 0.5:
                self._text("Disarm: vehicle is flying", mav.MAV_SEVERITY_WARNING)
                self._ack(c, mav.MAV_RESULT_FAILED)
            else:
                self._disarm("forced" if self.airborne else "command")
                self._ack(c, a)
        elif c == mav.MAV_CMD_NAV_TAKEOFF:
            alt = float(msg.param7)
            if self.mode != "GUIDED" or not self.armed or self._phase != "ground":
                self._text("Takeoff: needs GUIDED, armed, on the ground", mav.MAV_SEVERITY_WARNING)
                self._ack(c, mav.MAV_RESULT_FAILED)
            elif not (0.5 <= alt <= 100.0):
                self._ack(c, mav.MAV_RESULT_DENIED)
            else:
                self._phase = "takeoff"
                self._takeoff_alt_m = alt
                self._hold_m = self.vehicle.state[:3].copy()
                self._ack(c, a)
        elif c == mav.MAV_CMD_NAV_LAND:
            self._ack(c, a if self._set_mode("LAND") else mav.MAV_RESULT_FAILED)
        else:
            self._ack(c, mav.MAV_RESULT_UNSUPPORTED)

    def _arm(self) -> int:
        if self.armed:
            return mav.MAV_RESULT_ACCEPTED
        if self.params["ARMING_CHECK"] != 0:
            if not self.ready:
                self._text("PreArm: EKF3 waiting for GPS config data", mav.MAV_SEVERITY_CRITICAL)
                return mav.MAV_RESULT_FAILED
        if self.mode not in ARMABLE_MODES:
            self._text(f"Arm: Mode not armable ({self.mode})", mav.MAV_SEVERITY_CRITICAL)
            return mav.MAV_RESULT_FAILED
        self.armed = True
        self._next_heartbeat_s = self._now
        self.vehicle.motors_on = True
        self._phase = "ground" if self.vehicle.on_ground else "air"
        self._armed_on_ground_s = self._now
        self._hold_m = self.vehicle.state[:3].copy()
        self._text("Arming motors")
        return mav.MAV_RESULT_ACCEPTED

    def _velocity_setpoint(self, msg: Message) -> None:
        mask = int(msg.type_mask)
        position_used = (mask & 0x7) != 0x7
        velocity_used = (mask & 0x38) == 0
        if position_used or not velocity_used:
            self.stats.ignored_targets += 1  # only velocity targets are simulated
            return
        if self.mode != "GUIDED" or not self.airborne:
            self.stats.ignored_targets += 1
            return
        v_ned = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
        if not np.all(np.isfinite(v_ned)):
            self.stats.ignored_targets += 1
            return
        v = enu_to_ned(v_ned)  # the same map both ways
        frame = int(msg.coordinate_frame)
        if frame in (mav.MAV_FRAME_BODY_NED, mav.MAV_FRAME_BODY_OFFSET_NED):
            # body frame: x forward, y right, z down -> turned by the heading
            v = rotate_z(np.array([v_ned[0], -v_ned[1], -v_ned[2]]), self.vehicle.yaw_rad)
        elif frame not in (mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_LOCAL_OFFSET_NED):
            self.stats.ignored_targets += 1
            return
        yaw_rate = None if mask & 0x800 else -float(msg.yaw_rate)
        yaw = None if mask & 0x400 or not math.isfinite(msg.yaw) else yaw_enu_from_ned(msg.yaw)
        self.stats.velocity_targets += 1
        self._velocity_target = (v, yaw_rate, yaw, self._now)
        self._attitude_target = None

    def _attitude_setpoint(self, msg: Message) -> None:
        if self.mode != "GUIDED" or not self.airborne:
            self.stats.ignored_targets += 1
            return
        q = np.array(msg.q, dtype=float)
        thrust = float(msg.thrust)
        if not (np.all(np.isfinite(q)) and math.isfinite(thrust)):
            self.stats.ignored_targets += 1
            return
        unit = abs(float(np.linalg.norm(q)) - 1.0) < 1e-3
        rot = quaternion_wxyz_to_rotation_enu(q) if unit else None  # not unit: hold position
        self.stats.attitude_targets += 1
        self._attitude_target = (rot, min(1.0, max(0.0, thrust)), self._now)
        self._velocity_target = None

    # -- flight --------------------------------------------------------------------------------
    def advance_to(self, now: float) -> None:
        h = self.config.control_step_s
        while self._now + 1e-12 < now:
            dt = min(h, now - self._now)
            self._control()
            self.vehicle.advance_to(self._now + dt)
            self._now += dt
            self._after_step()
        if not self._ready_announced and self.ready:
            self._ready_announced = True
            self._text("EKF3 IMU0 is using GPS")

    def _hold_velocity(self) -> FloatArray:
        err = self._hold_m - self.vehicle.state[:3]
        v = self.config.hold_gain_1_s * err
        n = float(np.linalg.norm(v))
        return v if n <= 1.0 else v / n

    def _control(self) -> None:
        v = self.vehicle
        if not self.armed:
            return
        yaw_rate = 0.0
        guid_timeout = self.params["GUID_TIMEOUT"]
        attitude: tuple[float, float, float] | None = None  # roll, pitch (FLU, heading), vz
        if self._phase == "ground":
            v_des = np.array([0.0, 0.0, -0.2])  # spinning on the ground, pressed down
        elif self.mode == "LAND":
            v_des = self._hold_velocity()
            v_des[2] = -self.params["LAND_SPEED"] / 100.0
        elif self._phase == "takeoff":
            v_des = self._hold_velocity()
            left = self._takeoff_alt_m - (v.state[2] - self.floor_z_m)
            v_des[2] = min(self.params["WPNAV_SPEED_UP"] / 100.0, 1.5 * max(left, 0.1))
        elif self.mode == "GUIDED" and self._velocity_target is not None:
            target, rate, yaw_t, t = self._velocity_target
            if self._now - t > guid_timeout:
                self._expire()
                v_des = self._hold_velocity()
            else:
                v_des = target.copy()
                if rate is not None:
                    yaw_rate = rate
                elif yaw_t is not None:
                    yaw_rate = _toward(yaw_t, v.yaw_rad)
                elif self.params["WP_YAW_BEHAVIOR"] != 0.0:
                    speed = float(np.hypot(target[0], target[1]))
                    if speed > LOOK_AHEAD_MIN_SPEED_M_S:  # nose toward the velocity
                        yaw_rate = _toward(math.atan2(target[1], target[0]), v.yaw_rad)
        elif self.mode == "GUIDED" and self._attitude_target is not None:
            rot, thrust, t = self._attitude_target
            if self._now - t > guid_timeout:
                self._expire()
                v_des = self._hold_velocity()
            elif rot is None:
                v_des = self._hold_velocity()
            else:
                yaw_t, pitch_t, roll_t = rot.as_euler("ZYX")
                yaw_rate = _toward(float(yaw_t), v.yaw_rad)
                climb = self.params["PILOT_SPEED_UP"] / 100.0
                attitude = (float(roll_t), float(pitch_t), (thrust - 0.5) * 2.0 * climb)
                v_des = np.zeros(3)
        else:
            v_des = self._hold_velocity()
        v.command(self._plant_input(v_des, attitude), v.t_s, yaw_rate)

    def _expire(self) -> None:
        self.stats.target_timeouts += 1
        self._velocity_target = None
        self._attitude_target = None
        self._hold_m = self.vehicle.state[:3].copy()

    def _plant_input(
        self, v_des_world: FloatArray, attitude: tuple[float, float, float] | None
    ) -> FloatArray:
        v = self.vehicle
        yaw = v.yaw_rad
        v_h = rotate_z(v.state[3:6], -yaw)
        tilt = math.radians(self.params["ANGLE_MAX"] / 100.0)
        if self.kind == "velocity":
            if attitude is not None:
                roll, pitch, vz = attitude
                a = GRAVITY_M_S2 * np.array([math.tan(pitch), -math.tan(roll), 0.0])
                u = v_h + a * self.config.time_constant_s
                u[2] = vz
            else:
                u = rotate_z(v_des_world, -yaw)
            u = np.clip(u, v.plant.u_min, v.plant.u_max)
            self._accel_h = (u - v_h) / self.config.time_constant_s
            return u
        if attitude is not None:
            roll, pitch, vz = attitude
        else:
            err = rotate_z(v_des_world, -yaw) - v_h
            k = self.config.velocity_gain_rad_per_m_s
            pitch, roll, vz = k * err[0], -k * err[1], float(v_des_world[2])
        u = np.array([vz, max(-tilt, min(tilt, roll)), max(-tilt, min(tilt, pitch))])
        return np.clip(u, v.plant.u_min, v.plant.u_max)

    def _after_step(self) -> None:
        v = self.vehicle
        if not self.armed:
            return
        if self._phase == "air" and self.mode != "LAND":
            c = v.clearance_now()
            if c is not None:
                self.min_air_clearance_m = min(self.min_air_clearance_m, c)
        alt = v.state[2] - self.floor_z_m
        if self._phase == "ground":
            if self._now - self._armed_on_ground_s > self.params["DISARM_DELAY"] > 0:
                self._disarm("auto")
        elif self._phase == "takeoff" and alt >= self._takeoff_alt_m - 0.05:
            self._phase = "air"
            self._hold_m = v.state[:3].copy()
        elif self.mode == "LAND" and v.on_ground:
            self._text("Land complete")
            self._disarm("landed")

    # -- output --------------------------------------------------------------------------------
    def get_timer(self) -> float:
        t = self._next_heartbeat_s
        for _, due in self._streams.values():
            t = min(t, due)
        return t

    def messages_to_send(self, now: float) -> list[Message]:
        """What is due at `now` (advance first): queued replies, heartbeat, streams."""
        out, self._outbox = self._outbox, []
        if now >= self._next_heartbeat_s:
            self._next_heartbeat_s = now + 1.0
            out.append(self._message(mav.MAVLINK_MSG_ID_HEARTBEAT))
        for msg_id, entry in self._streams.items():
            if msg_id in self.muted:
                continue
            if now >= entry[1]:
                entry[1] = max(entry[1] + entry[0], now)
                if entry[1] <= now:
                    entry[1] = now + entry[0]
                out.append(self._message(msg_id))
        return out

    def _attitude(self) -> Rotation:
        v = self.vehicle
        if self.kind == "ardrone":
            q = v.truth().attitude_xyzw
            assert q is not None
            return Rotation.from_quat(q)
        a = self._accel_h if self.armed else np.zeros(3)
        pitch = math.atan2(a[0], GRAVITY_M_S2)
        roll = math.atan2(-a[1], GRAVITY_M_S2)
        return Rotation.from_euler("ZYX", [v.yaw_rad, pitch, roll])

    def _message(self, msg_id: int) -> Message:
        v = self.vehicle
        boot_ms = int((self._now - self._boot_s) * 1000) & 0xFFFFFFFF
        p_ned = enu_to_ned(v.state[:3] - np.array([0.0, 0.0, self.floor_z_m]))
        v_ned = enu_to_ned(v.state[3:6])
        if msg_id == mav.MAVLINK_MSG_ID_HEARTBEAT:
            base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
            if self.mode == "GUIDED":
                base |= mav.MAV_MODE_FLAG_GUIDED_ENABLED
            if self.armed:
                base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
            return mav.MAVLink_heartbeat_message(
                type=mav.MAV_TYPE_QUADROTOR,
                autopilot=mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                base_mode=base,
                custom_mode=MODES[self.mode],
                system_status=mav.MAV_STATE_ACTIVE if self.armed else mav.MAV_STATE_STANDBY,
                mavlink_version=3,
            )
        if msg_id == mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return mav.MAVLink_local_position_ned_message(
                time_boot_ms=boot_ms,
                x=p_ned[0],
                y=p_ned[1],
                z=p_ned[2],
                vx=v_ned[0],
                vy=v_ned[1],
                vz=v_ned[2],
            )
        rot = self._attitude()
        if msg_id == mav.MAVLINK_MSG_ID_ATTITUDE:
            roll, pitch, yaw = attitude_ned_frd(rot)
            return mav.MAVLink_attitude_message(
                time_boot_ms=boot_ms,
                roll=roll,
                pitch=pitch,
                yaw=yaw,
                rollspeed=0.0,
                pitchspeed=0.0,
                yawspeed=0.0,
            )
        if msg_id == mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            q1, q2, q3, q4 = rotation_enu_to_quaternion_wxyz(rot)
            return mav.MAVLink_attitude_quaternion_message(
                time_boot_ms=boot_ms,
                q1=q1,
                q2=q2,
                q3=q3,
                q4=q4,
                rollspeed=0.0,
                pitchspeed=0.0,
                yawspeed=0.0,
                repr_offset_q=[0.0] * 4,
            )
        if msg_id == mav.MAVLINK_MSG_ID_ODOMETRY:
            return mav.MAVLink_odometry_message(
                time_usec=boot_ms * 1000,
                frame_id=mav.MAV_FRAME_LOCAL_NED,
                child_frame_id=mav.MAV_FRAME_BODY_FRD,
                x=p_ned[0],
                y=p_ned[1],
                z=p_ned[2],
                q=rotation_enu_to_quaternion_wxyz(rot),
                vx=float(rot.inv().apply(v.state[3:6])[0]),
                vy=float(-rot.inv().apply(v.state[3:6])[1]),
                vz=float(-rot.inv().apply(v.state[3:6])[2]),
                rollspeed=0.0,
                pitchspeed=0.0,
                yawspeed=0.0,
                pose_covariance=[math.nan] + [0.0] * 20,
                velocity_covariance=[math.nan] + [0.0] * 20,
                reset_counter=0,
                estimator_type=mav.MAV_ESTIMATOR_TYPE_NAIVE,
                quality=100,
            )
        lat0, lon0, alt0 = self.config.home
        lat = lat0 + math.degrees(p_ned[0] / EARTH_RADIUS_M)
        lon = lon0 + math.degrees(p_ned[1] / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        if msg_id == mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            hdg = math.degrees(attitude_ned_frd(rot)[2]) % 360.0
            return mav.MAVLink_global_position_int_message(
                time_boot_ms=boot_ms,
                lat=int(lat * 1e7),
                lon=int(lon * 1e7),
                alt=int((alt0 - p_ned[2]) * 1000),
                relative_alt=int(-p_ned[2] * 1000),
                vx=int(v_ned[0] * 100),
                vy=int(v_ned[1] * 100),
                vz=int(v_ned[2] * 100),
                hdg=int(hdg * 100) % 36000,
            )
        if msg_id == mav.MAVLINK_MSG_ID_GPS_RAW_INT:
            fix = mav.GPS_FIX_TYPE_3D_FIX if self.ready else mav.GPS_FIX_TYPE_NO_FIX
            return mav.MAVLink_gps_raw_int_message(
                time_usec=boot_ms * 1000,
                fix_type=fix,
                lat=int(lat * 1e7),
                lon=int(lon * 1e7),
                alt=int((alt0 - p_ned[2]) * 1000),
                eph=80,
                epv=120,
                vel=int(math.hypot(v_ned[0], v_ned[1]) * 100),
                cog=0,
                satellites_visible=10 if self.ready else 0,
            )
        if msg_id == mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT:
            return mav.MAVLink_ekf_status_report_message(
                flags=EKF_READY if self.ready else mav.EKF_ATTITUDE,
                velocity_variance=0.01,
                pos_horiz_variance=0.01,
                pos_vert_variance=0.01,
                compass_variance=0.01,
                terrain_alt_variance=0.0,
                airspeed_variance=0.0,
            )
        if msg_id == mav.MAVLINK_MSG_ID_SYS_STATUS:
            return mav.MAVLink_sys_status_message(
                onboard_control_sensors_present=0,
                onboard_control_sensors_enabled=0,
                onboard_control_sensors_health=0,
                load=100,
                voltage_battery=12600,
                current_battery=-1,
                battery_remaining=100,
                drop_rate_comm=0,
                errors_comm=0,
                errors_count1=0,
                errors_count2=0,
                errors_count3=0,
                errors_count4=0,
            )
        if msg_id == mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            if not self.armed or self._phase == "ground":
                landed = mav.MAV_LANDED_STATE_ON_GROUND
            elif self._phase == "takeoff":
                landed = mav.MAV_LANDED_STATE_TAKEOFF
            elif self.mode == "LAND":
                landed = mav.MAV_LANDED_STATE_LANDING
            else:
                landed = mav.MAV_LANDED_STATE_IN_AIR
            return mav.MAVLink_extended_sys_state_message(
                vtol_state=mav.MAV_VTOL_STATE_MC, landed_state=landed
            )
        raise ValueError(f"not a streamable message id: {msg_id}")


def _toward(yaw_target: float, yaw: float) -> float:
    """The yaw rate (rad/s, counter-clockwise) that turns yaw toward yaw_target: 2/s of the
    error, at most 1 rad/s."""
    return max(-1.0, min(1.0, 2.0 * math.remainder(yaw_target - yaw, math.tau)))
