"""The MAVLink driver: the session core over a UDP or TCP link.

URI: ``mavlink:LINK[?key=FILE&control=velocity|attitude&sysid=255&takeoff_m=1.0]``, where LINK
is a pymavlink connection string: ``udpin:0.0.0.0:14550`` (listen, as a GCS usually does),
``udpout:HOST:PORT``, ``tcp:HOST:PORT`` (ArduPilot SITL: ``tcp:127.0.0.1:5760``) or a
serial device ``/dev/ttyUSB0,57600``. ``key``
names a signing key file (64 hex digits, or a passphrase hashed with SHA-256 as MAVProxy does):
every message we send is signed, and unsigned or wrongly signed messages are rejected and
counted. ``control`` picks the filter's input: ``velocity`` (default) takes the velocity model's
input, a velocity setpoint (forward, left, up; m/s) in the heading frame, sent as
SET_POSITION_TARGET_LOCAL_NED with type_mask 2503 and the heading to hold (type_mask 1479 and
the yaw rate while the yaw stick is off centre); ``attitude`` takes the AR.Drone model's
input (vertical speed m/s, roll rad, pitch rad) and sends SET_ATTITUDE_TARGET (type_mask 7,
a unit quaternion holding the current heading, thrust 0.5 + vz / (2 PILOT_SPEED_UP)).
NED/FRD is converted to ENU/FLU in this package only.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import parse_qs

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav
from scipy.spatial.transform import Rotation

from drivers.aio import stop_task, wait_for_telemetry
from drivers.base import VehicleDriver
from drivers.errors import CommandRejected, DriverError, LinkLost, UriError
from drivers.mavlink.codec import (
    MavCodec,
    enu_to_ned,
    load_key,
    rotation_enu_to_quaternion_wxyz,
    yaw_ned_from_enu,
)
from drivers.mavlink.session import (
    FORCE_DISARM,
    CommandResult,
    Event,
    FenceUploaded,
    MavlinkConfig,
    MavlinkSession,
    ParamValue,
    SessionStats,
    StatusText,
    VehicleLost,
    command_name,
    set_mode_params,
)
from drivers.mavlink.transport import Endpoint, Link, parse_endpoint
from drivers.types import Telemetry, rotate_z

FloatArray = np.ndarray


@dataclass(frozen=True)
class MavlinkAddress:
    endpoint: Endpoint
    key_file: Path | None = None
    control: str = "velocity"
    system_id: int = 255
    takeoff_m: float = 1.0


def parse_uri(uri: str) -> MavlinkAddress:
    """The parts of a ``mavlink:`` URI (pure; see the module docstring)."""
    if not uri.startswith("mavlink:"):
        raise UriError(f"{uri}: not a mavlink: URI")
    body, _, query_text = uri[len("mavlink:") :].partition("?")
    endpoint = parse_endpoint(body)
    query = parse_qs(query_text, keep_blank_values=True)
    known = {"key", "control", "sysid", "takeoff_m"}
    unknown = sorted(set(query) - known)
    if unknown:
        raise UriError(
            f"{uri}: unknown parameter {unknown[0]!r}; known: {', '.join(sorted(known))}"
        )
    control = query.get("control", ["velocity"])[-1]
    if control not in ("velocity", "attitude"):
        raise UriError(f"{uri}: control must be velocity or attitude, got {control!r}")
    try:
        sysid = int(query.get("sysid", ["255"])[-1])
        takeoff = float(query.get("takeoff_m", ["1.0"])[-1])
    except ValueError as exc:
        raise UriError(f"{uri}: {exc}") from None
    if not 1 <= sysid <= 255:
        raise UriError(f"{uri}: sysid must be in 1-255, got {sysid}")
    if not (0.5 <= takeoff <= 50.0):
        raise UriError(f"{uri}: takeoff_m must be in [0.5, 50], got {takeoff}")
    key = query.get("key", [None])[-1]
    return MavlinkAddress(endpoint, Path(key) if key else None, control, sysid, takeoff)


class MavlinkDriver(VehicleDriver):
    """A MAVLink vehicle (ArduCopter's semantics; see the module docstring)."""

    scheme = "mavlink"

    def __init__(
        self,
        address: MavlinkAddress,
        config: MavlinkConfig | None = None,
        *,
        max_speed_xy_m_s: float = 2.0,
        max_speed_z_m_s: float = 1.0,
        max_tilt_rad: float = 0.35,
        climb_rate_full_thrust_m_s: float = 2.5,
        open_timeout_s: float = 5.0,
        command_timeout_s: float = 0.5,
        maneuver_timeout_s: float = 30.0,
    ) -> None:
        self.address = address
        self.config = config or MavlinkConfig(system_id=address.system_id)
        self.key = load_key(address.key_file) if address.key_file is not None else None
        if address.control == "velocity":
            self.input_names = ("vx_cmd_m_s", "vy_cmd_m_s", "vz_cmd_m_s")
            self.u_max = np.array([max_speed_xy_m_s, max_speed_xy_m_s, max_speed_z_m_s])
        else:
            self.input_names = ("vz_cmd_m_s", "roll_rad", "pitch_rad")
            self.u_max = np.array([max_speed_z_m_s, max_tilt_rad, max_tilt_rad])
        self.u_min = -self.u_max
        self.climb_rate_full_thrust_m_s = climb_rate_full_thrust_m_s
        self.open_timeout_s = open_timeout_s
        self.command_timeout_s = command_timeout_s
        self.maneuver_timeout_s = maneuver_timeout_s
        self._session: MavlinkSession | None = None
        self._link: Link | None = None
        self._task: asyncio.Task[None] | None = None
        self._changed = asyncio.Event()
        self._results: dict[int, asyncio.Future[CommandResult]] = {}
        self._params: dict[str, list[asyncio.Future[float]]] = {}
        self._fence_done: asyncio.Future[FenceUploaded] | None = None
        self._last_send_s = -math.inf
        self._streaming = False
        self._sticking = False  # sticks off centre are streamed (RC_CHANNELS_OVERRIDE)
        self._hold_yaw: float | None = None
        self.events: list[Event] = []
        self._texts: list[str] = []  # the vehicle's last 50 STATUSTEXTs
        self._texts_seen = 0

    @classmethod
    def from_uri(cls, uri: str) -> MavlinkDriver:
        return cls(parse_uri(uri))

    @property
    def session(self) -> MavlinkSession:
        if self._session is None:
            raise DriverError("mavlink: not open")
        return self._session

    @property
    def stats(self) -> SessionStats:
        return self.session.stats

    @property
    def dropped(self) -> dict[str, int]:
        """Messages rejected by the codec, by reason (bad CRC, invalid signature, ...)."""
        return dict(self.session.codec.dropped)

    def _now(self) -> float:
        return asyncio.get_running_loop().time()

    def _on_events(self, events: list[Event]) -> None:
        for e in events:
            if isinstance(e, CommandResult):
                fut = self._results.pop(e.command, None)
                if fut is not None and not fut.done():
                    fut.set_result(e)
            elif isinstance(e, FenceUploaded):
                if self._fence_done is not None and not self._fence_done.done():
                    self._fence_done.set_result(e)
            elif isinstance(e, ParamValue):
                for waiting in self._params.pop(e.name, []):
                    if not waiting.done():
                        waiting.set_result(e.value)
            elif isinstance(e, (StatusText, VehicleLost)):
                if isinstance(e, StatusText):
                    self._texts_seen += 1
                    self._texts.append(e.text)
                    del self._texts[:-50]
                self.events.append(e)
                del self.events[:-100]
        if events:
            self._changed.set()

    def _on_data(self, data: bytes, _peer: object) -> bool:
        if self._session is None:
            return False
        before = self._session.codec.received
        udp = self.address.endpoint.kind in ("udpin", "udpout")
        self._on_events(self._session.receive(data, self._now(), datagram=udp))
        return self._session.codec.received > before

    # -- open / close -------------------------------------------------------------------------
    async def open(self) -> None:
        codec = MavCodec(
            self.config.system_id, self.config.component_id, key=self.key, wall_time_s=time.time()
        )
        self._session = MavlinkSession(codec, self.config, now=self._now())
        self._link = Link(self.address.endpoint, self._on_data)
        await self._link.open()
        self._task = asyncio.create_task(self._run(), name="mavlink-link")
        try:
            await self._wait(lambda t: True, self.open_timeout_s, "heartbeat")
            # then the streams asked for; the attitude comes at once, the position only once
            # the vehicle's estimator has an origin (ArduPilot: after a GPS fix)
            with contextlib.suppress(LinkLost):
                await self._wait(lambda t: t.attitude_xyzw is not None, 2.0, "attitude")
        except BaseException:
            await self._release()
            raise

    async def _run(self) -> None:
        s = self.session
        assert self._link is not None
        while True:
            now = self._now()
            s.codec.set_time(time.time())
            if self._streaming and now - self._last_send_s > self.command_timeout_s:
                self.hover()  # the caller went quiet: hold still
            if self._sticking and now - self._last_send_s > self.command_timeout_s:
                self.sticks(0.0, 0.0, 0.0, 0.0)  # the same with the radio's sticks: centred
            self._on_events(s.handle_timer(now))
            for d in s.datagrams_to_send(now):
                self._link.send(d)
            await asyncio.sleep(max(0.0, min(s.get_timer(), now + 0.05) - self._now()))

    async def _wait(
        self, done: Callable[[Telemetry], bool], timeout_s: float, what: str
    ) -> Telemetry:
        s = self.session

        def lost() -> str:
            e = self.address.endpoint
            return (
                f"mavlink:{e.kind}:{e.host}:{e.port}: no {what} within {timeout_s:g} s "
                f"(messages {s.stats.messages}, rejected {self.dropped})"
            )

        return await wait_for_telemetry(
            self._changed,
            lambda: s.telemetry if s.link_up else None,
            done,
            timeout_s,
            task=self._task,
            lost=lost,
        )

    async def _release(self) -> None:
        await stop_task(self._task)
        self._task = None
        if self._link is not None:
            await self._link.close()
            self._link = None

    async def close(self) -> None:
        if self._session is None:
            return
        try:
            if self._task is not None and not self._task.done():
                t = self.telemetry
                if t is not None and t.armed and t.flight_state.airborne:
                    self.hover()
                    with contextlib.suppress(DriverError):
                        await self.land()
        finally:
            await self._release()

    # -- commands -----------------------------------------------------------------------------
    async def command(self, command: int, *params: float, timeout_s: float = 5.0) -> None:
        """COMMAND_LONG, awaited until its COMMAND_ACK: CommandRejected unless accepted."""
        s = self.session
        fut: asyncio.Future[CommandResult] = asyncio.get_running_loop().create_future()
        old = self._results.get(command)
        if old is not None and not old.done():
            old.cancel()
        self._results[command] = fut
        s.command(command, params, self._now())
        for d in s.datagrams_to_send(self._now()):
            assert self._link is not None
            self._link.send(d)
        try:
            result = await asyncio.wait_for(fut, timeout_s)
        except TimeoutError:
            raise CommandRejected(
                command_name(command), f"no COMMAND_ACK in {timeout_s} s"
            ) from None
        if not result.accepted:
            raise CommandRejected(command_name(command), result.describe())

    async def _param(self, name: str, send: Callable[[], None], timeout_s: float) -> float:
        fut: asyncio.Future[float] = asyncio.get_running_loop().create_future()
        self._params.setdefault(name, []).append(fut)
        send()
        try:
            return await asyncio.wait_for(fut, timeout_s)
        except TimeoutError:
            raise CommandRejected(f"parameter {name}", f"no PARAM_VALUE in {timeout_s} s") from None

    async def get_param(self, name: str, timeout_s: float = 3.0) -> float:
        """A parameter's value (PARAM_REQUEST_READ)."""
        return await self._param(name, lambda: self.session.param_request(name), timeout_s)

    async def set_param(self, name: str, value: float, timeout_s: float = 3.0) -> float:
        """Set a parameter (PARAM_SET) and return the value the vehicle reports back."""
        got = await self._param(name, lambda: self.session.param_set(name, value), timeout_s)
        if not math.isclose(got, value, rel_tol=1e-6, abs_tol=1e-6):
            raise CommandRejected(f"parameter {name}", f"set {value}, vehicle has {got}")
        return got

    async def upload_fence(
        self, vertices_e7: list[tuple[int, int]], timeout_s: float = 5.0
    ) -> None:
        """Replace the vehicle's fence with one inclusion polygon ((latitude, longitude) in
        1e-7 degrees, in order around it) and wait for its MISSION_ACK: CommandRejected
        unless the vehicle accepted it. The fence takes effect with FENCE_ENABLE and a
        FENCE_TYPE that includes polygons (ArduCopter: bit 2)."""
        fut: asyncio.Future[FenceUploaded] = asyncio.get_running_loop().create_future()
        self._fence_done = fut
        self.session.upload_fence(vertices_e7)
        try:
            result = await asyncio.wait_for(fut, timeout_s)
        except TimeoutError:
            raise CommandRejected("fence upload", f"no MISSION_ACK in {timeout_s} s") from None
        finally:
            self._fence_done = None
        if not result.accepted:
            raise CommandRejected("fence upload", result.describe())

    def sticks(self, roll: float, pitch: float, throttle: float, yaw: float) -> None:
        """Stream the radio's sticks by RC_CHANNELS_OVERRIDE, each in [-1, 1] (roll right,
        pitch forward, throttle up, yaw right positive; 0 centred), for the autopilot's own
        pilot modes (LOITER). Channels 1-4 at 1500 +- 500 us; pitch forward is the low end,
        as a radio sends it. A value outside [-1, 1] or not finite is refused (ValueError)."""
        vals = (roll, pitch, throttle, yaw)
        for name, v in zip(("roll", "pitch", "throttle", "yaw"), vals, strict=True):
            if not (math.isfinite(v) and -1.0 <= v <= 1.0):
                raise ValueError(f"stick {name} must be in [-1, 1], got {v}")
        pwm = (
            round(1500 + 500 * roll),
            round(1500 - 500 * pitch),
            round(1500 + 500 * throttle),
            round(1500 + 500 * yaw),
        )
        self.session.set_rc_override(pwm)
        self._streaming = False
        self._sticking = any(v != 1500 for v in pwm)
        self._last_send_s = self._now()

    async def set_mode(self, mode: str) -> None:
        """Switch flight mode by name and wait until the heartbeat shows it: ArduPilot's names
        (GUIDED = custom mode 4, LOITER, LAND, ...) or, on PX4, PX4's (OFFBOARD, POSCTL, LAND,
        ...). PX4 leaves OFFBOARD unless setpoints stream: send() or hover() first."""
        vehicle = self.session.vehicle
        autopilot = vehicle.autopilot if vehicle is not None else mav.MAV_AUTOPILOT_ARDUPILOTMEGA
        params = set_mode_params(autopilot, mode)
        if params is None:
            raise CommandRejected("set mode", f"unknown mode {mode!r} for this autopilot")
        await self.command(mav.MAV_CMD_DO_SET_MODE, *params)
        await self._wait(lambda t: t.mode == mode.upper(), 3.0, f"mode {mode.upper()}")

    async def arm(self) -> None:
        """Arm, or CommandRejected with the reasons the vehicle gave (ArduPilot's "PreArm:"
        and "Arm:" STATUSTEXTs), not only the ack's result."""
        before = self._texts_seen
        try:
            await self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        except CommandRejected as exc:
            await asyncio.sleep(0.2)  # the reasons follow the ack
            new = self._texts[-(self._texts_seen - before) :] if self._texts_seen > before else []
            why = [t for t in new if t.startswith(("PreArm", "Arm"))]
            if not why:  # ArduPilot repeats its pre-arm failures every 30 s: the last ones
                why = [t for t in self._texts if t.startswith("PreArm")][-3:]
            raise CommandRejected(
                exc.command, exc.result + (f" ({'; '.join(why)})" if why else "")
            ) from None
        await self._wait(lambda t: bool(t.armed), 3.0, "armed heartbeat")

    async def arm_when_ready(self, timeout_s: float = 120.0, retry_s: float = 2.0) -> None:
        """Arm in GUIDED as soon as the vehicle allows it (after boot, ArduPilot refuses until
        its EKF has a position: "PreArm: ... need position estimate"), retrying every
        retry_s; after timeout_s, the last refusal with its reasons."""
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout_s
        while True:
            try:
                await self.set_mode("GUIDED")
                await self.arm()
                return
            except CommandRejected:
                if loop.time() + retry_s > end:
                    raise
            await asyncio.sleep(retry_s)

    async def disarm(self, *, force: bool = False) -> None:
        await self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, FORCE_DISARM if force else 0.0)
        await self._wait(lambda t: t.armed is False, 3.0, "disarmed heartbeat")

    async def takeoff(self, altitude_m: float | None = None, ready_timeout_s: float = 0.0) -> None:
        """GUIDED, arm, NAV_TAKEOFF to altitude_m (default the URI's takeoff_m), and wait
        until it is within 10 cm of it and has stopped climbing (under 0.2 m/s). With
        ready_timeout_s > 0, arming is retried that long while the vehicle is not ready (a
        vehicle just booted); a refusal names the vehicle's reasons."""
        alt = self.address.takeoff_m if altitude_m is None else altitude_m
        self._hold_yaw = None  # the heading to hold is the one the first command finds
        if ready_timeout_s > 0:
            await self.arm_when_ready(ready_timeout_s)
        else:
            await self.set_mode("GUIDED")
            await self.arm()
        await self.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, alt)

        def there(t: Telemetry) -> bool:
            climb = 0.0 if t.velocity_m_s is None else abs(float(t.velocity_m_s[2]))
            return t.position_m is not None and t.position_m[2] >= alt - 0.1 and climb < 0.2

        await self._wait(there, self.maneuver_timeout_s, f"take-off to {alt} m")

    async def land(self) -> None:
        """LAND mode, and wait until the vehicle has disarmed on the ground."""
        self.session.stop_setpoints()
        self._streaming = self._sticking = False
        await self.set_mode("LAND")
        await self._wait(lambda t: t.armed is False, self.maneuver_timeout_s, "landing")

    async def emergency(self) -> None:
        """Force the motors off, in flight too."""
        await self.disarm(force=True)

    # -- setpoints ----------------------------------------------------------------------------
    @property
    def telemetry(self) -> Telemetry | None:
        return None if self._session is None else self._session.telemetry

    async def next_telemetry(self, timeout_s: float) -> Telemetry:
        before = self.telemetry
        return await self._wait(lambda t: t is not before, timeout_s, "telemetry")

    def _yaw(self) -> float:
        t = self.telemetry
        return 0.0 if t is None or t.yaw_rad is None else t.yaw_rad

    def send(self, u: object, yaw_rate_rad_s: float = 0.0) -> None:
        cmd = self.checked(u, yaw_rate_rad_s, self._now())
        s = self.session
        yaw = self._yaw()
        if cmd.yaw_rate_rad_s != 0.0 or self._hold_yaw is None:
            self._hold_yaw = yaw  # the heading to hold once the yaw stick is centred
        if self.address.control == "velocity":
            v_enu = rotate_z(cmd.u, yaw)  # heading frame -> world ENU
            # with no yaw rate, the heading is held explicitly: left alone, ArduCopter turns
            # the nose toward the velocity (WP_YAW_BEHAVIOR), the heading frame turns with
            # it, and a diagonal stick flies circles
            s.set_velocity_ned(
                enu_to_ned(v_enu), -cmd.yaw_rate_rad_s, cmd.t_s, yaw_ned_from_enu(self._hold_yaw)
            )
        else:
            vz, roll, pitch = (float(v) for v in cmd.u)
            r = Rotation.from_euler("ZYX", [self._hold_yaw, pitch, roll])
            thrust = 0.5 + vz / (2.0 * self.climb_rate_full_thrust_m_s)
            s.set_attitude(rotation_enu_to_quaternion_wxyz(r), thrust, cmd.t_s)
        self._last_send_s = cmd.t_s
        self._streaming = True
        self._sticking = False

    def hover(self) -> None:
        """Stream zero velocity (or a level attitude holding the climb rate at zero)."""
        s = self.session
        now = self._now()
        hold = self._yaw() if self._hold_yaw is None else self._hold_yaw
        if self.address.control == "velocity":
            s.set_velocity_ned(np.zeros(3), 0.0, now, yaw_ned_from_enu(hold))
        else:
            r = Rotation.from_euler("ZYX", [hold, 0.0, 0.0])
            s.set_attitude(rotation_enu_to_quaternion_wxyz(r), 0.5, now)
        self._streaming = False
        self._sticking = False
