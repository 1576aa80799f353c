"""The simulated vehicle's flight modes: a pure core over a `SimVehicle` (time passed in).

Both the `sim://` driver (its asyncio adapter) and the campaign's closed loop
(`groundstation.closedloop`) fly a vehicle through this class, so that what the campaign
measures is what `sim://` flies: the same take-off, hover, landing and command timeout, the
same braking hover of the AR.Drone, the same pose samples.

The vehicle's onboard logic runs at fixed ticks t0 + k period_s, whoever calls: at each tick
it integrates the vehicle to it, applies the command timeout and the mode transitions, gives
the vehicle the mode's input (the operator's input while flying; the climb of a take-off; the
descent of a landing; the hover, which for the AR.Drone brakes to a stop as its own hover mode
does) and takes a pose sample. `send`, `hover` and `land` take effect at the time they are
called; `advance_to(now)` runs every tick up to `now`.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from drivers.errors import DriverError
from drivers.sim.core import GRAVITY_M_S2, Sample, SimVehicle
from drivers.types import FlightState, all_finite, rotate_z

FloatArray = np.ndarray
Kind = Literal["ardrone", "velocity"]
INPUT_NAMES: dict[str, tuple[str, ...]] = {
    "ardrone": ("vz_cmd_m_s", "roll_rad", "pitch_rad"),
    "velocity": ("vx_cmd_m_s", "vy_cmd_m_s", "vz_cmd_m_s"),
}
TAKEOFF_CLIMB_M_S = 0.5
LANDING_DESCENT_M_S = 0.4
# the AR.Drone's hover: tilt against the horizontal velocity, 2/g rad per m/s
HOVER_BRAKE_RAD_PER_M_S = 2.0 / GRAVITY_M_S2


class SimFlight:
    """The flight modes of a SimVehicle. kind: which input the plant takes, "ardrone"
    (vertical speed, roll, pitch) or "velocity" (forward, left, up). airborne: start flying
    (the closed loop's flights start in the air) rather than landed with the motors off.
    period_s: the onboard tick, which is also the pose rate. command_timeout_s: a flying
    vehicle that hears nothing for this long hovers. takeoff_speed_m_s, landing_speed_m_s:
    the vertical speed asked for in a take-off and a landing (up to the vertical bound)."""

    def __init__(
        self,
        vehicle: SimVehicle,
        kind: Kind,
        *,
        period_s: float = 0.02,
        takeoff_m: float = 1.0,
        command_timeout_s: float = 0.5,
        airborne: bool = False,
        takeoff_speed_m_s: float = TAKEOFF_CLIMB_M_S,
        landing_speed_m_s: float = LANDING_DESCENT_M_S,
    ) -> None:
        if kind not in INPUT_NAMES:
            raise DriverError(f"sim: kind must be ardrone or velocity, got {kind!r}")
        if not (math.isfinite(period_s) and period_s > 0):
            raise DriverError(f"sim: period_s must be > 0, got {period_s}")
        for name, speed in (
            ("takeoff_speed", takeoff_speed_m_s),
            ("landing_speed", landing_speed_m_s),
        ):
            if not (math.isfinite(speed) and speed > 0):
                raise DriverError(f"sim: {name} must be > 0 m/s, got {speed}")
        self.vehicle = vehicle
        self.kind = kind
        self.input_names = INPUT_NAMES[kind]
        self.u_min = vehicle.plant.u_min.copy()
        self.u_max = vehicle.plant.u_max.copy()
        self._vz_index = 0 if kind == "ardrone" else 2
        self.period_s = period_s
        self.takeoff_m = takeoff_m
        # the climb of a take-off and the descent of a landing, within the vertical bound
        self.takeoff_speed_m_s = min(takeoff_speed_m_s, float(self.u_max[self._vz_index]))
        self.landing_speed_m_s = min(landing_speed_m_s, float(self.u_max[self._vz_index]))
        self.command_timeout_s = command_timeout_s
        self.floor_z_m = vehicle.config.floor_z_m or 0.0
        self.state = FlightState.FLYING if airborne else FlightState.LANDED
        vehicle.motors_on = airborne
        self._u = vehicle.plant.hover_input()
        self._yaw_rate = 0.0
        self._t0 = vehicle.t_s
        self._ticks = 0
        self._now = vehicle.t_s  # the latest time advanced to
        self._last_send_s = vehicle.t_s if airborne else -math.inf
        # a flight starts from a known pose
        self._sample: Sample | None = vehicle.sample(vehicle.t_s, dropout=False)
        self.samples = 0  # pose samples taken (dropped ones included)
        self.last_input = self._u.copy()  # the input last given to the vehicle

    @property
    def t_s(self) -> float:
        """The time of the last onboard tick."""
        return self._t0 + self._ticks * self.period_s

    # -- time ------------------------------------------------------------------------------
    def advance_to(self, now: float) -> None:
        """Run every onboard tick up to `now` (to 1 ns), then integrate to `now`."""
        if now <= self._now:
            return  # there already (a command right after a look, in the same tick)
        self._now = now
        while True:
            t = self._t0 + (self._ticks + 1) * self.period_s
            if t > now + 1e-9:
                break
            self._ticks += 1
            self._tick(t)
        self.vehicle.advance_to(now)

    def _tick(self, t: float) -> None:
        v = self.vehicle
        v.advance_to(t)
        if self.state == FlightState.FLYING:
            if t - self._last_send_s > self.command_timeout_s:
                self._hover()
        elif self.state != FlightState.HOVERING:
            self._transitions()
        if self.state != FlightState.FLYING:
            # the mode's input, anew each tick (the AR.Drone's braking hover follows the
            # velocity); a flying vehicle keeps the last input it was sent
            self._command(t)
        self.samples += 1
        seen = v.sample(t)
        if seen is not None:
            self._sample = seen

    def _command(self, t: float) -> None:
        u = self._input()
        self.last_input = u
        # checked already (send) or made here: straight to the vehicle's queue
        self.vehicle._queue(u, t, self._yaw_rate if self.state.airborne else 0.0)

    def _input(self) -> FloatArray:
        if self.state == FlightState.FLYING:
            return self._u
        u = self.vehicle.plant.hover_input()
        if self.state == FlightState.TAKING_OFF:
            u[self._vz_index] = self.takeoff_speed_m_s
        elif self.state == FlightState.LANDING:
            u[self._vz_index] = -self.landing_speed_m_s
        if self.kind == "ardrone":
            # hover brakes to a stop, as the AR.Drone's own hover mode does
            v_h = rotate_z(self.vehicle.state[3:6], -self.vehicle.yaw_rad)
            tilt = float(self.u_max[1])
            k = HOVER_BRAKE_RAD_PER_M_S
            u[1] = float(np.clip(k * v_h[1], -tilt, tilt))
            u[2] = float(np.clip(-k * v_h[0], -tilt, tilt))
        return u

    def _transitions(self) -> None:
        v = self.vehicle
        alt = v.state[2] - self.floor_z_m
        if self.state == FlightState.TAKING_OFF and alt >= self.takeoff_m:
            self.state = FlightState.HOVERING
            self._hover()
        elif self.state == FlightState.LANDING and v.on_ground:
            self.state = FlightState.LANDED
            v.motors_on = False
        elif self.state == FlightState.EMERGENCY and v.on_ground:
            self.state = FlightState.LANDED

    # -- commands --------------------------------------------------------------------------
    def send(self, u: FloatArray, now: float, yaw_rate_rad_s: float = 0.0) -> None:
        """The operator's (filtered) input at `now`: flown while the vehicle is flying or
        hovering (a hovering vehicle flies again); ignored on the ground and in take-off or
        landing."""
        self.advance_to(now)
        arr = np.array(u, dtype=float)
        if arr.shape != self.u_min.shape or not all_finite(arr):
            raise DriverError(f"sim: command must be {self.u_min.size} finite numbers, got {u!r}")
        self._u = arr
        self._yaw_rate = float(yaw_rate_rad_s)
        self._last_send_s = now
        if self.state == FlightState.HOVERING:
            self.state = FlightState.FLYING
        self._command(now)

    def hover(self, now: float) -> None:
        """Stop at `now`: zero velocity, or (AR.Drone) brake to a stop."""
        self.advance_to(now)
        self._hover()
        self._command(now)

    def _hover(self) -> None:
        self._u = self.vehicle.plant.hover_input()
        self._yaw_rate = 0.0
        if self.state == FlightState.FLYING:
            self.state = FlightState.HOVERING

    def takeoff(self, now: float) -> None:
        """Start the motors and climb to takeoff_m (from the ground only)."""
        self.advance_to(now)
        if self.state != FlightState.LANDED:
            return
        self.vehicle.motors_on = True
        self.state = FlightState.TAKING_OFF
        self._command(now)

    def land(self, now: float) -> None:
        """Descend and stop the motors on the ground."""
        self.advance_to(now)
        if self.state in (FlightState.LANDED, FlightState.EMERGENCY):
            return
        self.state = FlightState.LANDING
        self._command(now)

    def emergency(self, now: float) -> None:
        """Motors off at once: the vehicle falls."""
        self.advance_to(now)
        self.vehicle.motors_on = False
        self.state = FlightState.EMERGENCY

    # -- outputs ---------------------------------------------------------------------------
    @property
    def latest(self) -> Sample | None:
        """The newest pose sample taken at a tick (dropped ones keep the one before)."""
        return self._sample
