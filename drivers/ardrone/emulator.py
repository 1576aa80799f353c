"""A pretend AR.Drone 2.0: the drone's side of the AT/navdata protocol over a simulated vehicle.

`ArDroneEmulatorCore` is pure (bytes and `now` in, bytes out). It parses AT commands as the
drone does: a command whose sequence number is not above the last is ignored, except 1, which
resets the counter; REF bit 9 takes off (held; also during a landing) or lands (cleared), bit 8
toggles the emergency state on its rising edge; PCMD with flag bit 0 flies, flag 0 hovers;
FTRIM counts on the ground only; CONFIG sets a key and raises the command-ack bit, CTRL 5
clears it; COMWDG clears the com watchdog, which trips after `watchdog_s` without a command
(the drone then hovers and ignores PCMD until COMWDG). Navdata starts when anything reaches the
navdata port: 24-byte bootstrap packets until `general:navdata_demo` is set, then demo navdata
at 15 Hz (TRUE) or full navdata (the demo and time options) at 200 Hz (FALSE), each with its
checksum.

The vehicle is a `drivers.sim.SimVehicle` whose plant takes the AR.Drone model's input
(vertical speed m/s, roll rad, pitch rad; positive roll banks right, positive pitch noses
down): PCMD values are scaled by `control:euler_angle_max`, `control:control_vz_max` and
`control:control_yaw` as the drone scales them. In hover (PCMD flag 0, or no PCMD) it brakes to
a stop, as the drone's own hover mode does with its camera.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from drivers.ardrone import codec
from drivers.ardrone.codec import AtCommand, CtrlState, Demo, State
from drivers.sim.core import SimVehicle
from drivers.types import rotate_z

FloatArray = np.ndarray
ALWAYS_ON = (
    State.ALTITUDE_CONTROL
    | State.CAMERA_READY
    | State.PIC_VERSION
    | State.ATCODEC_THREAD_ON
    | State.NAVDATA_THREAD_ON
    | State.VIDEO_THREAD_ON
    | State.ACQ_THREAD_ON
)
DEFAULT_CONFIG = {
    "general:navdata_demo": "FALSE",
    "control:euler_angle_max": "0.2094",
    "control:control_vz_max": "700",
    "control:control_yaw": "1.75",
    "control:altitude_max": "3000",
}
# key: (low, high) for the numeric keys the emulator checks
_RANGES = {
    "control:euler_angle_max": (0.0, 0.52),
    "control:control_vz_max": (200.0, 2000.0),
    "control:control_yaw": (0.7, 6.11),
    "control:altitude_max": (500.0, 100000.0),
}


@dataclass(frozen=True)
class EmulatorConfig:
    """watchdog_s: silence before the com watchdog trips; takeoff_altitude_m: where a take-off
    ends; climb/descent speeds of take-off and landing; battery drain while flying;
    navdata periods; hover_gain_1_s: how hard hover brakes (tilt per m/s, over g)."""

    watchdog_s: float = 2.0
    takeoff_altitude_m: float = 0.8
    takeoff_climb_m_s: float = 0.7
    landing_descent_m_s: float = 0.5
    battery_drain_pct_s: float = 1.0 / 60.0
    demo_period_s: float = 1.0 / 15.0
    full_period_s: float = 1.0 / 200.0
    hover_gain_1_s: float = 2.0


@dataclass
class EmulatorStats:
    at_datagrams: int = 0
    at_commands: int = 0
    at_dropped: Counter[str] = field(default_factory=Counter)
    stale_sequence: int = 0
    sequence_resets: int = 0
    pcmd: int = 0
    ftrims: int = 0
    configs: int = 0
    configs_rejected: list[str] = field(default_factory=list)
    watchdog_trips: int = 0
    emergencies: int = 0
    navdata_sent: int = 0
    min_flying_clearance_m: float = math.inf


class ArDroneEmulatorCore:
    """The drone's protocol state and flight modes over a SimVehicle (see module docstring)."""

    def __init__(
        self, vehicle: SimVehicle, config: EmulatorConfig | None = None, now: float = 0.0
    ) -> None:
        self.vehicle = vehicle
        self.config = config or EmulatorConfig()
        self.stats = EmulatorStats()
        self.settings: dict[str, str] = dict(DEFAULT_CONFIG)
        self.config_ids: tuple[str, ...] = ()
        self._last_seq = 0
        self._last_command_s = now
        self.state = State(0)
        self.ctrl = CtrlState.LANDED
        self.transitions: list[tuple[float, str]] = [(now, self.ctrl.name)]
        self.vehicle.motors_on = False
        self._ref_emergency = False
        self._pcmd: tuple[float, float, float, float] | None = None
        self.navdata_active = False
        self._bootstrap = True
        self._nav_seq = 0
        self._next_nav_s = now
        self.battery_pct = 100.0
        self._now = now
        self._outage_until_s = -math.inf

    def _set_ctrl(self, ctrl: CtrlState) -> None:
        if ctrl != self.ctrl:
            self.ctrl = ctrl
            self.transitions.append((self._now, ctrl.name))
            del self.transitions[:-100]  # the last 100 are kept

    def link_outage(self, until_s: float) -> None:
        """Lose every AT datagram until `until_s`, as a Wi-Fi dropout would."""
        self._outage_until_s = until_s

    # -- settings ------------------------------------------------------------------------------
    def _float(self, key: str) -> float:
        return float(self.settings[key])

    @property
    def navdata_demo(self) -> bool:
        return self.settings["general:navdata_demo"].upper() == "TRUE"

    # -- AT input ------------------------------------------------------------------------------
    def receive_at(self, data: bytes, now: float) -> None:
        """One AT datagram: each command is applied or counted as dropped with its reason."""
        self.advance_to(now)
        if now < self._outage_until_s:
            self.stats.at_dropped["link outage"] += 1
            return
        self.stats.at_datagrams += 1
        commands, errors = codec.parse_at(data)
        for e in errors:
            self.stats.at_dropped[e.split(":")[0]] += 1
        for c in commands:
            if c.seq == 1:
                self._last_seq = 1
                self.stats.sequence_resets += 1
            elif c.seq <= self._last_seq:
                self.stats.stale_sequence += 1
                continue
            else:
                self._last_seq = c.seq
            self.stats.at_commands += 1
            self._last_command_s = now
            try:
                self._apply(c)
            except (codec.AtError, ValueError) as exc:
                self.stats.at_dropped[f"AT*{c.name}: {exc}".split(":")[0]] += 1

    def _apply(self, c: AtCommand) -> None:
        name = c.name
        if name == "REF":
            (value,) = c.ints(1)
            self._ref(value)
        elif name == "PCMD":
            flag, *vals = c.ints(5)
            self.stats.pcmd += 1
            if self.state & State.COM_WATCHDOG:
                return  # the drone hovers until the watchdog is reset
            if flag & codec.PCMD_PROGRESSIVE:
                values = tuple(codec.bits_float(v) for v in vals)
                if not all(math.isfinite(v) and -1.0 <= v <= 1.0 for v in values):
                    raise ValueError(f"PCMD values out of [-1, 1]: {values}")
                self._pcmd = (values[0], values[1], values[2], values[3])
            else:
                self._pcmd = None
        elif name == "FTRIM":
            if self.ctrl == CtrlState.LANDED:
                self.stats.ftrims += 1
        elif name == "CONFIG":
            if len(c.args) != 2:
                raise ValueError(f"CONFIG needs key and value, got {len(c.args)} arguments")
            self._config(c.args[0], c.args[1])
        elif name == "CONFIG_IDS":
            self.config_ids = c.args
        elif name == "CTRL":
            (mode,) = c.ints(1)
            if mode == codec.CTRL_ACK:
                self.state &= ~State.COMMAND_ACK
        elif name == "COMWDG":
            self.state &= ~State.COM_WATCHDOG
        else:
            raise ValueError(f"unknown command {name}")

    def _config(self, key: str, value: str) -> None:
        self.stats.configs += 1
        if key in _RANGES:
            lo, hi = _RANGES[key]
            try:
                v = float(value)
            except ValueError:
                v = math.nan
            if not (lo <= v <= hi):
                self.stats.configs_rejected.append(key)
                return
        elif key == "general:navdata_demo":
            if value.upper() not in ("TRUE", "FALSE"):
                self.stats.configs_rejected.append(key)
                return
            self._bootstrap = False
        self.settings[key] = value
        self.state |= State.COMMAND_ACK

    def _ref(self, value: int) -> None:
        emergency = bool(value & codec.REF_EMERGENCY)
        if emergency and not self._ref_emergency:  # rising edge: toggle
            if self.state & State.EMERGENCY:
                self.state &= ~State.EMERGENCY
            else:
                self.state |= State.EMERGENCY
                self.stats.emergencies += 1
                self.vehicle.motors_on = False
                self._set_ctrl(CtrlState.LANDED)
        self._ref_emergency = emergency
        if self.state & State.EMERGENCY:
            return
        takeoff = bool(value & codec.REF_TAKEOFF)
        if takeoff and (
            (self.ctrl == CtrlState.LANDED and self.vehicle.on_ground)
            or self.ctrl == CtrlState.LANDING  # taken back up: climb to take-off height
        ):
            self._set_ctrl(CtrlState.TAKING_OFF)
            self.vehicle.motors_on = True
        elif not takeoff and self.ctrl in (
            CtrlState.TAKING_OFF,
            CtrlState.FLYING,
            CtrlState.HOVERING,
        ):
            self._set_ctrl(CtrlState.LANDING)

    def receive_navdata_request(self, data: bytes, now: float) -> None:
        """Anything on the navdata port starts navdata (bootstrap until configured)."""
        self.advance_to(now)
        if not self.navdata_active:
            self.navdata_active = True
            self._next_nav_s = now

    # -- time ----------------------------------------------------------------------------------
    def advance_to(self, now: float) -> None:
        """The flight modes and the vehicle up to `now`."""
        if now <= self._now:
            return
        dt = now - self._now
        self._now = now
        cfg = self.config
        if now - self._last_command_s > cfg.watchdog_s and not self.state & State.COM_WATCHDOG:
            self.state |= State.COM_WATCHDOG
            self.stats.watchdog_trips += 1
            self._pcmd = None
        v = self.vehicle
        airborne = self.ctrl in (
            CtrlState.TAKING_OFF,
            CtrlState.FLYING,
            CtrlState.HOVERING,
            CtrlState.LANDING,
        )
        if airborne:
            self.battery_pct = max(0.0, self.battery_pct - cfg.battery_drain_pct_s * dt)
        if self.ctrl == CtrlState.TAKING_OFF:
            # a frame at a time up to the take-off height: a long interval (the emulator's
            # process stalled: a cold compile, a loaded machine) must not carry the climb on
            # past it, as a real AR.Drone stops there whatever the ground station's timing
            # (a 2 s stall once took the vehicle 1.5 m higher, toward the lab's ceiling)
            while self.ctrl == CtrlState.TAKING_OFF and v.t_s + v.config.frame_s <= now + 1e-9:
                v.command(self._input(), v.t_s, self._yaw_rate())
                v.advance_to(v.t_s + v.config.frame_s)
                if v.state[2] - (v.config.floor_z_m or 0.0) >= cfg.takeoff_altitude_m:
                    self._set_ctrl(CtrlState.HOVERING)
                    self._pcmd = None
        v.command(self._input(), v.t_s, self._yaw_rate())
        v.advance_to(now)
        if self.ctrl in (CtrlState.FLYING, CtrlState.HOVERING):
            clearance = v.clearance_now()
            if clearance is not None:
                self.stats.min_flying_clearance_m = min(
                    self.stats.min_flying_clearance_m, clearance
                )
        altitude = v.state[2] - (v.config.floor_z_m or 0.0)
        if self.ctrl == CtrlState.TAKING_OFF and altitude >= cfg.takeoff_altitude_m:
            self._set_ctrl(CtrlState.HOVERING)
            self._pcmd = None
        elif self.ctrl in (CtrlState.FLYING, CtrlState.HOVERING):
            self._set_ctrl(CtrlState.HOVERING if self._pcmd is None else CtrlState.FLYING)
        elif self.ctrl == CtrlState.LANDING and v.on_ground:
            self._set_ctrl(CtrlState.LANDED)
            v.motors_on = False
            self._pcmd = None

    def _brake(self) -> tuple[float, float]:
        """Roll and pitch (model signs) that bring the horizontal velocity to zero."""
        v_h = rotate_z(self.vehicle.state[3:6], -self.vehicle.yaw_rad)
        tilt = self._float("control:euler_angle_max")
        k = self.config.hover_gain_1_s / 9.81
        pitch = float(np.clip(-k * v_h[0], -tilt, tilt))
        roll = float(np.clip(k * v_h[1], -tilt, tilt))
        return roll, pitch

    def _input(self) -> FloatArray:
        if self.ctrl == CtrlState.TAKING_OFF:
            return np.array([self.config.takeoff_climb_m_s, *self._brake()])
        if self.ctrl == CtrlState.LANDING:
            return np.array([-self.config.landing_descent_m_s, *self._brake()])
        if self.ctrl in (CtrlState.FLYING, CtrlState.HOVERING) and self._pcmd is not None:
            roll, pitch, gaz, _ = self._pcmd
            tilt = self._float("control:euler_angle_max")
            vz = gaz * self._float("control:control_vz_max") / 1000.0
            return np.array([vz, roll * tilt, -pitch * tilt])
        return np.array([0.0, *self._brake()])

    def _yaw_rate(self) -> float:
        if self.ctrl in (CtrlState.FLYING, CtrlState.HOVERING) and self._pcmd is not None:
            return -self._pcmd[3] * self._float("control:control_yaw")
        return 0.0

    # -- navdata out -----------------------------------------------------------------------------
    def get_timer(self) -> float:
        return self._next_nav_s if self.navdata_active else self._now + 0.05

    def navdata_to_send(self, now: float) -> list[bytes]:
        """The navdata packets due at `now` (advance first)."""
        if not self.navdata_active or now < self._next_nav_s:
            return []
        fast = not self._bootstrap and not self.navdata_demo
        period = self.config.full_period_s if fast else self.config.demo_period_s
        self._next_nav_s += period
        if self._next_nav_s <= now:
            self._next_nav_s = now + period
        self._nav_seq += 1
        self.stats.navdata_sent += 1
        return [self.packet(now)]

    def packet(self, now: float) -> bytes:
        """The navdata packet describing the drone now."""
        state = self.state | ALWAYS_ON
        if self.ctrl in (CtrlState.FLYING, CtrlState.HOVERING, CtrlState.LANDING) or (
            self.ctrl == CtrlState.TAKING_OFF
        ):
            state |= State.FLYING
        if self.battery_pct < 20.0:
            state |= State.BATTERY_LOW
        if self._bootstrap:
            return codec.encode_navdata(int(state | State.NAVDATA_BOOTSTRAP), self._nav_seq)
        if self.navdata_demo:
            state |= State.NAVDATA_DEMO
        demo = self.demo()
        options = () if self.navdata_demo else ((codec.TIME_TAG, codec.time_option(now)),)
        return codec.encode_navdata(int(state), self._nav_seq, 0, demo, options)

    def demo(self) -> Demo:
        v = self.vehicle
        x = v.state
        yaw = v.yaw_rad
        if len(x) >= 9:
            _, pitch, roll = Rotation.from_rotvec(x[6:9]).as_euler("ZYX")
        else:
            pitch = roll = 0.0
        v_h = rotate_z(x[3:6], -yaw)
        mdeg = 180_000.0 / math.pi
        altitude = x[2] - (v.config.floor_z_m or 0.0)
        return Demo(
            ctrl_state=int(self.ctrl) << 16,
            battery_pct=int(self.battery_pct),
            theta_mdeg=float(-pitch * mdeg),
            phi_mdeg=float(roll * mdeg),
            psi_mdeg=float(-yaw * mdeg),
            altitude_mm=round(altitude * 1000.0),
            vx_mm_s=float(v_h[0] * 1000.0),
            vy_mm_s=float(-v_h[1] * 1000.0),
            vz_mm_s=float(-v_h[2] * 1000.0),
        )
