"""The simulated vehicle's pure core: the true dynamics, integrated apart from any filter.

This is the project's one simulator: the closed loop of the campaign and the scenarios
(`groundstation.closedloop`), the `sim://` driver, the AR.Drone emulator and the MAVLink SITL
vehicle all fly a `SimVehicle`. It owns a plant (any object with the `Plant` protocol: the
avoidance models have it, and groundstation passes one in, so that drivers never import the
avoidance core) and flies it in the world frame. Everything that separates a real flight from a
model is here, seeded from one `numpy.random.Generator` (two independent streams drawn from it:
the gusts, and the pose sensor's noise and dropouts):

- frames: the vehicle runs its own loop every `frame_s` (the AR.Drone's and an autopilot's
  fixed-rate control loop); a command takes effect at the first frame after it arrives, and the
  state, the gusts and the recorded poses advance frame by frame (in RK4 steps of `step_s`);
- command latency, and a command rate lower than the caller's (`command_period_s`);
- actuator saturation at the plant's bounds;
- gusts: a wind acceleration with a 0.5 s correlation time (an Ornstein-Uhlenbeck process,
  drawn exactly per frame), `gust_m_s2` its standard deviation;
- the pose sensor: noise, delay (the pose of `pose_delay_s` ago, interpolated between frames,
  stamped with that time) and dropped poses;
- a floor the vehicle rests on.

Time is an argument: `advance_to(now)` integrates the frames that end by `now`, as fast as
the caller calls it. What a flight does depends only on when each command arrived and what it
was, never on how often the caller advanced or looked: a driver polled at any rate and the
campaign's loop fly the same flight from the same seed.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np

from drivers.errors import DriverError
from drivers.types import FlightState, Telemetry, all_finite, rotate_z
from estimation import quaternion_from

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

    frame_s: the vehicle's own loop period (commands take effect, and the state is known, at
    its frames). step_s: the RK4 step within a frame. command_latency_s: time from `command()`
    to the actuators. command_period_s: the vehicle takes a new command at most this often
    (0: every frame). pose_noise_m: standard deviation of each observed position coordinate
    (velocity noise is this over 0.1 s). pose_delay_s: age of an observation. pose_dropout:
    probability that an observation is missing. gust_m_s2: standard deviation of a wind
    acceleration that varies with a 0.5 s correlation time. floor_z_m: the ground (None: no
    ground).
    """

    frame_s: float = 0.02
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
        if not (math.isfinite(self.frame_s) and self.step_s <= self.frame_s <= 0.1):
            raise DriverError(
                f"sim config: frame_s must be in [step_s, 0.1] = [{self.step_s}, 0.1], "
                f"got {self.frame_s}"
            )
        if not (0 <= self.pose_dropout < 1):
            raise DriverError(
                f"sim config: pose_dropout must be in [0, 1), got {self.pose_dropout}"
            )
        if self.floor_z_m is not None and not math.isfinite(self.floor_z_m):
            raise DriverError(f"sim config: floor_z_m must be finite or None, got {self.floor_z_m}")


GUST_CORRELATION_S = 0.5


class Sample(NamedTuple):
    """One pose as the sensor saw it: t_s, the time it shows (the capture time); x (n_x,):
    position and velocity in the world frame (with noise), the rest as the plant has it;
    yaw_rad."""

    t_s: float
    x: FloatArray
    yaw_rad: float


class SimVehicle:
    """A vehicle flown in simulated time. The true state is `truth()`; what a sensor sees is
    `observe(now)`. `clearance(p)` (optional) is the distance from position p (3,) to the
    nearest obstacle minus the vehicle's radius; its minimum over the flight's frames is kept.
    """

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
        # one stream for the wind, one for the pose sensor: how often a caller looks does not
        # change the gusts the vehicle meets
        self._gust_rng, self._pose_rng = self.rng.spawn(2)
        x = np.array(x0, dtype=float)
        if x.shape != (plant.n_x,) or not np.all(np.isfinite(x)):
            raise DriverError(f"sim: start state must be {plant.n_x} finite numbers, got {x0!r}")
        self._x = x  # position and velocity in the world frame, the rest as the plant has it
        self._yaw = float(yaw_rad)
        self.t_s = float(t0_s)  # the time of the last frame: the state's time
        self._t0 = self.t_s
        self._frames = 0
        self._substeps = max(1, round(self.config.frame_s / self.config.step_s))
        self.motors_on = motors_on
        self._clearance = clearance
        self.min_clearance_m = math.inf if clearance is None else float(clearance(x[:3]))
        self._pending: deque[tuple[float, FloatArray, float]] = deque()
        self._applied = np.clip(plant.hover_input(), plant.u_min, plant.u_max)
        self._applied_yaw_rate = 0.0
        self._next_accept_s = self.t_s
        self._gust = np.zeros(3)
        self._gust_dt = math.nan  # the frame length the two coefficients below are for
        self._gust_decay = self._gust_gain = 0.0
        self._history: deque[tuple[float, FloatArray, float]] = deque()
        self._keep_s = self.config.pose_delay_s + 2 * self.config.frame_s + 0.5
        self._record()

    # -- inputs ----------------------------------------------------------------------------
    def command(self, u: FloatArray, now: float, yaw_rate_rad_s: float = 0.0) -> None:
        """The input u (the plant's, heading frame) and a yaw rate, sent at `now`: it reaches
        the actuators at the first frame after the latency, clipped to the plant's bounds."""
        arr = np.array(u, dtype=float)
        if arr.shape != self.plant.u_min.shape or not all_finite(arr):
            raise DriverError(f"sim: command must be {arr.size} finite numbers, got {u!r}")
        if not math.isfinite(yaw_rate_rad_s):
            raise DriverError(f"sim: yaw rate is not finite: {yaw_rate_rad_s}")
        self._queue(arr, now, yaw_rate_rad_s)

    def _queue(self, u: FloatArray, now: float, yaw_rate_rad_s: float) -> None:
        """command() for an input already checked (finite, the plant's shape), not to be
        changed by the caller afterwards (SimFlight's)."""
        self._pending.append((now + self.config.command_latency_s, u, yaw_rate_rad_s))

    # -- time ------------------------------------------------------------------------------
    def advance_to(self, now: float) -> None:
        """Integrate every frame that ends by `now` (to 1 ns); the state stays at the last
        frame's end until the next one is complete."""
        f = self.config.frame_s
        while True:
            t_next = self._t0 + (self._frames + 1) * f
            if t_next > now + 1e-9:
                return
            if self._pending:
                self._take_command()
            self._step(t_next - self.t_s)
            self._frames += 1
            self.t_s = t_next
            self._record()

    def _take_command(self) -> None:
        t = self.t_s + 1e-9
        if t < self._next_accept_s:
            return
        newest = None
        while self._pending and self._pending[0][0] <= t:
            newest = self._pending.popleft()  # the vehicle sees only the newest one due
        if newest is None:
            return
        _, u, yaw_rate = newest
        self._applied = np.minimum(np.maximum(u, self.plant.u_min), self.plant.u_max)
        self._applied_yaw_rate = yaw_rate
        if self.config.command_period_s > 0:
            self._next_accept_s = self.t_s + self.config.command_period_s

    def _step(self, dt: float) -> None:
        x = self._x
        cfg = self.config
        gust = None
        if cfg.gust_m_s2 > 0:
            # the Ornstein-Uhlenbeck wind drawn exactly over the frame; its mean over the
            # frame pushes the vehicle
            if dt != self._gust_dt:
                decay = math.exp(-dt / GUST_CORRELATION_S)
                self._gust_dt, self._gust_decay = dt, decay
                self._gust_gain = cfg.gust_m_s2 * math.sqrt(1.0 - decay * decay)
            old = self._gust
            self._gust = old * self._gust_decay + self._gust_rng.normal(0.0, self._gust_gain, 3)
            gust = 0.5 * (old + self._gust)
        if self.motors_on:
            yaw = self._yaw
            if yaw == 0.0:
                x = self.plant.advance(x, self._applied, dt, self._substeps)
            else:
                xh = x.copy()
                xh[0:3] = rotate_z(x[0:3], -yaw)
                xh[3:6] = rotate_z(x[3:6], -yaw)
                xh = self.plant.advance(xh, self._applied, dt, self._substeps)
                x = xh.copy()
                x[0:3] = rotate_z(xh[0:3], yaw)
                x[3:6] = rotate_z(xh[3:6], yaw)
            if self._applied_yaw_rate != 0.0:
                self._yaw = math.remainder(yaw + self._applied_yaw_rate * dt, math.tau)
        else:  # falling or resting: no thrust, no attitude control
            x = x.copy()
            x[2] += x[5] * dt - 0.5 * GRAVITY_M_S2 * dt * dt
            x[0:2] += x[3:5] * dt
            x[5] -= GRAVITY_M_S2 * dt
        if gust is not None:
            x[0:3] += (0.5 * dt * dt) * gust
            x[3:6] += dt * gust
        floor = cfg.floor_z_m
        if floor is not None and x[2] <= floor:
            x[2] = floor
            x[5] = max(x[5], 0.0)
            if not self.motors_on:
                x[3:5] = 0.0  # resting on the ground
        if not all_finite(x):
            raise DriverError(f"sim: the plant diverged at t={self.t_s:.3f} s")
        self._x = x
        if self._clearance is not None:
            self.min_clearance_m = min(self.min_clearance_m, float(self._clearance(x[:3])))

    def _record(self) -> None:
        hist = self._history
        hist.append((self.t_s, self._x, self._yaw))
        if len(hist) > 2 and hist[1][0] < self.t_s - self._keep_s:
            hist.popleft()  # (one frame in, one out: the window stays keep_s long)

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

    def restart_clearance(self) -> None:
        """Measure the smallest clearance from now on (say, once airborne: a vehicle standing
        on the floor is inside the floor's clearance)."""
        c = self.clearance_now()
        self.min_clearance_m = math.inf if c is None else c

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
        return self._telemetry(self.t_s, self.t_s, self._x, self._yaw)

    def sample(self, now: float, *, dropout: bool = True) -> Sample | None:
        """What a pose sensor reports at `now` (advance to `now` first): the state of
        pose_delay_s before (interpolated between frames; never later than the last frame),
        with noise; None when this observation is dropped (never with dropout=False)."""
        cfg = self.config
        rng = self._pose_rng
        if dropout and cfg.pose_dropout > 0 and rng.random() < cfg.pose_dropout:
            return None
        target = min(now - cfg.pose_delay_s, self.t_s)
        hist = self._history
        t1, x1, yaw1 = hist[-1]
        if target < t1 - 1e-12:
            i = len(hist) - 1
            while i > 0 and hist[i - 1][0] > target:
                i -= 1
            if i == 0:
                t1, x1, yaw1 = hist[0]
                target = t1
            else:
                t0, x0, yaw0 = hist[i - 1]
                t1, x1, yaw1 = hist[i]
                w = (target - t0) / (t1 - t0)
                x1 = x0 + w * (x1 - x0)
                yaw1 = yaw0 + w * math.remainder(yaw1 - yaw0, math.tau)
        else:
            target = t1
        x = x1.copy()
        if cfg.pose_noise_m > 0:
            x[0:3] += rng.normal(0.0, cfg.pose_noise_m, 3)
            x[3:6] += rng.normal(0.0, cfg.pose_noise_m / 0.1, 3)
        return Sample(target, x, yaw1)

    def observe(self, now: float) -> Telemetry | None:
        """`sample(now)` as telemetry: received at `now`, the position and the velocity
        stamped with the time they show."""
        s = self.sample(now)
        return None if s is None else self.sample_telemetry(s, now, s.t_s)

    def sample_telemetry(self, s: Sample, received_s: float, shows_s: float) -> Telemetry:
        """A pose sample as telemetry, received at received_s, its position and velocity
        stamped shows_s (both on the caller's clock)."""
        return self._telemetry(received_s, shows_s, s.x, s.yaw_rad)

    def _telemetry(self, t: float, t_pose: float, x: FloatArray, yaw: float) -> Telemetry:
        if len(x) >= 9:  # Rz(yaw) exp(r)
            q = quaternion_from(x[6:9], yaw)
        else:
            q = np.array([0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)])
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
            attitude_xyzw=q,
            yaw_rad=yaw,
            altitude_m=float(x[2] - (floor or 0.0)),
            position_t_s=t_pose,
            velocity_t_s=t_pose,
        )
