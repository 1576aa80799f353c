"""The AR.Drone 2.0 driver: the session core over two UDP sockets.

URI: ``ardrone://HOST[?at_port=5556&navdata_port=5554&local_navdata_port=5554&demo=true]``.
HOST is the drone (192.168.1.1 on its own Wi-Fi). AT commands go to HOST:at_port; navdata is
asked for from HOST:navdata_port, from the local port local_navdata_port (default 5554, the
port the SDK binds; 0 picks a free one, which the emulator answers; not checked with a drone).
demo=false asks for full navdata at 200 Hz instead of demo navdata at 15 Hz.

The driver's input is the AR.Drone model's (vertical speed m/s, roll rad, pitch rad, heading
frame; positive roll banks right, positive pitch noses down) and a yaw rate; the session turns
it into PCMD. It streams the latest command every 30 ms, hovers when no new command came for
`command_timeout_s`, and on close (or leaving `async with` on an error or Ctrl-C) hovers until
the drone has stopped (at most 2 s), then lands.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from urllib.parse import parse_qs, urlsplit

import numpy as np

from drivers.aio import stop_task, wait_for_telemetry
from drivers.ardrone import codec
from drivers.ardrone.session import ArDroneSession, SessionConfig, SessionStats
from drivers.base import VehicleDriver
from drivers.errors import CommandRejected, DriverError, LinkLost, UriError
from drivers.types import FlightState, Telemetry

FloatArray = np.ndarray


@dataclass(frozen=True)
class ArDroneAddress:
    host: str
    at_port: int = codec.AT_PORT
    navdata_port: int = codec.NAVDATA_PORT
    local_navdata_port: int = codec.NAVDATA_PORT
    demo: bool = True


def _port(query: dict[str, list[str]], key: str, default: int, uri: str) -> int:
    if key not in query:
        return default
    text = query[key][-1]
    try:
        port = int(text)
    except ValueError:
        raise UriError(f"{uri}: {key} must be a port number, got {text!r}") from None
    if not 0 <= port <= 65535:
        raise UriError(f"{uri}: {key} {port} is not in 0-65535")
    return port


def parse_uri(uri: str) -> ArDroneAddress:
    """The address in an ``ardrone://`` URI (pure; see the module docstring)."""
    parts = urlsplit(uri)
    if parts.scheme != "ardrone":
        raise UriError(f"{uri}: not an ardrone:// URI")
    host = parts.hostname
    if not host:
        raise UriError(f"{uri}: no host (try ardrone://192.168.1.1)")
    query = parse_qs(parts.query, keep_blank_values=True)
    known = {"at_port", "navdata_port", "local_navdata_port", "demo"}
    unknown = sorted(set(query) - known)
    if unknown:
        raise UriError(
            f"{uri}: unknown parameter {unknown[0]!r}; known: {', '.join(sorted(known))}"
        )
    demo_text = query.get("demo", ["true"])[-1].lower()
    if demo_text not in ("true", "false", "1", "0"):
        raise UriError(f"{uri}: demo must be true or false, got {demo_text!r}")
    return ArDroneAddress(
        host=host,
        at_port=_port(query, "at_port", codec.AT_PORT, uri),
        navdata_port=_port(query, "navdata_port", codec.NAVDATA_PORT, uri),
        local_navdata_port=_port(query, "local_navdata_port", codec.NAVDATA_PORT, uri),
        demo=demo_text in ("true", "1"),
    )


class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self, on_datagram: Callable[[bytes], None] | None = None) -> None:
        self.on_datagram = on_datagram
        self.errors = 0

    def datagram_received(self, data: bytes, addr: tuple[str | int, ...]) -> None:
        if self.on_datagram is not None:
            self.on_datagram(data)

    def error_received(self, exc: Exception) -> None:
        self.errors += 1  # e.g. ICMP port unreachable while the drone boots: keep going


class ArDroneDriver(VehicleDriver):
    """A drone behind ``ardrone://`` (see the module docstring)."""

    scheme = "ardrone"
    input_names = ("vz_cmd_m_s", "roll_rad", "pitch_rad")

    def __init__(
        self,
        address: ArDroneAddress,
        config: SessionConfig | None = None,
        *,
        open_timeout_s: float = 3.0,
        command_timeout_s: float = 0.5,
        maneuver_timeout_s: float = 10.0,
    ) -> None:
        self.address = address
        cfg = config or SessionConfig()
        self.config = replace(cfg, navdata_demo=address.demo)
        self.u_max = np.array(
            [
                self.config.vz_max_m_s,
                self.config.euler_angle_max_rad,
                self.config.euler_angle_max_rad,
            ]
        )
        self.u_min = -self.u_max
        self.max_yaw_rate_rad_s = self.config.yaw_rate_max_rad_s
        self.open_timeout_s = open_timeout_s
        self.command_timeout_s = command_timeout_s
        self.maneuver_timeout_s = maneuver_timeout_s
        self._session: ArDroneSession | None = None
        self._at: asyncio.DatagramTransport | None = None
        self._nav: asyncio.DatagramTransport | None = None
        self._task: asyncio.Task[None] | None = None
        self._changed = asyncio.Event()
        self._last_send_s = -math.inf
        self._streaming = False

    @classmethod
    def from_uri(cls, uri: str, **options: float) -> ArDroneDriver:
        return cls(parse_uri(uri), **options)  # type: ignore[arg-type]

    # -- plumbing ------------------------------------------------------------------------------
    @property
    def session(self) -> ArDroneSession:
        if self._session is None:
            raise DriverError("ardrone: not open")
        return self._session

    @property
    def stats(self) -> SessionStats:
        return self.session.stats

    def _now(self) -> float:
        return asyncio.get_running_loop().time()

    def _on_navdata(self, data: bytes) -> None:
        if self._session is not None and self._session.receive_navdata(data, self._now()):
            self._changed.set()

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        a = self.address
        self._session = ArDroneSession(self.config, now=loop.time())
        try:
            self._at, _ = await loop.create_datagram_endpoint(
                _Datagrams, remote_addr=(a.host, a.at_port)
            )
            self._nav, _ = await loop.create_datagram_endpoint(
                lambda: _Datagrams(self._on_navdata),
                local_addr=("0.0.0.0", a.local_navdata_port),
            )
        except OSError as exc:
            await self._release()
            raise DriverError(f"ardrone://{a.host}: cannot open the UDP sockets: {exc}") from exc
        self._task = asyncio.create_task(self._run(), name="ardrone-stream")
        try:
            await self._wait(lambda t: True, self.open_timeout_s, "navdata")
            await self._wait_config(self.open_timeout_s + 5.0)
        except BaseException:
            await self._release()
            raise

    async def _run(self) -> None:
        s = self.session
        assert self._at is not None and self._nav is not None
        a = self.address
        while True:
            now = self._now()
            if self._streaming and now - self._last_send_s > self.command_timeout_s:
                s.hover()  # the caller went quiet: hold still
                self._streaming = False
            s.handle_timer(now)
            for d in s.navdata_datagrams(now):
                self._nav.sendto(d, (a.host, a.navdata_port))
            for d in s.at_datagrams(now):
                self._at.sendto(d)
            await asyncio.sleep(max(0.0, min(s.get_timer(), now + 0.05) - self._now()))

    async def _wait(
        self, done: Callable[[Telemetry], bool], timeout_s: float, what: str
    ) -> Telemetry:
        s = self.session

        def lost() -> str:
            return (
                f"ardrone://{self.address.host}: no {what} within {timeout_s:g} s "
                f"(navdata received {s.stats.navdata_received}, dropped "
                f"{sum(s.stats.navdata_dropped.values())})"
            )

        return await wait_for_telemetry(
            self._changed,
            lambda: s.telemetry if s.link_up else None,
            done,
            timeout_s,
            task=self._task,
            lost=lost,
        )

    async def _wait_config(self, timeout_s: float) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while self.session.config_pending:
            if loop.time() > deadline:
                raise CommandRejected("config", f"not acknowledged within {timeout_s:g} s")
            await self._wait(lambda t: True, timeout_s, "navdata")
            self._changed.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(0.1):  # (not wait_for: see drivers.aio)
                    await self._changed.wait()
        failed = self.session.stats.configs_failed
        if failed:
            raise CommandRejected("config", f"the drone did not acknowledge {', '.join(failed)}")

    async def _release(self) -> None:
        await stop_task(self._task)
        self._task = None
        for tr in (self._at, self._nav):
            if tr is not None:
                tr.close()
        self._at = self._nav = None

    # -- the contract --------------------------------------------------------------------------
    @property
    def telemetry(self) -> Telemetry | None:
        return None if self._session is None else self._session.telemetry

    async def next_telemetry(self, timeout_s: float) -> Telemetry:
        before = self.telemetry
        return await self._wait(lambda t: t is not before, timeout_s, "navdata")

    def send(self, u: object, yaw_rate_rad_s: float = 0.0) -> None:
        cmd = self.checked(u, yaw_rate_rad_s, self._now())
        self.session.set_input(cmd.u, cmd.yaw_rate_rad_s)
        self._last_send_s = cmd.t_s
        self._streaming = True

    def hover(self) -> None:
        self.session.hover()
        self._streaming = False

    async def takeoff(self) -> None:
        t = await self._wait(lambda t: True, self.open_timeout_s, "navdata")
        if t.flight_state == FlightState.EMERGENCY:
            raise CommandRejected(
                "takeoff", "the drone is in emergency (call emergency() to reset)"
            )
        self.hover()
        self.session.takeoff()
        try:
            await self._wait(
                lambda t: t.flight_state in (FlightState.HOVERING, FlightState.FLYING),
                self.maneuver_timeout_s,
                "take-off",
            )
        except LinkLost as exc:
            raise CommandRejected("takeoff", str(exc)) from exc

    async def land(self) -> None:
        self.hover()
        self.session.land()
        try:
            await self._wait(
                lambda t: t.flight_state == FlightState.LANDED, self.maneuver_timeout_s, "landing"
            )
        except LinkLost as exc:
            raise CommandRejected("land", str(exc)) from exc

    async def emergency(self) -> None:
        before = self.telemetry
        was = before is not None and before.flight_state == FlightState.EMERGENCY
        self.session.emergency()
        await self._wait(
            lambda t: (t.flight_state == FlightState.EMERGENCY) != was, 2.0, "emergency toggle"
        )

    async def _settle(self, timeout_s: float = 2.0, speed_m_s: float = 0.2) -> None:
        """Hover until the drone says it hovers and has (nearly) stopped, at most timeout_s."""
        self.hover()

        def still(t: Telemetry) -> bool:
            v = t.velocity_m_s
            slow = v is None or float(np.hypot(v[0], v[1])) < speed_m_s
            return t.flight_state != FlightState.FLYING and slow

        await self._wait(still, timeout_s, "hover")

    def flat_trim(self) -> None:
        """Level the drone's sensors: on the ground only."""
        self.session.flat_trim()

    async def close(self) -> None:
        if self._session is None:
            return
        try:
            if self._task is not None and not self._task.done():
                self.hover()
                t = self.telemetry
                if t is not None and t.flight_state.airborne:
                    with contextlib.suppress(DriverError):
                        await self._settle()
                    with contextlib.suppress(DriverError):
                        await self.land()
        finally:
            await self._release()
