"""Vehicle models: state x, input u, dynamics f(x, u), position p = c(x), input bounds.

Every state starts with position p (3,) and velocity v (3,) in the filter's heading frame: the
world's ENU axes turned about z by the vehicle's yaw psi, so that the operator's roll/pitch or
velocity sticks act along the body's forward/left axes at any heading (eq. 4.6; the filter turns
the predicted path instead of the world, which is the same thing and cheaper).
"""

from __future__ import annotations

import dataclasses
import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from scipy.linalg import expm

from avoidance import dynamics, fastloop
from avoidance.errors import InvalidInputError
from avoidance.finite import all_finite

FloatArray = np.ndarray

# the RK4 step of a model's predicted paths when the filter's configuration names none
# (VehicleModel.step_s): 25 ms, every model's step before 2026-12-25; LONG_STEP_S the
# longest a model asks for
DEFAULT_STEP_S = 0.025
LONG_STEP_S = 0.05


@dataclass(frozen=True)
class Prediction:
    """A predicted path over the horizon, in the heading frame, for one constant input.

    times (K+1,) s; positions, velocities (K+1, 3); gp, gv (K+1, 3, m): the derivatives of
    p(t_k) and v(t_k) with respect to the input (G(t) of eq. 3.7, and its velocity analogue).
    """

    times: FloatArray
    positions: FloatArray
    velocities: FloatArray
    gp: FloatArray
    gv: FloatArray


class VehicleModel(ABC):
    """The contract every model keeps; shapes are (n_x,) for states and (n_u,) for inputs."""

    name: str
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    u_min: FloatArray
    u_max: FloatArray

    @property
    def n_x(self) -> int:
        return len(self.state_names)

    @property
    def n_u(self) -> int:
        return len(self.input_names)

    @abstractmethod
    def f(self, x: FloatArray, u: FloatArray) -> FloatArray:
        """dx/dt at state x (n_x,) under input u (n_u,)."""

    def world_acceleration(self, x: FloatArray, u: FloatArray, heading_rad: float) -> FloatArray:
        """The acceleration (3,) m/s^2, world ENU, that input u gives at state x (world
        position and velocity, the model's other states as the filter is given them) at yaw
        heading_rad: dv/dt of the model in its heading frame (eq. 4.6), turned back. What a
        command asks of the vehicle, for a state estimator's prediction
        (estimation.StateAssembler.add_acceleration)."""
        xh = np.array(x, dtype=float)
        xh[0:3] = 0.0
        c, s = math.cos(heading_rad), math.sin(heading_rad)
        vx, vy = xh[3:5].tolist()  # (Python floats: the same arithmetic, without numpy scalars)
        xh[3], xh[4] = c * vx + s * vy, -s * vx + c * vy
        a0, a1, a2 = self.f(xh, np.asarray(u, dtype=float))[3:6].tolist()
        return np.array([c * a0 - s * a1, s * a0 + c * a1, a2])

    def position(self, x: FloatArray) -> FloatArray:
        """p = c(x) (eq. 3.5): the first three states, metres."""
        return np.asarray(x[:3], dtype=float)

    def velocity(self, x: FloatArray) -> FloatArray:
        """The velocity states x[3:6], m/s."""
        return np.asarray(x[3:6], dtype=float)

    def hover_input(self) -> FloatArray:
        """The input that holds the vehicle still at hover."""
        return np.zeros(self.n_u)

    # Whether what a command asks of this model (world_acceleration) is near enough what the
    # real vehicle does within the next tick to be fed to the state estimator's prediction
    # (avoidance.policy.commanded_acceleration). False unless a model's response was
    # identified on its vehicle, delay and all: a state estimator that trusts a command's
    # acceleration the vehicle gives only later believes it slowing before it does
    commands_predict_acceleration: bool = False

    # Whether a loop measures this model's error in flight and predicts with it by default
    # (estimation.DisturbanceObserver, SafetyFilter.set_disturbance): the observer compares
    # the acceleration seen with the model's for the command in force (for a model with a
    # command delay, the one sent that long ago), so it needs a model whose response to that
    # command is what the vehicle does within the next tick. The AR.Drone's acceleration is
    # mostly its tilt, a measured state. The velocity vehicle's model lacks an autopilot's
    # shaping of a setpoint (0.3-0.5 s on ArduCopter): the observer reads that shaping as a
    # push, and where the vehicle is later than the model is told (0.3 s in the simulator)
    # the campaign collided in 15 flights of 200 with the observer, 3 without (README: "The
    # model's error", "For the AR.Drone only"): off for it
    disturbance_observable: bool = False

    # Whether the dynamics saturate inside the input bounds (an acceleration limit): there an
    # input far from the state has no gradient along what it already asks, so the filter
    # linearizes once more from hover when the halfspaces at the operator's input allow
    # nothing, and checks an infeasible answer on its real path (SafetyFilter.__call__)
    saturating: bool = False

    @property
    def command_delay_s(self) -> float:
        """How long after an input is sent the vehicle starts to follow it, as the model
        assumes (VelocityParams.command_delay_s); 0: at once."""
        return 0.0

    @property
    def step_s(self) -> float:
        """The RK4 step the filter predicts this model's paths with when its configuration
        names none (FilterConfig.dt_s None): short enough for the model's fastest response.
        DEFAULT_STEP_S (25 ms) unless a model says otherwise."""
        return DEFAULT_STEP_S

    def stopping_time_s(self, velocity: FloatArray) -> float:
        """How long the vehicle takes to stop from this velocity (3,) m/s, braking as hard as
        its inputs allow (the filter's horizon is at least this: FilterConfig.stop_margin_s).
        0 for a model that does not say (its horizon is tau, whatever the speed)."""
        return 0.0

    def velocity_input(self, v: FloatArray) -> FloatArray | None:
        """The input that asks for the velocity v (heading frame, m/s), where the model's
        input is a velocity setpoint; None otherwise."""
        return None

    def input_velocity(self, u: FloatArray) -> FloatArray | None:
        """The velocity (heading frame, m/s) the input u asks for, where the model's input is
        a velocity setpoint; None otherwise."""
        return None

    def default_weight(self) -> FloatArray:
        """R of eq. 3.4: each input weighted by the inverse square of its half range, so that a
        change is measured as a fraction of full stick whatever its unit."""
        half = 0.5 * (self.u_max - self.u_min)
        return np.diag(1.0 / half**2)

    @abstractmethod
    def predict(self, x: FloatArray, u: FloatArray, tau: float, dt: float) -> Prediction:
        """The path p(t), v(t) for t in [0, tau] at steps dt, with its input sensitivities."""

    def predict_path(
        self, x: FloatArray, u: FloatArray, tau: float, dt: float
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """times (K+1,), positions and velocities (K+1, 3) only, without sensitivities."""
        pr = self.predict(x, u, tau, dt)
        return pr.times, pr.positions, pr.velocities

    def sensitivities(
        self,
        x: FloatArray,
        u: FloatArray,
        tau: float,
        dt: float,
        positions: FloatArray,
        velocities: FloatArray,
    ) -> tuple[FloatArray, FloatArray]:
        """gp, gv (K+1, 3, m) of predict(), for a path already predicted by predict_path()
        (positions, velocities as it returned them: a model may reuse them)."""
        pr = self.predict(x, u, tau, dt)
        return pr.gp, pr.gv

    def advance(self, x: FloatArray, u: FloatArray, dt: float, substeps: int = 4) -> FloatArray:
        """The state after dt under constant u (RK4 in substeps steps): a plant step."""
        h = dt / substeps
        xs = np.asarray(x, dtype=float)
        for _ in range(substeps):
            k1 = self.f(xs, u)
            k2 = self.f(xs + 0.5 * h * k1, u)
            k3 = self.f(xs + 0.5 * h * k2, u)
            k4 = self.f(xs + h * k3, u)
            xs = xs + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        return xs

    def check_state(self, x: object) -> FloatArray:
        arr = np.asarray(x, dtype=float)
        if arr.shape != (self.n_x,):
            raise InvalidInputError(
                f"{self.name}: state must have shape ({self.n_x},), got {arr.shape}"
            )
        if not all_finite(arr):
            raise InvalidInputError(f"{self.name}: state is not finite: {arr.tolist()}")
        return arr

    def check_input(self, u: object) -> FloatArray:
        arr = np.asarray(u, dtype=float)
        if arr.shape != (self.n_u,):
            raise InvalidInputError(
                f"{self.name}: input must have shape ({self.n_u},), got {arr.shape}"
            )
        if not all_finite(arr):
            raise InvalidInputError(f"{self.name}: input is not finite: {arr.tolist()}")
        return arr


@lru_cache(maxsize=64)
def _steps(tau: float, dt: float) -> tuple[int, float]:
    """Number of integration steps and the step that divides tau exactly."""
    if not (np.isfinite(tau) and tau > 0):
        raise InvalidInputError(f"horizon tau must be a positive number of seconds, got {tau}")
    if not (np.isfinite(dt) and dt > 0):
        raise InvalidInputError(f"step dt must be a positive number of seconds, got {dt}")
    n = max(1, round(tau / dt))
    return n, tau / n


@lru_cache(maxsize=64)
def _times(n: int, step: float) -> FloatArray:
    t = np.arange(n + 1) * step
    t.setflags(write=False)
    return t


class RK4Model(VehicleModel):
    """A nonlinear model integrated by RK4; G(t) by forward differences (section 4.3).

    A subclass sets `_kernel` to a numba kernel f(x, u, params, dx_out) (x starts with p, v in
    the heading frame) and `_params` (a float array) per instance; the RK4 integrators and the
    filter's compiled iteration are made for that kernel when the class is defined, named
    after it (dynamics.kernel_tag), so that any number of models share numba's cache safely.
    """

    _params: FloatArray
    # where _params holds a constant acceleration (3,) in the heading frame that the kernel
    # adds to dv/dt (the air and the model's error: SafetyFilter.set_disturbance); None for a
    # kernel that takes none
    disturbance_slot: int | None = None
    # a numba kernel f(x, u, params, dx_out) set by each subclass; the rest made for it
    _kernel: Callable[..., None]
    _sensitivity: Callable[..., tuple[FloatArray, FloatArray, FloatArray, FloatArray]]
    _gradients: Callable[..., tuple[FloatArray, FloatArray]]
    _path: Callable[..., tuple[FloatArray, FloatArray]]
    _advance: Callable[..., FloatArray]
    # the filter's iteration compiled for this model (avoidance.fastloop)
    _filter_loop: Callable[..., tuple[object, ...]]
    _fallback_search: Callable[..., tuple[int, int]]
    _family_bisect: Callable[..., tuple[bool, float]]
    integrators: dynamics.Integrators

    def __init_subclass__(cls, **kwargs: object) -> None:
        super().__init_subclass__(**kwargs)
        kernel = cls.__dict__.get("_kernel")
        if kernel is None:
            return
        f = kernel.__func__ if isinstance(kernel, staticmethod) else kernel
        names = getattr(cls, "state_names", None)
        ig = dynamics.integrators_for(f, len(names) if isinstance(names, tuple) else None)
        cls.integrators = ig
        cls._sensitivity = staticmethod(ig.sensitivity)
        cls._gradients = staticmethod(ig.gradients)
        cls._path = staticmethod(ig.path)
        cls._advance = staticmethod(ig.advance)
        loop, search, bisect = fastloop.filter_loop_for(ig)
        cls._filter_loop = staticmethod(loop)
        cls._fallback_search = staticmethod(search)
        cls._family_bisect = staticmethod(bisect)

    def advance(self, x: FloatArray, u: FloatArray, dt: float, substeps: int = 4) -> FloatArray:
        return type(self)._advance(
            np.ascontiguousarray(x, dtype=float),
            np.ascontiguousarray(u, dtype=float),
            self._params,
            dt / substeps,
            substeps,
        )

    def f(self, x: FloatArray, u: FloatArray) -> FloatArray:
        dx = np.empty(self.n_x)
        type(self)._kernel(
            np.ascontiguousarray(x, dtype=float),
            np.ascontiguousarray(u, dtype=float),
            self._params,
            dx,
        )
        return dx

    def _difference_steps(self) -> FloatArray:
        """Forward-difference steps: near the optimum, sqrt(machine epsilon) of each input's
        range."""
        return 1e-7 * (self.u_max - self.u_min)

    def predict(self, x: FloatArray, u: FloatArray, tau: float, dt: float) -> Prediction:
        n, step = _steps(tau, dt)
        pos, vel, gp, gv = type(self)._sensitivity(
            np.ascontiguousarray(x, dtype=float),
            np.ascontiguousarray(u, dtype=float),
            self._params,
            step,
            n,
            self._difference_steps(),
        )
        return Prediction(_times(n, step), pos, vel, gp, gv)

    def sensitivities(
        self,
        x: FloatArray,
        u: FloatArray,
        tau: float,
        dt: float,
        positions: FloatArray,
        velocities: FloatArray,
    ) -> tuple[FloatArray, FloatArray]:
        # only the perturbed paths: the nominal one is given
        n, step = _steps(tau, dt)
        gp, gv = type(self)._gradients(
            np.ascontiguousarray(x, dtype=float),
            np.ascontiguousarray(u, dtype=float),
            self._params,
            step,
            n,
            self._difference_steps(),
            positions,
            velocities,
        )
        return gp, gv

    def predict_path(
        self, x: FloatArray, u: FloatArray, tau: float, dt: float
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        n, step = _steps(tau, dt)
        pos, vel = type(self)._path(
            np.ascontiguousarray(x, dtype=float),
            np.ascontiguousarray(u, dtype=float),
            self._params,
            step,
            n,
        )
        return _times(n, step), pos, vel


@dataclass(frozen=True)
class ArDroneParams:
    """Gains of eq. 4.1-4.4 and the input limits, SI units.

    The attitude loop r'' = k_p2 (u - r) - k_d r' is a second-order system with
    omega_n = sqrt(k_p2) = 14.1 rad/s and zeta = k_d / (2 omega_n) = 0.85: it settles (2 %) in
    4 / (zeta omega_n) = 0.33 s with 1 % overshoot, the few tenths of a second the AR.Drone's own
    attitude controller takes. k_p1 = 4 1/s gives the vertical-speed loop a 0.25 s time constant;
    k_drag = 0.5 1/s puts the top speed at 12 degrees of tilt at g tan(0.21)/0.5 = 4.2 m/s, the
    order of an AR.Drone 2.0 indoors (the limit here is 0.35 rad; the drone allows up to 0.52).
    These are engineering choices, not an identification: fit
    them to flight logs before trusting a tau chosen with them.
    """

    k_drag: float = 0.5
    k_p1: float = 4.0
    k_p2: float = 200.0
    k_d: float = 24.0
    k_p3: float = 5.0
    g: float = 9.81
    max_tilt_rad: float = 0.35
    max_vz_m_s: float = 0.7
    tilt_compensation: bool = True

    def vector(self) -> FloatArray:
        return np.array(
            [
                self.k_drag,
                self.k_p1,
                self.k_p2,
                self.k_d,
                self.k_p3,
                self.g,
                1.0 if self.tilt_compensation else 0.0,
                0.0,  # the disturbance's acceleration (ArDroneModel.disturbance_slot)
                0.0,
                0.0,
            ]
        )


class ArDroneModel(RK4Model):
    """The thesis AR.Drone model (eq. 4.1-4.4), nonlinear, integrated by RK4.

    x = (p (m), v (m/s), r (rotation vector, rad), w (rad/s)), 12 states; r is the attitude
    relative to the heading frame, so r_z stays near zero (the thesis's yaw hold).
    u = (desired vertical speed m/s, desired roll rad about body x, desired pitch rad about body
    y). Positive roll banks right (accelerates toward -y, body right); positive pitch noses
    down (accelerates toward +x, body forward): the right-hand rule about FLU axes.

    Eq. 4.2 as printed has no gravity term and no thrust at hover (k_p1 (u1 - vz) = 0); here
    the thrust per unit mass is g + k_p1 (u1 - vz) along body z, against gravity g. With
    tilt_compensation (the default) it is divided by the cosine of the tilt, as the AR.Drone's
    own height loop does: without it the vehicle sinks about 0.13 m/s at 20 degrees of tilt.
    The linearization about hover is the same either way.
    """

    name = "ardrone"
    state_names = ("px", "py", "pz", "vx", "vy", "vz", "rx", "ry", "rz", "wx", "wy", "wz")
    input_names = ("vz_cmd_m_s", "roll_rad", "pitch_rad")
    # identified on the real AR.Drone (the thesis's chapter 4), attitude loop and all: its
    # horizontal acceleration is mostly its tilt, a state the mocap measures, not the command
    commands_predict_acceleration = True
    _kernel = staticmethod(dynamics.ardrone_f)
    disturbance_slot = 7
    disturbance_observable = True

    def __init__(self, params: ArDroneParams | None = None) -> None:
        self.params = params or ArDroneParams()
        p = self.params
        self._params = p.vector()
        self.u_min = np.array([-p.max_vz_m_s, -p.max_tilt_rad, -p.max_tilt_rad])
        self.u_max = -self.u_min

    def stopping_time_s(self, velocity: FloatArray) -> float:
        """The attitude loop's settling (4 / (zeta omega_n) = 8 / k_d), then full tilt against the
        horizontal velocity with the drag helping: v' = -(g tan(tilt_max) + k_drag v), which
        stops in ln(1 + k_drag v / a) / k_drag; or the vertical loop's three time constants
        (95 %: the first-order loop never quite stops), in proportion to the climb rate against
        its limit, if that is longer."""
        p = self.params
        a = p.g * math.tan(p.max_tilt_rad)
        v_xy = math.hypot(float(velocity[0]), float(velocity[1]))
        horizontal = math.log1p(p.k_drag * v_xy / a) / p.k_drag
        vertical = 3.0 / p.k_p1 * min(1.0, abs(float(velocity[2])) / p.max_vz_m_s)
        return 8.0 / p.k_d + max(horizontal, vertical)

    def linear_matrices(self) -> tuple[FloatArray, FloatArray]:
        """A (12,12), B (12,3) of the model linearized about hover (eq. 4.7)."""
        p = self.params
        a = np.zeros((12, 12))
        b = np.zeros((12, 3))
        a[0:3, 3:6] = np.eye(3)
        a[3, 3] = a[4, 4] = -p.k_drag
        a[5, 5] = -p.k_drag - p.k_p1
        a[3, 7] = p.g  # tilt by pitch r_y accelerates +x
        a[4, 6] = -p.g  # tilt by roll r_x accelerates -y
        a[6:9, 9:12] = np.eye(3)
        a[9, 6] = a[10, 7] = -p.k_p2
        a[9, 9] = a[10, 10] = -p.k_d
        a[11, 11] = -p.k_p3
        b[5, 0] = p.k_p1
        b[9, 1] = p.k_p2
        b[10, 2] = p.k_p2
        return a, b


@lru_cache(maxsize=32)
def _linear_tables(
    a_bytes: bytes, b_bytes: bytes, n_x: int, n_u: int, n: int, step: float
) -> tuple[FloatArray, FloatArray]:
    """F(t_k), G(t_k) for t_k = k step, k = 0..n, from one exact exponential (eq. 4.8)."""
    a = np.frombuffer(a_bytes).reshape(n_x, n_x)
    b = np.frombuffer(b_bytes).reshape(n_x, n_u)
    aug = np.zeros((n_x + n_u, n_x + n_u))
    aug[:n_x, :n_x] = a
    aug[:n_x, n_x:] = b
    e = expm(aug * step)  # [[F(step), G(step)], [0, I]]
    phi, gam = e[:n_x, :n_x], e[:n_x, n_x:]
    f_all = np.empty((n + 1, n_x, n_x))
    g_all = np.empty((n + 1, n_x, n_u))
    f_all[0] = np.eye(n_x)
    g_all[0] = 0.0
    for k in range(n):
        f_all[k + 1] = phi @ f_all[k]
        g_all[k + 1] = phi @ g_all[k] + gam
    f_all.setflags(write=False)
    g_all.setflags(write=False)
    return f_all, g_all


class LinearModel(VehicleModel):
    """x' = A x + B u (eq. 4.7), solved exactly: x(t) = F(t) x0 + G(t) u (eq. 4.8)."""

    def __init__(
        self,
        name: str,
        a: FloatArray,
        b: FloatArray,
        state_names: tuple[str, ...],
        input_names: tuple[str, ...],
        u_min: FloatArray,
        u_max: FloatArray,
    ) -> None:
        self.name = name
        self.a = np.ascontiguousarray(a, dtype=float)
        self.b = np.ascontiguousarray(b, dtype=float)
        self.state_names = state_names
        self.input_names = input_names
        self.u_min = np.asarray(u_min, dtype=float)
        self.u_max = np.asarray(u_max, dtype=float)

    def f(self, x: FloatArray, u: FloatArray) -> FloatArray:
        return self.a @ np.asarray(x, dtype=float) + self.b @ np.asarray(u, dtype=float)

    def transition(self, t: float) -> tuple[FloatArray, FloatArray]:
        """F(t) = e^(At) and G(t) = (integral_0^t e^(A s) ds) B, from the augmented exponential."""
        n_x, n_u = self.b.shape
        aug = np.zeros((n_x + n_u, n_x + n_u))
        aug[:n_x, :n_x] = self.a
        aug[:n_x, n_x:] = self.b
        e = expm(aug * t)
        return e[:n_x, :n_x], e[:n_x, n_x:]

    def tables(self, tau: float, dt: float) -> tuple[FloatArray, FloatArray, float]:
        n, step = _steps(tau, dt)
        f_all, g_all = _linear_tables(
            self.a.tobytes(), self.b.tobytes(), self.n_x, self.n_u, n, step
        )
        return f_all, g_all, step

    def predict(self, x: FloatArray, u: FloatArray, tau: float, dt: float) -> Prediction:
        f_all, g_all, step = self.tables(tau, dt)
        xs = f_all @ np.asarray(x, dtype=float) + g_all @ np.asarray(u, dtype=float)
        n = f_all.shape[0] - 1
        return Prediction(
            _times(n, step), xs[:, 0:3], xs[:, 3:6], g_all[:, 0:3, :], g_all[:, 3:6, :]
        )


def linear_ardrone_model(params: ArDroneParams | None = None) -> LinearModel:
    """The AR.Drone model linearized about hover (eq. 4.7-4.8), as the thesis flew it."""
    nl = ArDroneModel(params)
    a, b = nl.linear_matrices()
    return LinearModel("ardrone-linear", a, b, nl.state_names, nl.input_names, nl.u_min, nl.u_max)


MAX_COMMAND_DELAY_S = 2.0  # the longest command delay a profile may name


# how a velocity vehicle shares out its acceleration limit (VelocityParams.shaping; the
# index is velocity_f's prm[5])
SHAPINGS = ("clip", "arducopter")


@dataclass(frozen=True)
class VelocityParams:
    """The profile of a vehicle flown by velocity setpoints, as a MAVLink GUIDED copter is:
    the one place its speeds and response are set. The model (VelocityModel), the stick
    mapping (groundstation.sticks.LoiterMapping.for_profile), the MAVLink driver and the
    simulated vehicle all read it (``speed``, ``climb``, ``accel``, ``time_constant`` and
    ``yaw_rate`` in a ``mavlink:`` or ``sim://`` URI), so they cannot disagree.

    time_constant_s: how fast the autopilot's velocity loop follows the setpoint;
    max_accel_m_s2: the autopilot's acceleration limit (ArduCopter's default is 2.5 m/s^2
    horizontally); max_speed_xy_m_s, max_speed_z_m_s: full stick, the bounds of the filter's
    input; max_yaw_rate_rad_s: full yaw stick. The heading is held while the yaw stick is
    centred (the MAVLink driver sends it explicitly). command_delay_s: how long after a
    setpoint is sent the vehicle starts to follow it (ArduCopter's jerk-limited shaping of a
    GUIDED setpoint: 0.3-0.5 s, `groundstation identify`); the filter then predicts each path
    from where the setpoints already sent leave the vehicle, one delay ahead
    (SafetyFilter.set_commands_in_flight, fed by avoidance.policy.CommandPolicy.tick). 0 (the
    default, and the simulated velocity vehicle's own): a setpoint acts at once.
    shaping: how the acceleration limit is shared out once the correction saturates.
    "clip" (the default, the simulated vehicle's): the whole correction, vertical with
    horizontal, is scaled to max_accel_m_s2. "arducopter": as ArduCopter's position
    controller does (AP_Math shape_vel_accel_xy): the vertical loop apart, limited to
    max_accel_z_m_s2 (ArduCopter's WPNAV_ACCEL_Z, 1 m/s^2 by default), and horizontally
    the part across the commanded velocity first (up to max_accel_m_s2 / sqrt 2). Measured
    on ArduCopter SITL: told to reverse while it slid along a wall at 4 m/s, it killed the
    velocity across its new command at 0.9-1.0 m/s^2 where the plain clip says 0.27, and
    came 13 cm past the margin (README, "Braking across the command").
    max_accel_z_m_s2: the vertical limit of the "arducopter" shaping (unused by "clip").
    """

    time_constant_s: float = 0.4
    max_accel_m_s2: float = 2.5
    max_speed_xy_m_s: float = 2.0
    max_speed_z_m_s: float = 1.0
    max_yaw_rate_rad_s: float = 1.0
    command_delay_s: float = 0.0
    shaping: str = "clip"
    max_accel_z_m_s2: float = 1.0

    def __post_init__(self) -> None:
        if self.shaping not in SHAPINGS:
            raise InvalidInputError(
                f"vehicle profile: shaping must be one of {', '.join(SHAPINGS)}, "
                f"got {self.shaping!r}"
            )
        for f in dataclasses.fields(self):
            if f.name == "shaping":
                continue
            v = getattr(self, f.name)
            ok = isinstance(v, int | float) and math.isfinite(v)
            if f.name == "command_delay_s":
                if not (ok and 0.0 <= v <= MAX_COMMAND_DELAY_S):
                    raise InvalidInputError(
                        f"vehicle profile: {f.name} must be in [0, {MAX_COMMAND_DELAY_S}] s, "
                        f"got {v!r}"
                    )
            elif not (ok and v > 0):
                raise InvalidInputError(f"vehicle profile: {f.name} must be > 0, got {v!r}")

    def vector(self) -> FloatArray:
        # then the disturbance's acceleration (VelocityModel.disturbance_slot)
        # then the shaping (0 clip, 1 arducopter) and the vertical limit it uses
        shaping = float(SHAPINGS.index(self.shaping))
        t, a, az = self.time_constant_s, self.max_accel_m_s2, self.max_accel_z_m_s2
        return np.array([t, a, 0.0, 0.0, 0.0, shaping, az])


# the URI keys of a profile, and the field each sets
PROFILE_KEYS = {
    "speed": "max_speed_xy_m_s",
    "climb": "max_speed_z_m_s",
    "accel": "max_accel_m_s2",
    "time_constant": "time_constant_s",
    "yaw_rate": "max_yaw_rate_rad_s",
    "delay": "command_delay_s",
    "accel_z": "max_accel_z_m_s2",
}
# the profile keys whose value is a word, and the words each takes
PROFILE_CHOICES = {"shaping": SHAPINGS}
# the profile keys that may be 0 (every other one must be > 0)
PROFILE_KEYS_ZERO_OK = frozenset({"delay"})


def profile_from_query(
    query: dict[str, list[str]], base: VelocityParams | None = None
) -> VelocityParams:
    """A profile from a URI's parsed query (urllib.parse.parse_qs): the PROFILE_KEYS given
    override base (default VelocityParams()); InvalidInputError names a bad key's value."""
    values: dict[str, Any] = {}
    for key, words in PROFILE_CHOICES.items():
        if key in query:
            word = query[key][-1]
            if word not in words:
                raise InvalidInputError(f"{key} must be one of {', '.join(words)}, got {word!r}")
            values[key] = word
    for key, field in PROFILE_KEYS.items():
        if key in query:
            text = query[key][-1]
            try:
                value = float(text)
            except ValueError:
                value = math.nan
            zero_ok = key in PROFILE_KEYS_ZERO_OK
            if not (math.isfinite(value) and (value >= 0 if zero_ok else value > 0)):
                bound = ">= 0" if zero_ok else "> 0"
                raise InvalidInputError(f"{key} must be a number {bound}, got {text!r}")
            values[field] = value
    return dataclasses.replace(base or VelocityParams(), **values)


class VelocityModel(RK4Model):
    """x = (p, v), u = velocity setpoint in the heading frame (forward, left, up), m/s.

    dv/dt = (u - v) / T with its norm clipped to the acceleration limit: nonlinear once the
    limit is reached, so G(t) comes from forward differences like the AR.Drone model.
    """

    name = "velocity"
    saturating = True  # the acceleration limit
    state_names = ("px", "py", "pz", "vx", "vy", "vz")
    input_names = ("vx_cmd_m_s", "vy_cmd_m_s", "vz_cmd_m_s")
    _kernel = staticmethod(dynamics.velocity_f)
    disturbance_slot = 2

    def __init__(self, params: VelocityParams | None = None) -> None:
        self.params = params or VelocityParams()
        p = self.params
        self._params = p.vector()
        self.u_max = np.array([p.max_speed_xy_m_s, p.max_speed_xy_m_s, p.max_speed_z_m_s])
        self.u_min = -self.u_max

    @property
    def command_delay_s(self) -> float:
        return float(self.params.command_delay_s)

    @property
    def step_s(self) -> float:
        """An eighth of the velocity loop's time constant, between DEFAULT_STEP_S and
        LONG_STEP_S: 50 ms for the profiles' 0.4 s. Its fastest response is that loop (the
        AR.Drone's is its attitude, which keeps 25 ms), and a path at 7-10 m/s is long
        (the horizon grows to the stopping time): the step is most of a call's cost
        (README: "The velocity vehicle's step")."""
        return min(LONG_STEP_S, max(DEFAULT_STEP_S, self.params.time_constant_s / 8.0))

    def velocity_input(self, v: FloatArray) -> FloatArray | None:
        return np.array(v, dtype=float)

    def input_velocity(self, u: FloatArray) -> FloatArray | None:
        return np.array(u, dtype=float)

    def stopping_time_s(self, velocity: FloatArray) -> float:
        """The time constant, then the acceleration limit all the way down: T + |v| / a_max
        (the "arducopter" shaping: the longer of the horizontal and the vertical stop)."""
        p = self.params
        if p.shaping == "clip":
            speed = math.hypot(float(velocity[0]), float(velocity[1]), float(velocity[2]))
            return p.time_constant_s + speed / p.max_accel_m_s2
        speed_xy = math.hypot(float(velocity[0]), float(velocity[1]))
        slowest = max(speed_xy / p.max_accel_m_s2, abs(float(velocity[2])) / p.max_accel_z_m_s2)
        return p.time_constant_s + slowest


def make_model(name: str) -> VehicleModel:
    """A model by name: ardrone, ardrone-linear, velocity."""
    if name == "ardrone":
        return ArDroneModel()
    if name == "ardrone-linear":
        return linear_ardrone_model()
    if name == "velocity":
        return VelocityModel()
    raise InvalidInputError(f"unknown model {name!r}; known: ardrone, ardrone-linear, velocity")
