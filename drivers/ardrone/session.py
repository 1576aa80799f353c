"""The AR.Drone session as a pure state machine (no sockets, no clock: `now` is passed in).

Feed it navdata with `receive_navdata(data, now)` and call `handle_timer(now)` at or after
`get_timer()`; send what `at_datagrams(now)` and `navdata_datagrams(now)` return to the
drone's AT and navdata ports. It keeps

- one sequence number for every AT command, from 1, +1 per command;
- the latest command (PCMD, or hover) and the REF bits, resent every `command_period_s`
  (30 Hz or faster, as the drone expects);
- watchdog recovery: while navdata shows the com-watchdog bit, AT*COMWDG goes out each tick;
- the config handshake: one AT*CONFIG outstanding (after AT*CONFIG_IDS) until navdata shows
  the command-ack bit, then AT*CTRL=5,0 until the bit clears, then the next; a CONFIG not
  acknowledged in `config_timeout_s` is resent, up to `config_retries` times;
- navdata wake-up (01 00 00 00 to the navdata port) at the start and again after
  `navdata_timeout_s` of silence, when the link counts as lost until navdata returns;
- the mapping of demo navdata to `Telemetry` in the project's frames (ENU world, FLU body).

The filter's input (vertical speed m/s, roll rad, pitch rad, as the AR.Drone model has it)
maps to PCMD through the drone's own limits, which the session sets at connect:
`control:euler_angle_max` (rad), `control:control_vz_max` (mm/s), `control:control_yaw`
(rad/s). Nothing outside this package knows PCMD units.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np

from drivers.ardrone import codec
from drivers.ardrone.codec import CtrlState, Navdata, NavdataError, State
from drivers.errors import DriverError
from drivers.types import FlightState, Telemetry, quaternion_from_euler, rotate_z

FloatArray = np.ndarray

_FLIGHT_STATES = {
    CtrlState.LANDED: FlightState.LANDED,
    CtrlState.FLYING: FlightState.FLYING,
    CtrlState.HOVERING: FlightState.HOVERING,
    CtrlState.TAKING_OFF: FlightState.TAKING_OFF,
    CtrlState.LANDING: FlightState.LANDING,
    CtrlState.GOTO_FIX: FlightState.FLYING,
    CtrlState.LOOPING: FlightState.FLYING,
}


@dataclass(frozen=True)
class SessionConfig:
    """Limits the session gives the drone at connect, and its timers.

    euler_angle_max_rad: the tilt a full roll/pitch stick asks for (the drone allows up to
    0.52); vz_max_m_s: the climb rate of full gaz; yaw_rate_max_rad_s: the turn rate of full
    yaw; navdata_demo: demo navdata at about 15 Hz (True) or full navdata at about 200 Hz.
    The ids go in AT*CONFIG_IDS before each AT*CONFIG ("00000000": the default config).
    """

    euler_angle_max_rad: float = 0.35
    vz_max_m_s: float = 0.7
    yaw_rate_max_rad_s: float = 1.0
    navdata_demo: bool = True
    command_period_s: float = 0.03
    navdata_timeout_s: float = 1.0
    config_timeout_s: float = 1.0
    config_retries: int = 5
    emergency_refs: int = 5
    session_id: str = "00000000"
    profile_id: str = "00000000"
    application_id: str = "00000000"

    def __post_init__(self) -> None:
        if not (0 < self.euler_angle_max_rad <= 0.52):
            raise DriverError(
                f"ardrone: euler_angle_max_rad must be in (0, 0.52], got {self.euler_angle_max_rad}"
            )
        if not (0 < self.vz_max_m_s <= 2.0):
            raise DriverError(f"ardrone: vz_max_m_s must be in (0, 2], got {self.vz_max_m_s}")
        if not (0 < self.yaw_rate_max_rad_s <= 6.11):
            raise DriverError(
                f"ardrone: yaw_rate_max_rad_s must be in (0, 6.11], got {self.yaw_rate_max_rad_s}"
            )
        if not (0 < self.command_period_s <= 1 / 30):
            raise DriverError(
                f"ardrone: command_period_s must be in (0, 1/30] (30 Hz or faster), "
                f"got {self.command_period_s}"
            )

    def startup_config(self) -> list[tuple[str, str]]:
        """The keys set at connect, in order."""
        return [
            ("general:navdata_demo", "TRUE" if self.navdata_demo else "FALSE"),
            ("control:euler_angle_max", f"{self.euler_angle_max_rad:.6f}"),
            ("control:control_vz_max", f"{self.vz_max_m_s * 1000:.6f}"),
            ("control:control_yaw", f"{self.yaw_rate_max_rad_s:.6f}"),
        ]


def pcmd_values(
    u: FloatArray, yaw_rate_rad_s: float, config: SessionConfig
) -> tuple[float, float, float, float]:
    """(roll, pitch, gaz, yaw) in [-1, 1] for the model input u = (vz m/s, roll rad, pitch
    rad) (roll > 0 banks right, pitch > 0 noses down) and a counter-clockwise yaw rate."""
    vz, roll, pitch = (float(v) for v in u)

    def unit(v: float) -> float:
        return min(1.0, max(-1.0, v))

    return (
        unit(roll / config.euler_angle_max_rad),
        unit(-pitch / config.euler_angle_max_rad),
        unit(vz / config.vz_max_m_s),
        unit(-yaw_rate_rad_s / config.yaw_rate_max_rad_s),
    )


def telemetry_from_navdata(nav: Navdata, t_s: float) -> Telemetry:
    """Navdata as the estimator takes it: FLU/ENU attitude, velocity turned into the world
    frame by the yaw, altitude, flight state, battery. The drone's heading (psi, clockwise)
    becomes a counter-clockwise yaw; its zero is wherever the drone's is."""
    emergency = bool(nav.state & State.EMERGENCY)
    demo = nav.demo
    if demo is None:
        state = (
            FlightState.EMERGENCY
            if emergency
            else (FlightState.FLYING if nav.state & State.FLYING else FlightState.UNKNOWN)
        )
        return Telemetry(t_s=t_s, flight_state=state)
    if emergency:
        state = FlightState.EMERGENCY
    else:
        try:
            state = _FLIGHT_STATES.get(CtrlState(demo.major), FlightState.UNKNOWN)
        except ValueError:
            state = FlightState.UNKNOWN
    mdeg = math.pi / 180_000.0
    roll = demo.phi_mdeg * mdeg  # right wing down is positive in FLU too
    pitch = -demo.theta_mdeg * mdeg  # FLU: nose down is positive
    yaw = math.remainder(-demo.psi_mdeg * mdeg, math.tau)
    v_body = np.array([demo.vx_mm_s, -demo.vy_mm_s, -demo.vz_mm_s]) / 1000.0
    values = (roll, pitch, yaw, *v_body)
    if not all(math.isfinite(v) for v in values):
        return Telemetry(t_s=t_s, flight_state=state, battery_pct=float(demo.battery_pct))
    return Telemetry(
        t_s=t_s,
        flight_state=state,
        velocity_m_s=rotate_z(v_body, yaw),
        velocity_t_s=t_s,
        attitude_xyzw=quaternion_from_euler(roll, pitch, yaw),
        yaw_rad=yaw,
        altitude_m=demo.altitude_mm / 1000.0,
        battery_pct=float(demo.battery_pct),
    )


@dataclass
class SessionStats:
    """Counts since the start: navdata received, decoded, dropped by reason; AT commands."""

    navdata_received: int = 0
    navdata_decoded: int = 0
    navdata_dropped: Counter[str] = field(default_factory=Counter)
    at_commands: int = 0
    watchdog_trips: int = 0
    link_losses: int = 0
    configs_acked: int = 0
    configs_failed: list[str] = field(default_factory=list)


class ArDroneSession:
    """The protocol state of one connection to one drone (see the module docstring)."""

    def __init__(self, config: SessionConfig | None = None, now: float = 0.0) -> None:
        self.config = config or SessionConfig()
        self.stats = SessionStats()
        self._seq = 0
        self._takeoff = False
        self._emergency_left = 0
        self._emergency_requests = 0
        self._last_ref_emergency = False
        self._pcmd: tuple[float, float, float, float] | None = None  # None: hover
        self._next_tick = now
        self._navdata: Navdata | None = None
        self._last_navdata_s: float | None = None
        self._wakeup_due = True
        self._next_wakeup_s = now
        self.link_up = False
        self._config_queue: deque[tuple[str, str]] = deque(self.config.startup_config())
        self._config_sent: tuple[str, str] | None = None
        self._config_sent_s = 0.0
        self._config_tries = 0
        self._config_acked = False  # the ack of the outstanding CONFIG came; clearing it
        self._watchdog = False
        self._ack = False
        self._ftrim = False
        self.telemetry: Telemetry | None = None

    # -- commands ----------------------------------------------------------------------------
    def _next_seq(self) -> int:
        self._seq += 1
        self.stats.at_commands += 1
        return self._seq

    def set_input(self, u: FloatArray, yaw_rate_rad_s: float = 0.0) -> None:
        """Stream PCMD for the model input u (vz m/s, roll rad, pitch rad) from now on."""
        arr = np.asarray(u, dtype=float)
        if arr.shape != (3,) or not np.all(np.isfinite(arr)) or not math.isfinite(yaw_rate_rad_s):
            raise DriverError(f"ardrone: input must be 3 finite numbers, got {u!r}")
        self._pcmd = pcmd_values(arr, yaw_rate_rad_s, self.config)

    def hover(self) -> None:
        """Stream hover (PCMD with the progressive flag clear) from now on."""
        self._pcmd = None

    def takeoff(self) -> None:
        self._takeoff = True

    def land(self) -> None:
        self._takeoff = False
        self._pcmd = None

    def emergency(self) -> None:
        """Toggle the emergency state: motors off when flying, reset when in emergency."""
        self._emergency_requests += 1  # the drone toggles on a rising edge: one burst each
        self._takeoff = False
        self._pcmd = None

    def flat_trim(self) -> None:
        """AT*FTRIM, on the ground only."""
        if self.telemetry is not None and self.telemetry.flight_state.airborne:
            raise DriverError("ardrone: flat trim only on the ground")
        self._ftrim = True

    def configure(self, key: str, value: str) -> None:
        """Queue AT*CONFIG key=value (sent one at a time, each acknowledged)."""
        self._config_queue.append((key, value))

    @property
    def config_pending(self) -> int:
        return len(self._config_queue) + (self._config_sent is not None)

    @property
    def navdata(self) -> Navdata | None:
        return self._navdata

    @property
    def sequence(self) -> int:
        """The last sequence number used."""
        return self._seq

    # -- input ---------------------------------------------------------------------------------
    def receive_navdata(self, data: bytes, now: float) -> Navdata | None:
        """Decode one navdata datagram; a bad one is counted by reason and dropped (None)."""
        self.stats.navdata_received += 1
        try:
            nav = codec.decode_navdata(data)
        except NavdataError as exc:
            reason = str(exc).split(":")[0]
            self.stats.navdata_dropped[reason] += 1
            return None
        self.stats.navdata_decoded += 1
        self._navdata = nav
        self._last_navdata_s = now
        self.link_up = True
        self._wakeup_due = False
        if nav.state & State.COM_WATCHDOG and not self._watchdog:
            self.stats.watchdog_trips += 1
        self._watchdog = bool(nav.state & State.COM_WATCHDOG)
        ack = bool(nav.state & State.COMMAND_ACK)
        self._ack = ack
        if self._config_sent is not None and ack and now > self._config_sent_s:
            if not self._config_acked:
                self.stats.configs_acked += 1
            self._config_acked = True
        elif self._config_acked and not ack:
            self._config_sent = None  # ack cleared: the next CONFIG may go
            self._config_acked = False
        self.telemetry = telemetry_from_navdata(nav, now)
        return nav

    # -- timer ---------------------------------------------------------------------------------
    def get_timer(self) -> float:
        wake = self._next_wakeup_s if not self.link_up else math.inf
        return min(self._next_tick, wake)

    def handle_timer(self, now: float) -> None:
        """Advance the timers: link loss and wake-up."""
        if self.link_up and self._last_navdata_s is not None:
            if now - self._last_navdata_s > self.config.navdata_timeout_s:
                self.link_up = False
                self.stats.link_losses += 1
                self._wakeup_due = True
                self._next_wakeup_s = now
        elif not self.link_up and now >= self._next_wakeup_s:
            self._wakeup_due = True

    def navdata_datagrams(self, now: float) -> list[bytes]:
        """The wake-up datagram when navdata is due to be (re)started."""
        if self._wakeup_due and now >= self._next_wakeup_s:
            self._wakeup_due = False
            self._next_wakeup_s = now + self.config.navdata_timeout_s
            return [codec.NAVDATA_WAKEUP]
        return []

    def at_datagrams(self, now: float) -> list[bytes]:
        """The AT commands due at `now` (empty before the next tick), in datagrams."""
        if now < self._next_tick:
            return []
        period = self.config.command_period_s
        self._next_tick += period
        if self._next_tick <= now:  # late (a stalled loop): no burst to catch up
            self._next_tick = now + period
        cmds: list[bytes] = []
        if self._ftrim:
            cmds.append(codec.at_ftrim(self._next_seq()))
            self._ftrim = False
        if self._watchdog:
            cmds.append(codec.at_comwdg(self._next_seq()))
        cmds.extend(self._config_commands(now))
        if self._emergency_left == 0 and self._emergency_requests and not self._last_ref_emergency:
            self._emergency_requests -= 1
            self._emergency_left = self.config.emergency_refs
        emergency = self._emergency_left > 0
        if emergency:
            self._emergency_left -= 1
        self._last_ref_emergency = emergency
        cmds.append(codec.at_ref(self._next_seq(), takeoff=self._takeoff, emergency=emergency))
        if self._pcmd is None:
            cmds.append(codec.at_hover(self._next_seq()))
        else:
            cmds.append(codec.at_pcmd(self._next_seq(), *self._pcmd))
        return codec.pack_datagrams(cmds)

    def _config_commands(self, now: float) -> list[bytes]:
        cfg = self.config
        if self._config_sent is not None:
            if self._config_acked:
                return [codec.at_ctrl(self._next_seq(), codec.CTRL_ACK, 0)]
            if now - self._config_sent_s < cfg.config_timeout_s:
                return []
            if self._config_tries >= cfg.config_retries:
                key, _ = self._config_sent
                self.stats.configs_failed.append(key)
                self._config_sent = None
            else:
                return self._send_config(self._config_sent, now)
        if not self._config_queue or not self.link_up:
            return []
        if self._ack:  # an old acknowledgement still shows: clear it first
            return [codec.at_ctrl(self._next_seq(), codec.CTRL_ACK, 0)]
        self._config_tries = 0
        return self._send_config(self._config_queue.popleft(), now)

    def _send_config(self, item: tuple[str, str], now: float) -> list[bytes]:
        cfg = self.config
        self._config_sent = item
        self._config_sent_s = now
        self._config_tries += 1
        ids = codec.at_config_ids(
            self._next_seq(), cfg.session_id, cfg.profile_id, cfg.application_id
        )
        return [ids, codec.at_config(self._next_seq(), *item)]
