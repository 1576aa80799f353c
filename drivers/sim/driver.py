"""The simulated vehicle as a driver: a `SimVehicle` flown in real time (or `speedup` times
faster) behind the same interface as the AR.Drone and MAVLink drivers.

URI: ``sim://WORLD[?model=ardrone|velocity&speedup=1&seed=0&x=X&y=Y&noise_m=0&latency_s=0
&pose_delay_s=0&dropout=0&gust=0&mismatch=0]``; the application builds it (the plant comes from
the avoidance models, which drivers do not import) and registers the scheme. The vehicle rests
on the floor until `takeoff()`, climbs to `takeoff_m`, and reports its pose as a mocap system
would (position, velocity, attitude, with the configured delay, noise and dropouts) at
`rate_hz`.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Callable
from typing import Literal

import numpy as np

from drivers.aio import stop_task
from drivers.base import VehicleDriver
from drivers.errors import CommandRejected, DriverError, LinkLost
from drivers.sim.core import GRAVITY_M_S2, SimVehicle
from drivers.types import FlightState, Telemetry, rotate_z

FloatArray = np.ndarray


class SimDriver(VehicleDriver):
    """A SimVehicle behind the driver contract. `kind` says which input the plant takes:
    "ardrone" (vertical speed, roll, pitch) or "velocity" (forward, left, up)."""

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
    ) -> None:
        if not speedup > 0 or not rate_hz > 0:
            raise DriverError("sim: speedup and rate_hz must be > 0")
        self.vehicle = vehicle
        self.kind = kind
        self.input_names = (
            ("vz_cmd_m_s", "roll_rad", "pitch_rad")
            if kind == "ardrone"
            else ("vx_cmd_m_s", "vy_cmd_m_s", "vz_cmd_m_s")
        )
        self.u_min = vehicle.plant.u_min.copy()
        self.u_max = vehicle.plant.u_max.copy()
        self._vz_index = 0 if kind == "ardrone" else 2
        self.speedup = speedup
        self.period_s = 1.0 / rate_hz
        self.takeoff_m = takeoff_m
        self.command_timeout_s = command_timeout_s
        self.maneuver_timeout_s = maneuver_timeout_s
        self.floor_z_m = vehicle.config.floor_z_m or 0.0
        self.state = FlightState.LANDED
        self._u = vehicle.plant.hover_input()
        self._yaw_rate = 0.0
        self._last_send_s = -math.inf
        self._telemetry: Telemetry | None = None
        self._task: asyncio.Task[None] | None = None
        self._changed = asyncio.Event()
        self._t0 = 0.0
        vehicle.motors_on = False

    def sim_time(self) -> float:
        return (asyncio.get_running_loop().time() - self._t0) * self.speedup

    async def open(self) -> None:
        self._t0 = asyncio.get_running_loop().time() - self.vehicle.t_s / self.speedup
        self._task = asyncio.create_task(self._run(), name="sim-vehicle")
        await self.next_telemetry(5.0)

    async def _run(self) -> None:
        v = self.vehicle
        while True:
            now = self.sim_time()
            if now - self._last_send_s > self.command_timeout_s * self.speedup and (
                self.state == FlightState.FLYING
            ):
                self.hover()
            u = self._input()
            v.command(u, v.t_s, self._yaw_rate if self.state.airborne else 0.0)
            v.advance_to(now)
            self._transitions()
            seen = v.observe(now)
            if seen is not None:
                self._telemetry = Telemetry(
                    t_s=asyncio.get_running_loop().time(),
                    flight_state=self.state,
                    position_m=seen.position_m,
                    velocity_m_s=seen.velocity_m_s,
                    attitude_xyzw=seen.attitude_xyzw,
                    yaw_rad=seen.yaw_rad,
                    altitude_m=seen.altitude_m,
                    armed=v.motors_on,
                )
                self._changed.set()
            await asyncio.sleep(self.period_s)

    def _input(self) -> FloatArray:
        u = self.vehicle.plant.hover_input()
        if self.state == FlightState.TAKING_OFF:
            u[self._vz_index] = min(0.5, float(self.u_max[self._vz_index]))
        elif self.state == FlightState.LANDING:
            u[self._vz_index] = -min(0.4, float(self.u_max[self._vz_index]))
        elif self.state == FlightState.FLYING:
            u = self._u.copy()
        if self.kind == "ardrone" and self.state != FlightState.FLYING:
            # hover brakes to a stop, as the AR.Drone's own hover mode does
            v_h = rotate_z(self.vehicle.state[3:6], -self.vehicle.yaw_rad)
            tilt = float(self.u_max[1])
            k = 2.0 / GRAVITY_M_S2
            u[1] = float(np.clip(k * v_h[1], -tilt, tilt))
            u[2] = float(np.clip(-k * v_h[0], -tilt, tilt))
        return u

    def _transitions(self) -> None:
        v = self.vehicle
        alt = v.state[2] - self.floor_z_m
        if self.state == FlightState.TAKING_OFF and alt >= self.takeoff_m:
            self.state = FlightState.HOVERING
            self.hover()
        elif self.state == FlightState.LANDING and v.on_ground:
            self.state = FlightState.LANDED
            v.motors_on = False
        elif self.state == FlightState.EMERGENCY and v.on_ground:
            self.state = FlightState.LANDED

    async def _wait(self, done: Callable[[], bool], timeout_s: float) -> None:
        async with asyncio.timeout(timeout_s):
            while not done():
                self._changed.clear()
                await self._changed.wait()

    async def takeoff(self) -> None:
        if self.state != FlightState.LANDED:
            return
        self.vehicle.motors_on = True
        self.state = FlightState.TAKING_OFF
        try:
            await self._wait(lambda: self.state == FlightState.HOVERING, self.maneuver_timeout_s)
        except TimeoutError:
            raise CommandRejected("takeoff", "did not reach the take-off height") from None

    async def land(self) -> None:
        if self.state == FlightState.LANDED:
            return
        self.state = FlightState.LANDING
        try:
            await self._wait(lambda: self.state == FlightState.LANDED, self.maneuver_timeout_s)
        except TimeoutError:
            raise CommandRejected("land", "not on the ground in time") from None

    async def emergency(self) -> None:
        self.vehicle.motors_on = False
        self.state = FlightState.EMERGENCY

    def send(self, u: object, yaw_rate_rad_s: float = 0.0) -> None:
        if self._task is None:
            raise DriverError("sim: not open")
        cmd = self.checked(u, yaw_rate_rad_s, self.sim_time())
        self._u = cmd.u
        self._yaw_rate = cmd.yaw_rate_rad_s
        self._last_send_s = cmd.t_s
        if self.state == FlightState.HOVERING:
            self.state = FlightState.FLYING

    def hover(self) -> None:
        """Stop: zero velocity, or (AR.Drone) brake to a stop."""
        self._u = self.vehicle.plant.hover_input()
        self._yaw_rate = 0.0
        if self.state == FlightState.FLYING:
            self.state = FlightState.HOVERING

    @property
    def telemetry(self) -> Telemetry | None:
        return self._telemetry

    async def next_telemetry(self, timeout_s: float) -> Telemetry:
        before = self._telemetry
        try:
            await self._wait(lambda: self._telemetry is not before, timeout_s)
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
