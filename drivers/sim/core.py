"""The simulated vehicle's pure core: the true dynamics, integrated apart from any filter.

A `SimVehicle` owns a plant (any object with the `Plant` protocol: the avoidance models have
it, and groundstation passes one in, so that drivers never import the avoidance core) and
flies it in the world frame. Everything that separates a real flight from a model is here,
seeded from one `numpy.random.Generator`: command latency, a command rate lower than the
caller's, actuator saturation at the plant's bounds, gusts, pose noise, pose delay and dropped
poses, and a floor the vehicle rests on. Time is an argument: `advance_to(now)` integrates to
`now` in fixed steps, as fast as the caller calls it.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.spatial.transform import Rotation

from drivers.errors import DriverError
from drivers.types import FlightState, Telemetry, rotate_z

FloatArray = np.ndarray
GRAVITY_M_S2 = 9.81


class Plant(Protocol):
    """The true dynamics. States start (p (3,), v (3,)) in the heading frame (the world turned
    by the yaw), and with 9 or more states x[6:9] is the attitude as a rotation vector relative
    to that frame; inputs are clipped to [u_min, u_max]."""

    @property
    def n_x(self) -> int: ...

    u_min: FloatArray
    u_max: FloatArray

    def advance(self, x: FloatArray, u: FloatArray, dt: float, substeps: int = 4) -> FloatArray:
        """The state after dt under constant u."""
        ...

    def hover_input(self) -> FloatArray: ...


@dataclass(frozen=True)
class SimConfig:
    """How far the simulated flight is from the ideal; all off by default.

    step_s: integration step. command_latency_s: time from `command()` to the actuators.
    command_period_s: the vehicle takes a new command at most this often (0: every step).
    pose_noise_m: standard deviation of each observed position coordinate (velocity noise is
    this over 0.1 s). pose_delay_s: age of an observation. pose_dropout: probability that an
    observation is missing. gust_m_s2: standard deviation of a wind acceleration that varies
    with a 0.5 s correlation time. floor_z_m: the ground (None: no ground).
    """

    step_s: float = 0.005
    command_latency_s: float = 0.0
    command_period_s: float = 0.0
    pose_noise_m: float = 0.0
    pose_delay_s: float = 0.0
    pose_dropout: float = 0.0
    gust_m_s2: float = 0.0
    floor_z_m: float | None = 0.0

    def __post_init__(self) -> None:
        for name in (
            "command_latency_s",
            "command_period_s",
            "pose_noise_m",
            "pose_delay_s",
            "gust_m_s2",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise DriverError(f"sim config: {name} must be a finite number >= 0, got {value}")
        if not (0 < self.step_s <= 0.1):
            raise DriverError(f"sim config: step_s must be in (0, 0.1], got {self.step_s}")
        if not (0 <= self.pose_dropout < 1):
            raise DriverError(
                f"sim config: pose_dropout must be in [0, 1), got {self.pose_dropout}"
            )


GUST_CORRELATION_S = 0.5


class SimVehicle:
    """A vehicle flown in simulated time. The true state is `truth()`; what a sensor sees is
    `observe(now)`. `clearance(p)` (optional) is the distance from position p (3,) to the
    nearest obstacle minus the vehicle's radius; its minimum over the flight is kept."""

    def __init__(
        self,
        plant: Plant,
        x0: FloatArray,
        *,
        yaw_rad: float = 0.0,
        config: SimConfig | None = None,
        rng: np.random.Generator | None = None,
        clearance: Callable[[FloatArray], float] | None = None,
        t0_s: float = 0.0,
        motors_on: bool = True,
    ) -> None:
        self.plant = plant
        self.config = config or SimConfig()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        x = np.array(x0, dtype=float)
        if x.shape != (plant.n_x,) or not np.all(np.isfinite(x)):
            raise DriverError(f"sim: start state must be {plant.n_x} finite numbers, got {x0!r}")
        self._x = x  # position and velocity in the world frame, the rest as the plant has it
        self._yaw = float(yaw_rad)
        self._yaw_rate = 0.0
        self.t_s = float(t0_s)
        self.motors_on = motors_on
        self._clearance = clearance
        self.min_clearance_m = math.inf if clearance is None else float(clearance(x[:3]))
        self._pending: deque[tuple[float, FloatArray, float]] = deque()
        self._applied = plant.hover_input()
        self._applied_yaw_rate = 0.0
        self._next_accept_s = self.t_s
        self._gust = np.zeros(3)
        self._history: deque[tuple[float, FloatArray, float]] = deque()
        self._record()

    # -- inputs ----------------------------------------------------------------------------
    def command(self, u: FloatArray, now: float, yaw_rate_rad_s: float = 0.0) -> None:
        """The input u (the plant's, heading frame) and a yaw rate, sent at `now`: it reaches
        the actuators after the latency, clipped to the plant's bounds."""
        arr = np.asarray(u, dtype=float)
        if arr.shape != self.plant.u_min.shape or not np.all(np.isfinite(arr)):
            raise DriverError(f"sim: command must be {arr.size} finite numbers, got {u!r}")
        if not math.isfinite(yaw_rate_rad_s):
            raise DriverError(f"sim: yaw rate is not finite: {yaw_rate_rad_s}")
        self._pending.append((now + self.config.command_latency_s, arr.copy(), yaw_rate_rad_s))

    # -- time ------------------------------------------------------------------------------
    def advance_to(self, now: float) -> None:
        """Integrate from the current time to `now` (no-op when `now` is not later)."""
        h = self.config.step_s
        while self.t_s + 1e-12 < now:
            dt = min(h, now - self.t_s)
            self._take_command()
            self._step(dt)
            self.t_s += dt
            self._record()

    def _take_command(self) -> None:
        while self._pending and self._pending[0][0] <= self.t_s + 1e-12:
            if self.t_s + 1e-12 < self._next_accept_s:
                break
            _, u, yaw_rate = self._pending.popleft()
            if self._pending and self._pending[0][0] <= self.t_s + 1e-12:
                continue  # a newer command is already due: the vehicle sees only the newest
            self._applied = np.clip(u, self.plant.u_min, self.plant.u_max)
            self._applied_yaw_rate = yaw_rate
            if self.config.command_period_s > 0:
                self._next_accept_s = self.t_s + self.config.command_period_s

    def _step(self, dt: float) -> None:
        x = self._x
        cfg = self.config
        if cfg.gust_m_s2 > 0:
            a = dt / GUST_CORRELATION_S
            self._gust += -a * self._gust + cfg.gust_m_s2 * math.sqrt(2 * a) * self.rng.normal(
                size=3
            )
        if self.motors_on:
            xh = x.copy()
            xh[0:3] = rotate_z(x[0:3], -self._yaw)
            xh[3:6] = rotate_z(x[3:6], -self._yaw)
            xh = self.plant.advance(xh, self._applied, dt, 1)
            x = xh.copy()
            x[0:3] = rotate_z(xh[0:3], self._yaw)
            x[3:6] = rotate_z(xh[3:6], self._yaw)
            x[3:6] += self._gust * dt
            self._yaw = math.remainder(self._yaw + self._applied_yaw_rate * dt, math.tau)
        else:  # falling or resting: no thrust, no attitude control
            x = x.copy()
            x[2] += x[5] * dt - 0.5 * GRAVITY_M_S2 * dt * dt
            x[0:2] += x[3:5] * dt
            x[5] -= GRAVITY_M_S2 * dt
        floor = cfg.floor_z_m
        if floor is not None and x[2] <= floor:
            x[2] = floor
            x[5] = max(x[5], 0.0)
            if not self.motors_on:
                x[3:5] = 0.0  # resting on the ground
        if not np.all(np.isfinite(x)):
            raise DriverError(f"sim: the plant diverged at t={self.t_s:.3f} s")
        self._x = x
        if self._clearance is not None:
            self.min_clearance_m = min(self.min_clearance_m, float(self._clearance(x[:3])))

    def _record(self) -> None:
        keep = self.config.pose_delay_s + 0.5
        self._history.append((self.t_s, self._x.copy(), self._yaw))
        while len(self._history) > 2 and self._history[1][0] < self.t_s - keep:
            self._history.popleft()

    # -- outputs ---------------------------------------------------------------------------
    @property
    def state(self) -> FloatArray:
        """The true state: position and velocity in the world frame, the rest as the plant's."""
        return self._x.copy()

    @property
    def yaw_rad(self) -> float:
        return self._yaw

    @property
    def on_ground(self) -> bool:
        floor = self.config.floor_z_m
        return floor is not None and self._x[2] <= floor + 1e-9 and self._x[5] <= 0.0

    def clearance_now(self) -> float | None:
        """The clearance at the true position now, None without a clearance function."""
        return None if self._clearance is None else float(self._clearance(self._x[:3]))

    @property
    def collided(self) -> bool:
        return self.min_clearance_m < 0.0

    def heading_state(self) -> FloatArray:
        """The true state with position and velocity in the heading frame, as the filter's
        models take it."""
        x = self._x.copy()
        x[0:3] = rotate_z(self._x[0:3], -self._yaw)
        x[3:6] = rotate_z(self._x[3:6], -self._yaw)
        return x

    def truth(self) -> Telemetry:
        return self._telemetry(self.t_s, self._x, self._yaw)

    def observe(self, now: float) -> Telemetry | None:
        """What a pose sensor reports at `now` (integrate to `now` first): the state
        pose_delay_s old, with noise; None when this observation is dropped."""
        cfg = self.config
        if cfg.pose_dropout > 0 and self.rng.random() < cfg.pose_dropout:
            return None
        target = now - cfg.pose_delay_s
        _, x, yaw = self._history[0]
        for entry in self._history:
            if entry[0] <= target + 1e-12:
                _t, x, yaw = entry
            else:
                break
        x = x.copy()
        if cfg.pose_noise_m > 0:
            x[0:3] += self.rng.normal(0.0, cfg.pose_noise_m, 3)
            x[3:6] += self.rng.normal(0.0, cfg.pose_noise_m / 0.1, 3)
        return self._telemetry(now, x, yaw)

    def _telemetry(self, t: float, x: FloatArray, yaw: float) -> Telemetry:
        if len(x) >= 9:
            rot = Rotation.from_euler("z", yaw) * Rotation.from_rotvec(x[6:9])
        else:
            rot = Rotation.from_euler("z", yaw)
        floor = self.config.floor_z_m
        if not self.motors_on:
            state = FlightState.LANDED if self.on_ground else FlightState.EMERGENCY
        else:
            state = FlightState.FLYING
        return Telemetry(
            t_s=t,
            flight_state=state,
            position_m=x[0:3].copy(),
            velocity_m_s=x[3:6].copy(),
            attitude_xyzw=rot.as_quat(),
            yaw_rad=yaw,
            altitude_m=float(x[2] - (floor or 0.0)),
            position_t_s=t,
            velocity_t_s=t,
        )
