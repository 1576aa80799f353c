"""The simulated vehicle as a driver: a `SimVehicle` flown in real time (or `speedup` times
faster) behind the same interface as the AR.Drone and MAVLink drivers.

URI: ``sim://WORLD[?model=ardrone|velocity&speedup=1&seed=0&x=X&y=Y&noise_m=0&latency_s=0
&pose_delay_s=0&dropout=0&gust=0&mismatch=0&takeoff_m=1&takeoff_speed=0.5
&landing_speed=0.4]``; the application builds it (the plant comes from the avoidance models,
which drivers do not import) and registers the scheme. The vehicle rests on the floor until
`takeoff()`, climbs to `takeoff_m` at `takeoff_speed`, lands at `landing_speed` (m/s, up to
its vertical bound), and reports its pose as a mocap system
would (position, velocity, attitude, with the configured delay, noise and dropouts) at
`rate_hz`.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import math
from collections.abc import Callable
from typing import Literal

import numpy as np

from drivers.aio import sleep_until, stop_task
from drivers.base import VehicleDriver
from drivers.errors import CommandRejected, DriverError, LinkLost
from drivers.sim.core import Sample, SimVehicle
from drivers.sim.flight import LANDING_DESCENT_M_S, TAKEOFF_CLIMB_M_S, SimFlight
from drivers.types import FlightState, Telemetry

FloatArray = np.ndarray


class SimDriver(VehicleDriver):
    """A SimVehicle behind the driver contract, through the flight modes of
    `drivers.sim.flight.SimFlight` (the same ones the campaign's closed loop flies). `kind`
    says which input the plant takes: "ardrone" (vertical speed, roll, pitch) or "velocity"
    (forward, left, up); airborne: the vehicle starts flying where it is (else landed, motors
    off, until `takeoff()`).

    Simulated time is the event loop's clock times `speedup` from `open()`. The simulated
    world is brought up to the present whenever the driver is used (a command, a telemetry
    read), and a task keeps it moving and wakes waiters at the pose rate: what the vehicle does
    depends on when each command was sent, not on when the task ran."""

    scheme = "sim"

    def __init__(
        self,
        vehicle: SimVehicle,
        kind: Literal["ardrone", "velocity"],
        *,
        speedup: float = 1.0,
        rate_hz: float = 50.0,
        takeoff_m: float = 1.0,
        command_timeout_s: float = 0.5,
        maneuver_timeout_s: float = 20.0,
        airborne: bool = False,
        takeoff_speed_m_s: float = TAKEOFF_CLIMB_M_S,
        landing_speed_m_s: float = LANDING_DESCENT_M_S,
    ) -> None:
        if not speedup > 0 or not rate_hz > 0:
            raise DriverError("sim: speedup and rate_hz must be > 0")
        self.vehicle = vehicle
        self.kind = kind
        self.flight = SimFlight(
            vehicle,
            kind,
            period_s=1.0 / rate_hz,
            takeoff_m=takeoff_m,
            command_timeout_s=command_timeout_s * speedup,
            airborne=airborne,
            takeoff_speed_m_s=takeoff_speed_m_s,
            landing_speed_m_s=landing_speed_m_s,
        )
        self.input_names = self.flight.input_names
        self.u_min = self.flight.u_min.copy()
        self.u_max = self.flight.u_max.copy()
        self.speedup = speedup
        self.period_s = 1.0 / rate_hz
        self.maneuver_timeout_s = maneuver_timeout_s
        self._telemetry: Telemetry | None = None
        self._sample: Sample | None = None
        self._task: asyncio.Task[None] | None = None
        self._changed = asyncio.Event()
        self._t0 = 0.0
        self._state_seen = self.flight.state

    @property
    def state(self) -> FlightState:
        return self.flight.state

    def sim_time(self) -> float:
        return (asyncio.get_running_loop().time() - self._t0) * self.speedup

    def _loop_time(self, t_sim: float) -> float:
        return self._t0 + t_sim / self.speedup

    async def open(self) -> None:
        self._t0 = asyncio.get_running_loop().time() - self.vehicle.t_s / self.speedup
        self._task = asyncio.create_task(self._run(), name="sim-vehicle")
        await self.next_telemetry(5.0)

    def _catch_up(self) -> None:
        """Bring the simulated world to now, and the telemetry to its newest pose."""
        if self._task is None:
            return
        self.flight.advance_to(self.sim_time())
        seen = self.flight.latest
        if seen is not None and seen is not self._sample:
            self._sample = seen
            self._telemetry = self._as_telemetry(seen)
            self._changed.set()

    def _as_telemetry(self, s: Sample) -> Telemetry:
        """The sample on the event loop's clock, in the flight mode's state."""
        tel = self.vehicle.sample_telemetry(
            s, self._loop_time(self.flight.t_s), self._loop_time(s.t_s)
        )
        return dataclasses.replace(tel, flight_state=self.state, armed=self.vehicle.motors_on)

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        start, k = loop.time(), 0
        while True:
            self._catch_up()
            if self.state != self._state_seen:
                self._state_seen = self.state
                self._changed.set()
            # the next wake at start + k periods (not now plus a period: see sleep_until)
            k = max(k + 1, math.floor((loop.time() - start) * self.speedup / self.period_s) + 1)
            await sleep_until(start + k * self.period_s / self.speedup)

    async def _wait(self, done: Callable[[], bool], timeout_s: float) -> None:
        async with asyncio.timeout(timeout_s):
            while not done():
                self._changed.clear()
                await self._changed.wait()

    async def takeoff(self) -> None:
        if self.state != FlightState.LANDED:
            return
        self.flight.takeoff(self.sim_time())
        try:
            await self._wait(lambda: self.state == FlightState.HOVERING, self.maneuver_timeout_s)
        except TimeoutError:
            raise CommandRejected("takeoff", "did not reach the take-off height") from None

    async def land(self) -> None:
        if self.state == FlightState.LANDED:
            return
        self.flight.land(self.sim_time())
        try:
            await self._wait(lambda: self.state == FlightState.LANDED, self.maneuver_timeout_s)
        except TimeoutError:
            raise CommandRejected("land", "not on the ground in time") from None

    async def emergency(self) -> None:
        self.flight.emergency(self.sim_time() if self._task is not None else self.vehicle.t_s)

    def send(self, u: object, yaw_rate_rad_s: float = 0.0) -> None:
        if self._task is None:
            raise DriverError("sim: not open")
        now = self.sim_time()
        cmd = self.checked(u, yaw_rate_rad_s, now)
        self.flight.send(cmd.u, now, cmd.yaw_rate_rad_s)

    def hover(self) -> None:
        """Stop: zero velocity, or (AR.Drone) brake to a stop."""
        if self._task is None:
            return
        self.flight.hover(self.sim_time())

    @property
    def telemetry(self) -> Telemetry | None:
        self._catch_up()
        return self._telemetry

    async def next_telemetry(self, timeout_s: float) -> Telemetry:
        before = self._telemetry
        try:
            await self._wait(lambda: self.telemetry is not before, timeout_s)
        except TimeoutError:
            raise LinkLost(f"sim: no pose within {timeout_s} s") from None
        assert self._telemetry is not None
        return self._telemetry

    async def close(self) -> None:
        if self._task is None:
            return
        try:
            if self.state.airborne:
                self.hover()
                with contextlib.suppress(DriverError):
                    await self.land()
        finally:
            await stop_task(self._task)
            self._task = None
