"""The safety filter: predict, detect, constrain, solve, repeat (sections 3.3 and 4.8).

Each call takes the vehicle's state, the operator's input and the heading, and returns a
Decision: the input to send, and everything that led to it (constraints, predicted paths).
The operator's input goes out unchanged when its predicted path is clear. Otherwise the nearest
input that the linearized halfspaces allow is taken (the first halfspace linearized at the
last call's answer: the warm start), checked against the real geometry and iterated; if the
halfspaces allow none, a grid of bounded inputs is searched for a clear path; if none is clear
either, the input with the smallest worst violation goes out, marked
INFEASIBLE. The tests check the promise on random lab states against 150 random inputs each.

Where each part lives: the configuration in avoidance.config, the decision types in
avoidance.decision, the iteration in Python (the reference, and the only loop for the linear
model) in avoidance.iteration, the same iteration compiled for RK4 models in
avoidance.fastloop, the fallback search and the refinement in avoidance.search; this file ties
them together (the state in the heading frame, the obstacles already inside the clearance, the
status).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from avoidance import geometry, iteration, search
from avoidance.config import (
    CONSTRAINT_SLACK_M,
    PROGRESS_TOLERANCE_M,
    SAME_ITERATE_TOLERANCE,
    SATURATING_SEARCH_BUDGET_STEPS,
    SEARCH_BUDGET_STEPS,
    TOUCH_TOLERANCE_M,
    FilterConfig,
)
from avoidance.decision import Constraint, Decision, FilterStatus
from avoidance.errors import InvalidInputError, NonFinitePathError
from avoidance.finite import all_finite
from avoidance.iteration import IterationResult
from avoidance.models import DEFAULT_STEP_S, LinearModel, RK4Model, VehicleModel
from avoidance.prediction import WorldPrediction
from avoidance.qp import MinNormSolver, box_constraints, solve_z
from avoidance.world import World

FloatArray = np.ndarray
__all__ = [
    "CONSTRAINT_SLACK_M",
    "TOUCH_TOLERANCE_M",
    "Constraint",
    "Decision",
    "FilterConfig",
    "FilterStatus",
    "SafetyFilter",
    "WorldPrediction",
]

_KINDS = ("position", "velocity")  # fastloop's constraint kinds by number


# the scaled start only for an answer at least this much farther from the operator's input
# than hover is: one worse than stopping
SCALED_START_RATIO = 1.0
# where no point of a family's grid above its base is clear, its first interval is searched
# on a grid of its own (search.family_last_clear), each input kept this much farther from
# everything than the clearance: a creep whose path ends at the clearance was followed late
# by ArduCopter (0.3 s), which drifted on into the clearance where even hover was then not
# clear, and the halfspaces' answer was a reverse at 0.8 m/s
FIRST_INTERVAL_SLACK_M = 0.02
# and only where the grid's first point above the base would fly farther than this over the
# horizon: at ArduCopter's default 2 m/s (0.0625 m/s over 1.25 s: 8 cm) the grid's own
# resolution kept the vehicle 5 cm short of the apex, never in the clearance, where the
# first interval's creep, followed late, ended in the same reverses (0.49 m short)
FIRST_INTERVAL_MIN_M = 0.1
# and only over horizons this long or longer (a long tau, or a high speed's stopping time):
# where most of the path is flown at the acceleration limit. Over shorter ones the
# halfspaces' answer stands (the lab's campaign at 2 m/s: tried there too, it switched between
# the two answers from tick to tick, three times the jumps over half an input's range), except
# near rest (at up to FAMILIES_FIRST_SPEED_M_S): at rest on one wall of a 30 degree apex with
# full stick at 2 m/s, tau 1.25 s, the halfspaces answered backward (-0.86 m/s) where sliding
# on along the wall at 0.4 m/s was clear, and the vehicle stopped 0.49 m short of the apex
SCALED_START_HORIZON_S = 2.5
# the scaled start's families are tried first where the halfspaces found nothing clear only
# at speeds up to this (m/s): near rest, in a corner or an apex. Faster, on ArduCopter at 7 m/s
# with adversarial sticks, their answer (the last clear input, at the edge of what the model
# calls clear) let the late-following vehicle 7-16 cm into the clearance where the grid's
# answer, well inside, had kept it to 2 cm
FAMILIES_FIRST_SPEED_M_S = 1.0
# the nearest planes an exit from inside a corner is to leave or not approach (_corner_exits)
CORNER_PLANES = 6
# near rest outside the clearance, where even hover's path is not clear (sinking slowly onto
# the floor's clearance, the vertical loop's time constant carries it in), the scaled start's
# families start from an input that draws away from the obstacles hover's path enters, and
# approaches none it could reach (_away_base), instead of from hover: with hover not clear
# they gave up, the grid's budget ran out on the inputs toward the walls before it reached a
# clear one, and the vehicle braked (issue 12, point 1: on the velocity vehicle at 7 m/s with
# ArduCopter's shaping, 2.6 % of a lab campaign's ticks, a clear input on a grid at 88 % of
# those outside). Where no plane is entered as a plane, those within this of the clearance (m)
AWAY_NEAR_M = 0.3
# an infeasible call's exits from inside are tried at this share of their speed, and its
# square, too (least real violation: the slower ones where the full one runs into the next
# obstacle)
EXIT_SLOWER = 0.5
# and it draws away at these shares of exit_speed_m_s, the slowest whose path is clear
AWAY_SHARES = (EXIT_SLOWER**2, EXIT_SLOWER, 1.0)
# and every input of that try is checked with this much more clearance (m): the last clear
# input of a family, followed late by a vehicle that is not the model, ran into the clearance
# and the answers from inside jumped
AWAY_SLACK_M = FIRST_INTERVAL_SLACK_M


# _scaled_start's arguments, for its second try (_scaled_start_away)
_Retry = tuple[
    FloatArray,  # xh
    FloatArray,  # p0
    FloatArray,  # rot
    bool,  # level
    FloatArray,  # xa
    FloatArray,  # u0
    FloatArray,  # du
    float,  # heading_rad
    float,  # rho
    list[tuple[FloatArray, FloatArray, float]],  # initial
    list[Constraint],  # constraints
    bool,  # feasible
]


def _least_velocity(
    normals: list[FloatArray], need: list[float], base: FloatArray
) -> FloatArray | None:
    """The velocity nearest base with n_i . v >= need_i for every plane, or None where no
    velocity meets them all (a slot: two walls' normals opposed). Exact: the filter's own
    min-norm solver (qp.solve_z, every row hard) on w = v - base."""
    a = np.ascontiguousarray(np.array(normals, dtype=float).reshape(-1, 3))
    r = np.asarray(need, dtype=float) - a @ base
    w, feasible, _ = solve_z(a, r, np.zeros(len(r)), 0.0)
    return base + w if feasible else None


def _rot_z(psi: float) -> FloatArray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# how far beyond FilterConfig.disturbance_one_sided_m the one-sided use looks for the obstacles
# the vehicle closes on (SafetyFilter._tightening): a world query's cost grows with its radius
# (0.5 m: 8 us; 3.5 m: 75-170 us; 11 m, 7 m/s over 1.5 s in apex-30: 1.4 ms)
ONE_SIDED_AHEAD_MAX_M = 3.0


class SafetyFilter:
    """The collision-avoidance filter for one model, one world and one configuration."""

    def __init__(
        self,
        model: VehicleModel,
        world: World,
        config: FilterConfig | None = None,
        compiled: bool | None = None,
    ):
        """compiled: run the iteration compiled (avoidance.fastloop); None: for every RK4
        model (the AR.Drone and velocity models, any configuration), False: always the Python
        loop (the reference; the linear model has only that). True for a model the compiled
        loop does not cover raises."""
        self.model = model
        self.world = world
        config = config or FilterConfig()
        # the RK4 step: the configuration's, or the model's own no longer than the horizon;
        # the configuration then holds it (a log records the step that was flown)
        self.dt_s: float = (
            min(float(getattr(model, "step_s", DEFAULT_STEP_S)), config.tau_s)
            if config.dt_s is None
            else float(config.dt_s)
        )
        self.config = dataclasses.replace(config, dt_s=self.dt_s)
        weight = self.config.weight if self.config.weight is not None else model.default_weight()
        self.solver = MinNormSolver(weight)
        w = self.solver.weight
        # the weight's diagonal where it has nothing else (every model's default): the
        # weighted squared distances of an answer's candidates (_wdist) in plain floats
        self._wdiag = w.diagonal().tolist() if not np.any(w - np.diag(w.diagonal())) else None
        self._rot_heading = 0.0
        self._rot = _rot_z(0.0)
        self._grid: FloatArray | None = None
        # the fallback search's budget of RK4 steps (FilterConfig.fallback_budget_steps; None:
        # the model's own, more where its dynamics saturate: avoidance.config)
        budget = self.config.fallback_budget_steps
        if budget is None:
            budget = SATURATING_SEARCH_BUDGET_STEPS if model.saturating else SEARCH_BUDGET_STEPS
        self.search_budget_steps = budget
        # the path's points the collision test uses, or None for all of them (_use_steps)
        self._sample: np.ndarray | None = None
        self._sample_steps = np.zeros(0, dtype=np.int64)
        # a linear model's halfspaces are exact: nothing to refine
        self._linear = isinstance(model, LinearModel)
        self._warm: FloatArray | None = None
        # this call's iteration: (warm, lin, result, planes, state, input); _scaled_start
        self._iterated: (
            tuple[
                list[float] | None,
                list[float],
                IterationResult,
                list[tuple[FloatArray, FloatArray, float]],
                FloatArray,
                FloatArray,
            ]
            | None
        ) = None
        # the last call's correction (its answer less the operator's input): smooth_step
        # (lists: a few numbers each, compared every call)
        self._last_delta: list[float] | None = None
        self._last_u0: list[float] | None = None  # and the operator's input it corrected
        self._smooth = (self.config.smooth_step * (model.u_max - model.u_min)).tolist()
        self._hold = (self.config.smooth_hold * (model.u_max - model.u_min)).tolist()
        self._held_calls = 0  # the calls in a row that held the last correction
        # the scaled start's last answers (s), one per outside family, or -1 for none
        self._family_s: list[float] = []
        self._box_rows = box_constraints(model.u_min, model.u_max)[0]
        self._hover = np.minimum(np.maximum(model.hover_input(), model.u_min), model.u_max)
        self._times, _, _ = model.predict_path(
            np.zeros(model.n_x), model.hover_input(), self.config.tau_s, self.dt_s
        )
        self._n_steps = len(self._times) - 1
        self._n_tau = self._n_steps  # the steps of tau: the horizon is never shorter
        self._step = float(self._times[1])
        # the most steps the stopping rule may set (FilterConfig.stop_margin_s)
        self._n_max = max(self._n_tau, int(self.config.max_horizon_s / self._step + 1e-9))
        self._use_steps(self._n_steps)
        self._path_kernel: Callable[..., tuple[FloatArray, FloatArray]] | None = None
        self._params: FloatArray | None = None
        self._loop: Callable[..., tuple[Any, ...]] | None = None
        self._search_kernel: Callable[..., tuple[int, int]] | None = None
        self._bisect_kernel: Callable[..., tuple[bool, float]] | None = None
        if compiled and not isinstance(model, RK4Model):
            raise InvalidInputError("filter: the compiled iteration needs an RK4 model")
        # the constant acceleration the predictions carry (set_disturbance), world ENU
        self._disturbance: FloatArray | None = None
        self._disturbance_slot: int | None = None
        # the inputs already sent that the vehicle has still to follow, one delay ahead
        # (set_commands_in_flight): (seconds, input, the heading it was sent at)
        self._in_flight: list[tuple[float, FloatArray, float]] = []
        # its tightening part at the last state asked (_tightening_at)
        self._tight_key: tuple[bytes, bytes, int] | None = None
        self._tight = np.zeros(3)
        self._no_velocity = np.zeros(3)
        # the world's query arrays, for the compiled one-sided part (geometry.one_sided_part)
        self._near_args = world.near_args()
        if isinstance(model, RK4Model):
            self._path_kernel = type(model)._path
            # the filter's own copy: a disturbance written here never reaches the model (which
            # a simulation may fly as its plant too)
            self._params = model._params.copy()
            self._disturbance_slot = model.disturbance_slot
        if isinstance(model, RK4Model) and compiled is not False:
            self._loop = type(model)._filter_loop
            self._search_kernel = type(model)._fallback_search
            self._bisect_kernel = type(model)._family_bisect
            self._hdiff = model._difference_steps()
            self._world_args = (
                world.triangles,
                world.normals,
                world.has_face,
                world.two_sided,
                world.centers,
                world.radii,
                *world._grid(),
                world._cell_spheres,
                world._marks,
                world._stamp,
            )
            self._no_planes = np.zeros((0, 3))
            self._no_warm = np.zeros(model.n_u)

    @property
    def compiled(self) -> bool:
        """Whether the iteration runs compiled (avoidance.fastloop)."""
        return self._loop is not None

    @property
    def takes_disturbance(self) -> bool:
        """Whether set_disturbance can be given a nonzero acceleration: an RK4 model whose
        kernel adds one (RK4Model.disturbance_slot), with the compiled iteration."""
        return self._disturbance_slot is not None and self._loop is not None

    @property
    def disturbance(self) -> FloatArray | None:
        """The acceleration the predictions carry (world ENU, m/s^2), or None."""
        return None if self._disturbance is None else self._disturbance.copy()

    def set_disturbance(self, acceleration: object | None) -> None:
        """Predict every path with this constant acceleration (3,), world ENU, m/s^2, added to
        the model's (the air's and the model's own error, as a disturbance observer measures
        it: estimation.DisturbanceObserver); None or zero: the model alone (the thesis). Held
        until set again; reset() clears it. InvalidInputError for a value that is not three
        finite numbers, or a nonzero one where the model's kernel takes none
        (takes_disturbance)."""
        if acceleration is None:
            self._disturbance = None
        else:
            try:
                d = np.asarray(acceleration, dtype=float)
            except (TypeError, ValueError):
                d = np.full(1, np.nan)
            values = d.tolist() if d.shape == (3,) else None
            if values is None or not all_finite(d):
                raise InvalidInputError(
                    f"disturbance must be 3 finite accelerations (m/s^2), got {acceleration!r}"
                )
            if not any(values):
                self._disturbance = None
            elif not self.takes_disturbance:
                raise InvalidInputError(
                    f"filter: model {self.model.name!r} takes no disturbance here (its kernel "
                    "adds none, or the iteration is not compiled)"
                )
            else:
                self._disturbance = d.copy()
        if self._disturbance is None and self._disturbance_slot is not None:
            assert self._params is not None
            k = self._disturbance_slot
            self._params[k : k + 3] = 0.0

    @property
    def command_delay_s(self) -> float:
        """How long the vehicle takes to start following an input, as the model assumes
        (VehicleModel.command_delay_s): over that time it flies the inputs already sent,
        which the caller tells the filter (set_commands_in_flight)."""
        return self.model.command_delay_s

    @property
    def commands_in_flight(self) -> list[tuple[float, FloatArray, float]]:
        """The inputs in flight the calls predict from (set_commands_in_flight), a copy."""
        return [(s, u.copy(), h) for s, u, h in self._in_flight]

    def set_commands_in_flight(self, segments: object) -> None:
        """The inputs already sent that the vehicle follows over the next command delay,
        in order from now: (seconds, input (n_u,), the heading it was sent at) each, their
        seconds summing to the delay (avoidance.policy.CommandPolicy.tick computes them from
        what it sent). Each call then predicts from the state those inputs leave the vehicle
        in, one delay ahead: nothing the filter answers now can change that part of the
        path, so the input it chooses is the one that keeps the rest clear (where the part
        already committed ends inside the clearance, it is answered as from inside). Held
        until set again; empty or None: from the state itself (no delay); reset() clears it.
        InvalidInputError for a segment that is not a finite duration >= 0, an input the
        model takes and a finite heading."""
        if segments is None:
            self._in_flight = []
            return
        model = self.model
        try:
            items = list(segments)  # type: ignore[call-overload]
        except TypeError:
            raise InvalidInputError(
                f"commands in flight must be (seconds, input, heading) segments, got {segments!r}"
            ) from None
        times: list[tuple[float, float]] = []
        inputs = []
        for item in items:
            try:
                seconds, u, heading = item
                seconds, heading = float(seconds), float(heading)
            except (TypeError, ValueError):
                raise InvalidInputError(
                    f"a command in flight must be (seconds, input, heading), got {item!r}"
                ) from None
            if not (math.isfinite(seconds) and seconds >= 0 and math.isfinite(heading)):
                raise InvalidInputError(
                    f"a command in flight needs finite seconds >= 0 and heading, got {item!r}"
                )
            times.append((seconds, heading))
            inputs.append(u)
        if not items:
            self._in_flight = []
            return
        # the inputs checked and clipped together (a tick sends about 15 at 50 Hz)
        try:
            us = np.array(inputs, dtype=float)
        except (TypeError, ValueError):
            us = np.zeros(0)
        if us.shape != (len(items), model.n_u):
            raise InvalidInputError(
                f"{model.name}: each input in flight must have shape ({model.n_u},)"
            )
        if not all_finite(us):
            raise InvalidInputError(f"{model.name}: an input in flight is not finite: {inputs}")
        us = np.minimum(np.maximum(us, model.u_min), model.u_max)
        self._in_flight = [(s, us[i], h) for i, (s, h) in enumerate(times) if s > 0]

    def _after_in_flight(self, x: FloatArray, heading_rad: float) -> FloatArray:
        """The state (world frame) the inputs in flight leave the vehicle in: each flown in
        the heading frame of now (an input sent at another heading turned by the
        difference), with this call's disturbance, in RK4 steps no longer than the path's."""
        xh, p0, rot = self._heading_state(x, heading_rad)
        params = self._params
        advance = type(self.model)._advance if isinstance(self.model, RK4Model) else None
        for seconds, u, heading in self._in_flight:
            uh = u
            turn = heading - heading_rad
            if turn != 0.0 and self.model.input_velocity(u) is not None:
                c, s = math.cos(turn), math.sin(turn)
                uh = u.copy()
                uh[0], uh[1] = c * u[0] - s * u[1], s * u[0] + c * u[1]
            n = max(1, math.ceil(seconds / self._step - 1e-9))
            if advance is not None and params is not None:
                xh = advance(xh, np.ascontiguousarray(uh, dtype=float), params, seconds / n, n)
            else:
                xh = self.model.advance(xh, uh, seconds, n)
        out = np.array(xh, dtype=float)
        out[0:3] = p0 + rot @ xh[0:3]
        out[3:6] = rot @ xh[3:6]
        return out

    def reset(self) -> None:
        """Forget the last answer (the warm start), the disturbance and the commands in
        flight: call it when the flight starts anew."""
        self.set_disturbance(None)
        self._in_flight = []
        self._warm = None
        self._last_delta = None
        self._last_u0 = None
        self._held_calls = 0
        self._family_s = []
        self._iterated = None

    # ---- prediction in the world frame ----------------------------------------------------

    def predict(self, x: FloatArray, u: FloatArray, heading_rad: float = 0.0) -> WorldPrediction:
        """The path for constant input u from state x (p, v in world ENU), at yaw heading_rad.

        The model runs in the heading frame (eq. 4.6): p and v are turned by -psi about z, the
        path is predicted, and turned back, over the horizon a filter call at x would use
        (FilterConfig.stop_margin_s). The sensitivities follow when first asked for.
        """
        xa = np.asarray(x, dtype=float)
        self._horizon_for(xa)
        xh, p0, rot = self._heading_state(xa, heading_rad)
        return self._predict_h(xh, p0, rot, np.array(u, dtype=float), heading_rad == 0.0)

    def _heading_state(
        self, x: FloatArray, heading_rad: float
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(the state in the heading frame with p = 0, p, Rz(psi)): shared by every iterate."""
        rot = self._rotation(heading_rad)
        d = self._disturbance
        if d is not None and self.config.disturbance_one_sided_m > 0:
            d = self._tightening_at(np.asarray(x, dtype=float), d)
        if d is not None:  # into the heading frame the model runs in, for this call
            assert self._params is not None and self._disturbance_slot is not None
            k = self._disturbance_slot
            self._params[k] = rot[0, 0] * d[0] + rot[1, 0] * d[1]
            self._params[k + 1] = rot[0, 1] * d[0] + rot[1, 1] * d[1]
            self._params[k + 2] = d[2]
        xh = np.array(x, dtype=float)
        p0 = xh[0:3].copy()
        xh[0:3] = 0.0
        if heading_rad != 0.0:
            xh[3:6] = rot.T @ xh[3:6]
        return xh, p0, rot

    def _tightening_at(self, x: FloatArray, d: FloatArray) -> FloatArray:
        """_tightening for state x over this call's horizon; kept for the call's other
        predictions from the same state (the search's, the bisection's)."""
        key = (x[0:6].tobytes(), d.tobytes(), self._n_steps)
        if self._tight_key != key:
            self._tight = self._tightening(x[0:3], d, x[3:6], self._n_steps * self._step)
            self._tight_key = key
        return self._tight

    def _tightening(
        self, p: FloatArray, d: FloatArray, v: FloatArray | None = None, horizon_s: float = 0.0
    ) -> FloatArray:
        """The part of disturbance d (world ENU) that does not push the vehicle at p (moving
        at v) away from an obstacle it can reach: a triangle within
        FilterConfig.disturbance_one_sided_m, or farther by what the vehicle closes on it
        over horizon_s at its speed toward it (the query reaches at most
        ONE_SIDED_AHEAD_MAX_M beyond the first: its cost grows with its radius). Nearest
        first (up to 8), the component along each one's outward direction (from its nearest
        point to p) is removed where it is positive. Compiled (geometry.one_sided_part);
        _tightening_python is its reference, step for step."""
        world = self.world
        if len(world) == 0:
            return np.array(d, dtype=float)
        return geometry.one_sided_part(
            np.ascontiguousarray(p, dtype=float),
            self._no_velocity if v is None else np.ascontiguousarray(v, dtype=float),
            np.ascontiguousarray(d, dtype=float),
            float(self.config.disturbance_one_sided_m),
            float(horizon_s),
            ONE_SIDED_AHEAD_MAX_M,
            *self._near_args,
            8,
        )

    def _tightening_python(
        self, p: FloatArray, d: FloatArray, v: FloatArray | None = None, horizon_s: float = 0.0
    ) -> FloatArray:
        """_tightening in numpy: the reference the compiled one is tested against."""
        reach = self.config.disturbance_one_sided_m
        speed = 0.0 if v is None else float(np.linalg.norm(v))
        ahead = min(speed * horizon_s, ONE_SIDED_AHEAD_MAX_M)
        _, dist, points = self.world.near(p, reach + ahead, 8)
        on = dist > 1e-9  # (at the surface: no direction)
        if not on.any():
            return d
        dist = dist[on]
        normals = (p - points[on]) / dist[:, None]
        if v is not None:  # those farther than the vehicle can fly in time are left out
            closing = np.maximum(0.0, -(normals @ v))
            normals = normals[dist <= reach + closing * horizon_s]
        out = d.copy()
        for n in normals:
            away = float(out @ n)
            if away > 0.0:
                out -= away * n
        return out

    def _predict_h(
        self, xh: FloatArray, p0: FloatArray, rot: FloatArray, u: FloatArray, level: bool
    ) -> WorldPrediction:
        """predict() from _heading_state()'s parts; u a fresh float array (it is kept)."""
        model = self.model
        dt = self.dt_s
        tau = self._n_steps * self._step  # this call's horizon (_horizon_for)
        kernel = self._path_kernel
        if kernel is not None:  # the compiled path straight away (the model's own wrapper
            # converts and checks the arguments; here they are the filter's own arrays)
            pos, vel = kernel(xh, u, self._params, self._step, self._n_steps)
            times = self._times
        else:
            times, pos, vel = model.predict_path(xh, u, tau, dt)

        def load() -> tuple[FloatArray, FloatArray]:
            return model.sensitivities(xh, u, tau, dt, pos, vel)

        if level:
            return WorldPrediction(times, pos + p0, vel, rot, load)
        return WorldPrediction(times, p0 + pos @ rot.T, vel @ rot.T, rot, load)

    def _horizon_for(self, x: FloatArray) -> None:
        """Set the horizon of this call: tau, or the time to stop from x's speed plus
        stop_margin_s if that is longer (up to max_horizon_s), in whole steps."""
        n = self._n_tau
        margin = self.config.stop_margin_s
        if margin is not None:
            t_stop = self.model.stopping_time_s(x[3:6]) + margin
            if not t_stop < self.config.max_horizon_s:  # (an inf or a NaN speed too)
                n = self._n_max
            else:
                n = min(self._n_max, max(n, math.ceil(t_stop / self._step - 1e-9)))
        if n != self._n_steps:
            self._times = np.arange(n + 1) * self._step
            self._times.setflags(write=False)
            self._use_steps(n)

    def _use_steps(self, n: int) -> None:
        """What follows from a horizon of n steps (self._times must have n + 1 already)."""
        self._n_steps = n
        # an obstacle inside the clearance at t = 0 is left by this step (_constraints_for)
        self._exit_k = max(1, min(n, round(self.config.exit_time_s / self._step)))
        segs = self.config.path_segments
        self._sample = None
        if segs is not None and segs < n:
            self._sample = np.round(np.linspace(0, n, segs + 1)).astype(np.int64)
        self._sample_steps = (
            self._sample if self._sample is not None else np.zeros(0, dtype=np.int64)
        )

    def _path_clear(self, positions: FloatArray, rho: float) -> bool:
        """Whether a predicted path (K+1, 3) is clear (the collision test of every answer)."""
        path = positions if self._sample is None else positions[self._sample]
        try:
            contact = self.world.first_contact(path, rho - TOUCH_TOLERANCE_M, self.config.collision)
        except NonFinitePathError:
            return False
        return contact is None

    def _rotation(self, heading_rad: float) -> FloatArray:
        """Rz(psi), remembered for the last heading (every iterate of a call shares it)."""
        if heading_rad != self._rot_heading:
            self._rot = _rot_z(heading_rad)
            self._rot_heading = heading_rad
        return self._rot

    # ---- the filter ------------------------------------------------------------------------

    def __call__(self, x: object, u: object, heading_rad: float = 0.0) -> Decision:
        """Filter the operator's input u at state x; see Decision. Raises InvalidInputError for
        a non-finite or misshapen state, input or heading (the caller must then hover)."""
        model, cfg = self.model, self.config
        xa = model.check_state(x)
        u_op = model.check_input(u)
        if not math.isfinite(heading_rad):
            raise InvalidInputError(f"heading is not finite: {heading_rad}")
        if self._in_flight:
            # what the vehicle does over the command delay is already sent: predict from
            # where it leaves the vehicle (set_commands_in_flight)
            xa = self._after_in_flight(xa, heading_rad)
            if not all_finite(xa):
                raise InvalidInputError("the state after the commands in flight is not finite")
        u_lo, u_hi = model.u_min, model.u_max
        u0 = np.minimum(np.maximum(u_op, u_lo), u_hi)
        u_op_list = u_op.tolist()  # (a few numbers: list comparisons beat array reductions)
        u0_list = u0.tolist()
        clipped = u0_list != u_op_list
        rho = cfg.clearance_m

        self._horizon_for(xa)
        xh, p0, rot = self._heading_state(xa, heading_rad)
        level = heading_rad == 0.0
        initial = [] if cfg.collision == "offset" else self._initial_planes(xa[0:3], rho)
        warm = self._warm if cfg.warm_start else None
        if warm is not None:
            warm = np.minimum(np.maximum(warm, u_lo), u_hi)
            if warm.tolist() == u0_list:
                warm = None
        iterate = self._iterate_compiled if self._loop is not None else self._iterate
        # the overlapped planes' first halfspaces are linearized at the last answer, or at
        # hover: never at a saturated input, where a saturating model has no gradient left
        lin = warm if warm is not None else self._hover
        r = iterate(xh, p0, rot, level, u0, initial, warm, lin)
        # the iteration's starting points and its result, for the scaled start: its own
        # iteration from the families' answer is this one wherever that answer is the last
        # tick's (parked at ArduCopter's apex, 772 of its 962 on the bench's flight)
        self._iterated = (None if warm is None else warm.tolist(), lin.tolist(), r, initial, xh, u0)
        if (
            model.saturating
            and not r.feasible
            and not r.nonfinite
            and warm is None
            and r.iterations > 0
        ):
            # linearized at the operator's input the halfspaces allowed nothing: where a model
            # saturates (the velocity vehicle's acceleration limit, at a setpoint far from the
            # velocity) that input has no gradient along the acceleration it already asks. Once
            # more from hover, where it has (the warm start's job, with no last answer)
            again = iterate(xh, p0, rot, level, u0, initial, self._hover, lin)
            self._iterated = (self._hover.tolist(), lin.tolist(), again, initial, xh, u0)
            if again.feasible and not again.nonfinite:
                r = again._replace(iterations=r.iterations + again.iterations)
        du, iterations, violation = r.du, r.iterations, r.violation_m
        constraints, safe, nominal = r.constraints, r.safe_path, r.nominal_path
        feasible, contact_left, nonfinite = r.feasible, r.contact_left, r.nonfinite
        if nonfinite:
            return self._not_finite(u_op, clipped, constraints, nominal, safe, iterations)
        if iterations == 0:
            status = FilterStatus.FREE
        elif not feasible:
            status = FilterStatus.INFEASIBLE
        elif contact_left:
            status = FilterStatus.UNRESOLVED
        else:
            status = FilterStatus.CONSTRAINED
        searched = tried = False
        inside = any(t_c == 0.0 for _, _, t_c in initial)
        scaled_args = (xh, p0, rot, level, xa, u0)
        if (
            status in (FilterStatus.INFEASIBLE, FilterStatus.UNRESOLVED)
            and model.saturating
            and cfg.scaled_start_steps
            and not inside
            and math.hypot(float(xa[3]), float(xa[4]), float(xa[5])) <= FAMILIES_FIRST_SPEED_M_S
        ):
            # the halfspaces found nothing clear, over any horizon, near rest: the scaled start's
            # families first (a few compiled checks from the last tick's answer, where the
            # grid below spends its budget on points 3.5 m/s apart). Resting in a corner with
            # a diagonal full stick, the second wall's halfspace, linearized at an input the
            # acceleration limit saturates, had no gradient left, and the grid's nearest clear
            # point was hover (or its budget ran out and a full reverse was sent) where a
            # slide toward the corner was clear (issue 12, point 3: ArduCopter held 0.9 m
            # from the corner of square-20, and 0.7-1.2 m short of the 30 degree apex)
            tried = True
            slid = self._scaled_start(
                *scaled_args, du, heading_rad, rho, initial, inside, constraints, False
            )
            if slid is not None:
                du, safe, extra = slid
                iterations += extra
                status, violation, searched = FilterStatus.CONSTRAINED, 0.0, True
        if (
            status in (FilterStatus.INFEASIBLE, FilterStatus.UNRESOLVED)
            and cfg.fallback_grid
            and not inside  # from inside the clearance no path is clear: keep the least violation
        ):
            found = self._search(xa, u0, heading_rad, rho)
            if found is not None:
                du, safe = found[0] - u0, found[1].positions
                status, violation, searched = FilterStatus.CONSTRAINED, 0.0, True
        if status == FilterStatus.INFEASIBLE and model.saturating:
            # the linearized least violation checked against a few inputs on their real paths
            others = [u0, self._hover] + ([warm] if warm is not None else [])
            if inside:  # and a gentle exit, alone and with the operator's slide
                exits = self._exits(u0, rot, initial) + self._corner_exits(u0, xa[0:3], rot, rho)
                # each at a half and a quarter of its speed too: in clutter, under a box's edge
                # and over the floor, the corner exit that leaves the edge at exit_speed_m_s
                # (0.89 m/s, with the edge's normal half along the floor) ran into a box 1 m
                # beyond, hover was the least violation, and a gust drifted the vehicle onto
                # the edge where a slower exit (0.2-0.4 m/s) left cleanly
                others += exits + [EXIT_SLOWER * u for u in exits]
                others += [EXIT_SLOWER * EXIT_SLOWER * u for u in exits]
            better = self._least_real_violation(xh, p0, rot, level, u0 + du, others, constraints)
            if better is not None:
                du, safe, violation = better[0] - u0, better[1], better[2]
                # one that meets every plane may be clear of everything: then it is cleared
                # (checked like any answer; not from inside, where first_contact is blind)
                if violation <= 0.0 and not inside and self._path_clear(safe, rho):
                    status, violation, searched = FilterStatus.CONSTRAINED, 0.0, True
        if (
            model.saturating
            and cfg.scaled_start_steps
            and (
                self._n_steps * self._step >= SCALED_START_HORIZON_S
                or math.hypot(float(xa[3]), float(xa[4]), float(xa[5])) <= FAMILIES_FIRST_SPEED_M_S
            )
            and status in (FilterStatus.CONSTRAINED, FilterStatus.INFEASIBLE)
            and not tried
        ):
            better = self._scaled_start(
                *scaled_args,
                du,
                heading_rad,
                rho,
                initial,
                inside,
                constraints,
                status == FilterStatus.CONSTRAINED,
            )
            if better is not None:
                du, safe, extra = better
                iterations += extra
                status, violation, searched = (
                    FilterStatus.CONSTRAINED,
                    0.0,
                    status != FilterStatus.CONSTRAINED,
                )
        # (not from inside the clearance: first_contact sees a path only when it enters the
        # clearance, so a path that starts inside and stays there would count as clear)
        if (
            status == FilterStatus.CONSTRAINED
            and cfg.refine_steps
            and not self._linear
            and not initial
        ):
            refined = self._refine(xa, u0, du, heading_rad, rho)
            if refined is not None:
                du, safe = refined[0], refined[1].positions
        # the solve keeps the bounds to 1e-9; the clip only removes rounding past them
        u_safe = np.minimum(np.maximum(u0 + du, u_lo), u_hi)
        if not (all_finite(u_safe) and all_finite(safe)):
            return self._not_finite(u_op, clipped, constraints, nominal, safe, iterations)
        self._warm = u_safe if status == FilterStatus.CONSTRAINED else None
        smoothed = held_now = False
        easing = (
            cfg.smooth_step
            and (status.cleared or status == FilterStatus.INFEASIBLE)
            and self._last_delta is not None
            and self._operator_held(u0_list)
        )
        if easing and inside:
            # from inside the clearance (issue 17: most of the campaigns' jumps left): eased
            # onto a path that leaves as surely as the answer's does
            eased = (
                self._eased_inside(xh, p0, rot, level, u0, u0_list, u_safe, safe, rho)
                if cfg.smooth_inside and status != FilterStatus.UNRESOLVED
                else None
            )
            if eased is not None:
                u_safe, safe = eased
                smoothed = True
                violation = 0.0
                status = (
                    FilterStatus.CONSTRAINED if u_safe.tolist() != u_op_list else FilterStatus.FREE
                )
        elif easing:
            # a brake too: noise that moved the clear set out of a step's reach of the last
            # answer drove the least violation across the bounds and back (issue 17); an eased
            # input that clears is a better answer than one that does not
            depth = 0.0
            if status == FilterStatus.INFEASIBLE:
                answer = self._predict_h(xh, p0, rot, u_safe, level).positions
                depth = self._path_depth(answer, rho) if all_finite(answer) else math.inf
            eased = self._eased(xh, p0, rot, level, u0, u0_list, u_safe, rho, depth)
            if eased is not None:
                u_safe, safe = eased
                smoothed = True
                if status == FilterStatus.INFEASIBLE:
                    violation = 0.0
                if u_safe.tolist() != u_op_list:
                    status = FilterStatus.CONSTRAINED
                elif status == FilterStatus.INFEASIBLE:
                    status = FilterStatus.FREE
            elif (
                status == FilterStatus.CONSTRAINED
                and cfg.smooth_hold
                and self._held_calls < cfg.smooth_hold_calls
            ):
                kept = self._held(xh, p0, rot, level, u0, u0_list, u_safe, rho)
                if kept is not None:
                    u_safe, safe = kept
                    smoothed = held_now = True
        self._held_calls = self._held_calls + 1 if held_now else 0
        self._last_delta = [a - b for a, b in zip(u_safe.tolist(), u0_list, strict=True)]
        self._last_u0 = u0_list
        return Decision(
            u_operator=u_op,
            u_safe=u_safe,
            changed=u_safe.tolist() != u_op_list,
            clipped=clipped,
            status=status,
            constraints=tuple(constraints),
            times=self._times,
            nominal_path=nominal,
            safe_path=safe,
            iterations=iterations,
            max_violation_m=violation,
            searched=searched,
            smoothed=smoothed,
        )

    def _operator_held(self, u0: list[float]) -> bool:
        """Whether the operator's input moved less than a smoothing step of each range since
        the last call: only then is the avoidance's own change eased; an input the operator
        moved is answered at once, by the nearest clear input."""
        if self._last_u0 is None:
            return False
        return all(abs(a - b) <= s for a, b, s in zip(u0, self._last_u0, self._smooth, strict=True))

    def _eased(
        self,
        xh: FloatArray,
        p0: FloatArray,
        rot: FloatArray,
        level: bool,
        u0: FloatArray,
        u0_list: list[float],
        u_safe: FloatArray,
        rho: float,
        depth: float = 0.0,
    ) -> tuple[FloatArray, FloatArray] | None:
        """smooth_step: the cleared answer u_safe with its correction moved at most one (or
        two) steps from the last call's, as (input, path) if that input's path is clear; None
        when the correction moved less than a step, or no eased input is clear (u_safe is
        then sent).

        The eased inputs tried: on the line from the last correction toward u_safe's, one step
        (each input's share of its range) and then two; where noise moved the clear set so
        that the line leaves it, the nearest clear input to u0 within one step (then two) of
        the last correction, solved like any answer with the step's box as its bounds."""
        line = self._line_steps(u0, u0_list, u_safe)
        if line is None:
            return None  # the answer itself is within a step
        held, tries = line
        for v in tries:
            path = self._predict_h(xh, p0, rot, v, level).positions
            if all_finite(path) and self._path_clear(path, rho):
                return v, path
        step = np.array(self._smooth)
        # within two steps: the answer itself, unless a 1-step box has one
        boxes = (1.0, 2.0) if len(tries) > 1 else (1.0,)
        near: list[tuple[FloatArray, FloatArray]] = []
        for k in boxes:
            found = self._nearest_within(xh, p0, rot, level, u0, held, k * step)
            if found is not None:
                if self._path_clear(found[1], rho):
                    return found
                near.append(found)
        tol = self.config.smooth_tolerance_m
        if tol <= 0.0 or not math.isfinite(depth):
            return None
        # the nearest within the step whose path keeps all but tol of the margin, or comes
        # no deeper than the answer's own (depth: 0 for a cleared answer, a brake's), and
        # never to the radius
        keep = max(rho - max(depth, tol), self.config.radius_m + TOUCH_TOLERANCE_M)
        for found in near:
            if self._path_clear(found[1], keep):
                return found
        return None

    def _eased_inside(
        self,
        xh: FloatArray,
        p0: FloatArray,
        rot: FloatArray,
        level: bool,
        u0: FloatArray,
        u0_list: list[float],
        u_safe: FloatArray,
        safe: FloatArray,
        rho: float,
    ) -> tuple[FloatArray, FloatArray] | None:
        """smooth_inside: from inside the clearance, the answer u_safe (path safe) with its
        correction moved one (or two) steps from the last call's, as (input, path), where that
        input's path leaves as the answer's does (_leaves); None when the correction moved
        less than a step, or neither eased input's path leaves (u_safe is then sent). Only the
        line toward the answer is tried: the box's solve (_nearest_within) knows no
        overlapped planes."""
        line = self._line_steps(u0, u0_list, u_safe)
        if line is None or not all_finite(safe):
            return None
        k = min(self._exit_k, len(safe) - 1)
        # the answer's nearest approach to anything until the exit step (its start too): the
        # eased path may come no more than smooth_tolerance_m nearer, and never to the radius
        floor = max(
            self._nearest_upto(safe, k, rho) - self.config.smooth_tolerance_m,
            self.config.radius_m + TOUCH_TOLERANCE_M,
        )
        for v in line[1]:
            path = self._predict_h(xh, p0, rot, v, level).positions
            if all_finite(path) and self._leaves(path, k, rho, floor):
                return v, path
        return None

    def _line_steps(
        self, u0: FloatArray, u0_list: list[float], u_safe: FloatArray
    ) -> tuple[FloatArray, list[FloatArray]] | None:
        """The eased inputs on the line from the last call's correction toward the answer
        u_safe's, within the bounds: one step (each input's share of its range) and, where
        the answer is more than two steps away, two; with the last correction on the
        operator's input now, as (that input, the eased inputs). None when the correction
        moved less than a step (the answer itself is sent)."""
        last = self._last_delta
        assert last is not None
        move = [a - b - c for a, b, c in zip(u_safe.tolist(), u0_list, last, strict=True)]
        if all(abs(m) <= s for m, s in zip(move, self._smooth, strict=True)):
            return None
        step = np.array(self._smooth)
        lo, hi = self.model.u_min, self.model.u_max
        held = u0 + np.array(last)
        tries = []
        for k in (1.0, 2.0):
            if k > 1.0 and all(abs(m) <= k * s for m, s in zip(move, self._smooth, strict=True)):
                break  # within two steps
            v = held + np.clip(move, -k * step, k * step)
            tries.append(np.minimum(np.maximum(v, lo), hi))
        return held, tries

    def _nearest_upto(self, positions: FloatArray, k: int, rho: float) -> float:
        """The nearest a path (K+1, 3) comes to any obstacle at its points 0..k (distances
        measured out to rho)."""
        return self.world.nearest_on(positions, k, rho)

    def _leaves(self, positions: FloatArray, k: int, rho: float, floor: float) -> bool:
        """Whether a path that starts inside the clearance rho leaves it as an answer must
        for an eased input (smooth_inside): out of the clearance at step k (the exit step)
        and clear from there on; until then never nearer anything than floor; and over the
        whole path never more than smooth_tolerance_m into the clearance of an obstacle it
        did not start inside (first_contact sees only those)."""
        world, tol = self.world, TOUCH_TOLERANCE_M
        method = self.config.collision
        keep = rho - max(self.config.smooth_tolerance_m, tol)
        try:
            if world.first_contact(positions, keep, method) is not None:
                return False
            if world.distance(positions[k], rho) < rho - tol:
                return False
            if world.first_contact(positions[k:], rho - tol, method) is not None:
                return False
        except NonFinitePathError:
            return False
        return self._nearest_upto(positions, k, rho) >= floor

    def _held(
        self,
        xh: FloatArray,
        p0: FloatArray,
        rot: FloatArray,
        level: bool,
        u0: FloatArray,
        u0_list: list[float],
        u_safe: FloatArray,
        rho: float,
    ) -> tuple[FloatArray, FloatArray] | None:
        """smooth_hold: the last correction kept, as (input, path), when the new answer u_safe
        moved it by less than the hold band on every input, it is no nearer the operator's
        input u0 than u_safe is (in the solve's metric) and its path is still clear; None
        otherwise (u_safe is sent). The caller holds no more than smooth_hold_calls calls in
        a row."""
        last = self._last_delta
        assert last is not None
        move = [a - b - c for a, b, c in zip(u_safe.tolist(), u0_list, last, strict=True)]
        if not any(move) or any(abs(m) > h for m, h in zip(move, self._hold, strict=True)):
            return None
        if not any(last):
            return None
        lo, hi = self.model.u_min, self.model.u_max
        v = np.minimum(np.maximum(u0 + np.array(last), lo), hi)
        if self._wdist(v - u0) < self._wdist(u_safe - u0):
            return None  # nearer the operator's input than the answer: the state needs more
        path = self._predict_h(xh, p0, rot, v, level).positions
        if all_finite(path) and self._path_clear(path, rho):
            return v, path
        return None

    def _wdist(self, v: FloatArray) -> float:
        """The input difference v's squared length in the solver's weight, v' R v (plain
        floats for a diagonal R: a few of these a call made numpy's matrix products a tenth
        of the scaled start's time)."""
        d = self._wdiag
        if d is None:
            w = self.solver.weight
            return float(v @ w @ v)
        total = 0.0
        for a, r in zip(v.tolist(), d, strict=True):
            total += a * r * a
        return total

    def _path_depth(self, positions: FloatArray, rho: float) -> float:
        """How far a predicted path (K+1, 3) comes inside the clearance rho at its points
        (0 when it stays out): a brake's, against which an eased input is weighed."""
        path = positions if self._sample is None else positions[self._sample]
        # the least of world.distance over the points, in one compiled call (to the bit)
        nearest = self.world.nearest_on(path, len(path) - 1, rho)
        return max(0.0, rho - nearest)

    def _nearest_within(
        self,
        xh: FloatArray,
        p0: FloatArray,
        rot: FloatArray,
        level: bool,
        u0: FloatArray,
        center: FloatArray,
        half: FloatArray,
    ) -> tuple[FloatArray, FloatArray] | None:
        """The nearest clear input to u0 in the box center ± half (within the input limits),
        as (input, path), or None if its path is not finite: the filter's own iteration with
        the box as its bounds, from u0 moved into the box, linearized first at the box's
        center. Where the box holds no clear input it is the iteration's least violation: the
        caller checks the path."""
        model = self.model
        lo = np.maximum(center - half, model.u_min)
        hi = np.minimum(center + half, model.u_max)
        if not (lo <= hi).all():
            return None
        start = np.minimum(np.maximum(u0, lo), hi)
        warm = np.minimum(np.maximum(center, lo), hi)
        if warm.tolist() == start.tolist():
            warm_arg, lin = None, self._hover
        else:
            warm_arg, lin = warm, warm
        iterate = self._iterate_compiled if self._loop is not None else self._iterate
        r = iterate(xh, p0, rot, level, start, [], warm_arg, lin, (lo, hi))
        if r.nonfinite:
            return None
        v = np.minimum(np.maximum(start + r.du, lo), hi)
        path = self._predict_h(xh, p0, rot, v, level).positions
        return (v, path) if all_finite(v) and all_finite(path) else None

    def _scaled_start(
        self,
        xh: FloatArray,
        p0: FloatArray,
        rot: FloatArray,
        level: bool,
        xa: FloatArray,
        u0: FloatArray,
        du: FloatArray,
        heading_rad: float,
        rho: float,
        initial: list[tuple[FloatArray, FloatArray, float]],
        inside: bool,
        constraints: list[Constraint],
        feasible: bool,
        away: tuple[FloatArray, FloatArray | None] | None = None,
    ) -> tuple[FloatArray, FloatArray, int] | None:
        """A clear answer nearer the operator's input u0 than u0 + du, or None.

        Where a model saturates, halfspaces linearized at a saturated input barely see what a
        smaller input would do (the velocity vehicle's acceleration limit: the first seconds
        of the path are the same for 3 and for 7 m/s), and their answer can be a reverse where
        the nearest clear input goes on more slowly (issue 12 point 3: 8.5 m short of an
        apex). A family of inputs from a safe base toward the operator's is bisected for the
        last clear one, and the iteration is run once more linearized there (or, where that
        input is the one the call's own iteration started from and was linearized at, that
        iteration's result is taken: the same arguments, the same answer); the nearer clear
        of the two, if nearer u0 than u0 + du, is returned. The base is hover; from inside the
        clearance it is a gentle exit (exit_speed_m_s along the overlapped planes' normal) and
        the family slides along them, each checked out of the clearance by the exit step and
        clear after it. Only for an answer farther from u0 than hover is: one worse than
        stopping. Near rest outside, where hover is not clear, the base is an input that draws
        away from the obstacles hover's path enters, and the operator's input drawing away the
        same is a family's target too (_away_base; away: the two, the second try)."""
        dist = self._wdist
        # (_scaled_start's arguments, for the second try from an input that draws away)
        retry: _Retry = (
            xh, p0, rot, level, xa, u0, du, heading_rad, rho, initial, constraints, feasible
        )  # fmt: skip
        current = dist(du) if bool(np.all(np.isfinite(du))) else math.inf
        if feasible and current <= SCALED_START_RATIO**2 * dist(u0 - self._hover):
            # no farther from the operator's input than hover: an answer the halfspaces found
            # well enough (a slide along a wall), left alone, so that the answer does not
            # switch between two ways of solving from tick to tick
            return None
        u_lo, u_hi = self.model.u_min, self.model.u_max
        ask = self.model.input_velocity(u0)
        # the planes met: the operator's input slid along each is a family of its own
        normals = [rot.T @ c.normal for c in constraints if c.kind == "position"][:3]
        families: list[tuple[FloatArray, FloatArray, float]] = []  # (base, target, s_low)
        hover_clear: bool | None = True  # whether hover's path is clear (None: not yet known)
        if inside:
            exits = self._exits(u0, rot, initial)
            if len(exits) < 2:
                return None
            families.append((exits[0], exits[1], 0.0))

            def ok(v: FloatArray) -> bool:
                return self._clear_after_exit(xa, v, heading_rad, rho)

        else:
            # where even stopping (hover) is not clear the vehicle is at the edge of what it
            # can avoid: the halfspaces' answer (or the brake) stands, tick after tick. The
            # compiled search checks hover as the first family's base (one compiled check
            # instead of one in Python), and hover is checked at the end if none had it
            if (
                away is None
                and self._bisect_kernel is None
                and not self._clear(xa, self._hover, heading_rad, rho)
            ):
                return self._scaled_start_away(retry)
            hover_clear = True if self._bisect_kernel is None or away is not None else None
            base0 = self._hover if away is None else away[0]
            targets = [u0]
            if away is not None and away[1] is not None:
                targets.append(away[1])
            for n_h in normals if ask is not None else []:
                push = float(ask @ n_h)
                if push < 0.0:
                    t = self.model.velocity_input(ask - push * n_h)
                    assert t is not None
                    targets.append(t)
            for target in targets:
                t = np.minimum(np.maximum(target, u_lo), u_hi)
                full = dist(t - base0)
                far = dist(t - u0)
                # the s below which the family is no nearer u0 than the answer (|u0 - target|
                # + |target - point| bounds the point's distance from u0)
                gap = math.sqrt(current) - math.sqrt(far)
                if not feasible or away is not None:  # any clear input beats one that is not
                    # (and from away, where that bound's part nearer u0 may not be clear)
                    families.append((base0, t, 0.0))
                elif full > 0.0 and gap > 0.0:
                    families.append((base0, t, max(0.0, 1.0 - gap / math.sqrt(full))))

            def ok(v: FloatArray) -> bool:
                return self._clear(xa, v, heading_rad, rho)

        best_u: FloatArray | None = None
        best_d = current if feasible else math.inf
        # each outside family's search starts where the same family's answer was the last
        # time (search.family_last_clear): the answer moves little from tick to tick
        guesses, self._family_s = self._family_s, []
        if away is not None:  # (the guesses are the hover families' s)
            guesses = []
        # the first interval near rest only (a precaution: braking at speed its inputs are
        # hover's own brake a little eased; the stall it is for is at rest)
        near_rest = (
            not inside
            and away is None
            and math.hypot(float(xa[3]), float(xa[4]), float(xa[5])) <= FAMILIES_FIRST_SPEED_M_S
        )
        outside_wide: bool | None = None  # (one world query, made where it is needed)

        def on_family(b: FloatArray, d: FloatArray) -> Callable[[float], bool]:
            return lambda s: ok(b + s * d)

        for i, (base, target, lo_s) in enumerate(families):
            base = np.minimum(np.maximum(base, u_lo), u_hi)
            span = np.minimum(np.maximum(target, u_lo), u_hi) - base
            at_hover = not inside and lo_s == 0.0 and base.tolist() == self._hover.tolist()
            known = (at_hover and hover_clear is True) or (
                away is not None and lo_s == 0.0 and base.tolist() == away[0].tolist()
            )  # (_scaled_start_away checked its base)
            guess = -1.0 if inside or i >= len(guesses) else guesses[i]
            fine = near_rest and self._first_interval_room(span, lo_s) > FIRST_INTERVAL_MIN_M
            if fine and outside_wide is None:
                # and only from outside the wider clearance it checks with, which first_contact
                # cannot see a path start inside of (from 1 mm outside the clearance a 0.21 m/s
                # creep into the wall was "clear", and a vehicle late by its delay went 1.1 cm
                # into it)
                wide = rho + FIRST_INTERVAL_SLACK_M
                outside_wide = self.world.distance(xa[0:3], wide + 0.1) > wide + TOUCH_TOLERANCE_M
            fine = fine and bool(outside_wide)
            if self._bisect_kernel is not None and not inside:
                base_ok, lo_s = self._bisect_compiled(
                    xa, heading_rad, base, span, lo_s, known, rho, guess, (xh, p0, rot), fine
                )
                if at_hover:
                    if not base_ok:
                        return self._scaled_start_away(retry)  # hover is not clear
                    hover_clear = True
            else:
                base_ok = known or ok(base + lo_s * span)
                if base_ok:
                    lo_s = search.family_last_clear(
                        on_family(base, span),
                        lo_s,
                        self.config.scaled_start_steps,
                        guess,
                        self._slack_check(xa, heading_rad, base, span, rho) if fine else None,
                    )
            if not inside and away is None:
                self._family_s.append(lo_s if base_ok else -1.0)
            if not base_ok:
                continue
            found = base + lo_s * span
            if dist(found - u0) < best_d:
                best_u, best_d = found, dist(found - u0)
        if not inside and hover_clear is None:
            if not self._clear(xa, self._hover, heading_rad, rho):
                return self._scaled_start_away(retry)
        if best_u is None:
            return None
        start = best_u.tolist()
        done = self._iterated
        if (
            done is not None
            and done[0] == start
            and done[1] == start
            and done[3] is initial
            and done[4] is xh
            and done[5] is u0
        ):
            r = done[2]  # the same iteration (the same state, input, planes and start) ran already
        else:
            iterate = self._iterate_compiled if self._loop is not None else self._iterate
            r = iterate(xh, p0, rot, level, u0, initial, best_u, best_u)
        if r.feasible and not r.nonfinite and not r.contact_left:
            cand = np.minimum(np.maximum(u0 + r.du, u_lo), u_hi)
            if dist(cand - u0) < best_d and ok(cand):
                best_u, best_d = cand, dist(cand - u0)
        return best_u - u0, self.predict(xa, best_u, heading_rad).positions, 1 + r.iterations

    def _scaled_start_away(self, retry: _Retry) -> tuple[FloatArray, FloatArray, int] | None:
        """_scaled_start's second try, where hover's path is not clear (outside the clearance,
        near rest): its families from _away_base's input, or None where there is none or its
        path is not clear either. retry: _scaled_start's arguments (inside False)."""
        xh, p0, rot, level, xa, u0, du, heading_rad, rho, initial, constraints, feasible = retry
        if math.hypot(float(xa[3]), float(xa[4]), float(xa[5])) > FAMILIES_FIRST_SPEED_M_S:
            return None  # (braking at speed, an edge of the clear set is no answer: see there)
        hover_path = self.predict(xa, self._hover, heading_rad).positions
        wide = rho + AWAY_SLACK_M  # (every check of this try: an edge followed late), only
        # from outside that wider clearance: first_contact cannot see a path start inside it
        if self.world.distance(xa[0:3], wide + 0.1) > wide + TOUCH_TOLERANCE_M:
            rho = wide
        for share in AWAY_SHARES:  # the slowest that is clear: no more than the drift needs
            away = self._away_base(xa[0:3], u0, rot, rho, hover_path, share)
            if away is None:
                return None
            if self._clear(xa, away[0], heading_rad, rho):
                break
        else:
            return None
        return self._scaled_start(
            xh, p0, rot, level, xa, u0, du, heading_rad, rho, initial, False, constraints,
            feasible, away,
        )  # fmt: skip

    def _away_base(
        self,
        p: FloatArray,
        u0: FloatArray,
        rot: FloatArray,
        rho: float,
        hover_path: FloatArray,
        share: float,
    ) -> tuple[FloatArray, FloatArray | None] | None:
        """For a model whose input is a velocity, outside the clearance: the least velocity
        that draws away at share x exit_speed_m_s from every obstacle (plane at its nearest
        point, the CORNER_PLANES nearest) whose clearance hover's path enters (where none
        does as a plane, every one within AWAY_NEAR_M of the clearance) and approaches no
        other within the distance it covers over the horizon, as an input; None for other
        models, with no obstacle that near, or where no velocity does it (a slot). In a
        corner of the floor and two walls, drifting down, a climb: not a back-out from
        the walls the drift does not reach. With it, the velocity nearest the operator's
        input u0 that draws away the same from the obstacles hover's path enters (its slide
        along them; None where it is the first)."""
        if self.model.input_velocity(self._hover) is None:
            return None
        cfg = self.config
        speed = cfg.exit_speed_m_s if math.isfinite(cfg.exit_speed_m_s) else 0.5
        reach = rho + max(AWAY_NEAR_M, speed * self._n_steps * self._step)
        planes = self._initial_planes(p, reach)
        planes.sort(key=lambda plane: float(np.sum((plane[0] - p) ** 2)))
        planes = planes[:CORNER_PLANES]
        normals = [rot.T @ n for _, n, _ in planes]
        entered = [float(np.min(hover_path @ n - n @ q)) < rho for q, n, _ in planes]
        if not any(entered):
            entered = [float(n @ (p - q)) < rho + AWAY_NEAR_M for q, n, _ in planes]
        need = [share * speed if e else 0.0 for e in entered]
        if not any(c > 0.0 for c in need):
            return None
        out: list[FloatArray] = []
        entered_only = [n for n, c in zip(normals, need, strict=True) if c > 0.0]
        for origin, rows, needs in (
            (np.zeros(3), normals, need),
            # (the slide heeds only the planes it draws away from: the family's checks see
            # the rest)
            (self.model.input_velocity(u0), entered_only, [c for c in need if c > 0.0]),
        ):
            v = None if origin is None else _least_velocity(rows, needs, origin)
            u = None if v is None else self.model.velocity_input(v)
            if u is None:
                if not out:
                    return None
                break
            out.append(np.minimum(np.maximum(u, self.model.u_min), self.model.u_max))
        slide = out[1] if len(out) > 1 and out[1].tolist() != out[0].tolist() else None
        return out[0], slide

    def _first_interval_room(self, span: FloatArray, lo_s: float) -> float:
        """How far the first point of a family's grid above its base would fly over the
        horizon at the speed it adds to the base's (m; 0 for a model whose input is no
        velocity): where that is short, the grid's resolution is the room's already."""
        ask = self.model.input_velocity(span)
        if ask is None:
            return 0.0
        first = (1.0 - lo_s) * 0.5**self.config.scaled_start_steps
        speed = math.hypot(float(ask[0]), float(ask[1]), float(ask[2]))
        return first * speed * self._n_steps * self._step

    def _slack_check(
        self, xa: FloatArray, heading_rad: float, base: FloatArray, span: FloatArray, rho: float
    ) -> Callable[[float], bool]:
        """The check of a family's first interval (search.family_last_clear's fine): clear
        with FIRST_INTERVAL_SLACK_M more clearance."""
        wide = rho + FIRST_INTERVAL_SLACK_M
        return lambda s: self._clear(xa, base + s * span, heading_rad, wide)

    def _bisect_compiled(
        self,
        xa: FloatArray,
        heading_rad: float,
        base: FloatArray,
        span: FloatArray,
        lo_s: float,
        known_clear: bool,
        rho: float,
        guess: float = -1.0,
        frame: tuple[FloatArray, FloatArray, FloatArray] | None = None,
        first_interval: bool = True,
    ) -> tuple[bool, float]:
        """The scaled start's search of the family base + s span in one compiled call
        (fastloop's bisect, every check as _clear makes it): (whether base + lo_s span is
        clear, the last clear s), from guess (the last call's s; negative: bisection), and
        where no point of the grid above lo_s is clear, in the first interval with
        FIRST_INTERVAL_SLACK_M more clearance (first_interval False: not there). The horizon
        is the one set for xa (_horizon_for). frame: _heading_state(xa, heading_rad) where
        the caller has it already."""
        assert self._bisect_kernel is not None
        xh, p0, rot = self._heading_state(xa, heading_rad) if frame is None else frame
        ok, s = self._bisect_kernel(
            xh,
            p0,
            rot,
            heading_rad == 0.0,
            np.ascontiguousarray(base, dtype=float),
            np.ascontiguousarray(span, dtype=float),
            float(lo_s),
            bool(known_clear),
            int(self.config.scaled_start_steps),
            float(guess),
            rho + FIRST_INTERVAL_SLACK_M - TOUCH_TOLERANCE_M if first_interval else -1.0,
            *search.path_check_args(self, rho),
        )
        return bool(ok), float(s)

    def _corner_exits(
        self, u0: FloatArray, p0: FloatArray, rot: FloatArray, rho: float
    ) -> list[FloatArray]:
        """From inside the clearance, for a model whose input is a velocity: the least
        velocity that leaves every overlapped plane at exit_speed_m_s and approaches no other
        obstacle within the distance such an exit covers over the horizon, and the velocity
        nearest the operator's that does the same (none where no velocity does). In an acute
        corner the overlapped planes' summed normal pointed into the other wall (issue 12: a
        velocity vehicle hovered in a 30-degree apex, brake after brake, and a gust drifted it
        onto the wall); such an exit backs out of the corner."""
        ask = self.model.input_velocity(u0)
        if ask is None:
            return []
        cfg = self.config
        speed = cfg.exit_speed_m_s if math.isfinite(cfg.exit_speed_m_s) else 0.5
        reach = rho + speed * self._n_steps * self._step
        normals, need = [], []
        planes = self._initial_planes(p0, reach)
        planes.sort(key=lambda plane: float(np.sum((plane[0] - p0) ** 2)))
        for q, n, _ in planes[:CORNER_PLANES]:
            normals.append(rot.T @ n)
            inside = float(n @ (p0 - q)) < rho - TOUCH_TOLERANCE_M
            need.append(speed if inside else 0.0)
        if not any(c > 0.0 for c in need):
            return []
        out: list[FloatArray] = []
        for base in (np.zeros(3), ask):
            v = _least_velocity(normals, need, base)
            u = None if v is None else self.model.velocity_input(v)
            if u is None:
                continue
            u = np.minimum(np.maximum(u, self.model.u_min), self.model.u_max)
            if not any(np.array_equal(u, w) for w in out):  # (one where the ask already exits)
                out.append(u)
        return out

    def _exits(
        self,
        u0: FloatArray,
        rot: FloatArray,
        initial: list[tuple[FloatArray, FloatArray, float]],
    ) -> list[FloatArray]:
        """From inside the clearance, for a model whose input is a velocity: the input that
        leaves at exit_speed_m_s along the overlapped planes' normal, and that plus the
        operator's input less its push into them (none for other models). A gust the velocity
        loop does not hold against pushed the velocity vehicle up into a ceiling at 0.1 m/s
        while hover, the brake, stood: hover does not exit."""
        normal = np.sum([n for _, n, t_c in initial if t_c == 0.0], axis=0)
        ask = self.model.input_velocity(u0)
        if ask is None or not np.linalg.norm(normal) > 1e-9:
            return []
        n_h = rot.T @ (normal / np.linalg.norm(normal))
        speed = self.config.exit_speed_m_s if math.isfinite(self.config.exit_speed_m_s) else 0.5
        out = []
        for v in (speed * n_h, speed * n_h + ask - min(0.0, float(ask @ n_h)) * n_h):
            u = self.model.velocity_input(v)
            if u is not None:
                out.append(np.minimum(np.maximum(u, self.model.u_min), self.model.u_max))
        return out

    def _clear_after_exit(
        self, x: FloatArray, u: FloatArray, heading_rad: float, rho: float
    ) -> bool:
        """From inside the clearance: whether u's path is out of it by the exit step and
        clear from there on (first_contact cannot see a path that starts inside)."""
        pos = self.predict(x, u, heading_rad).positions
        k = self._exit_k
        if (
            not bool(np.all(np.isfinite(pos)))
            or self.world.distance(pos[k], rho) < rho - TOUCH_TOLERANCE_M
        ):
            return False
        try:
            hit = self.world.first_contact(pos[k:], rho - TOUCH_TOLERANCE_M, self.config.collision)
        except NonFinitePathError:
            return False
        return hit is None

    def _not_finite(
        self,
        u_op: FloatArray,
        clipped: bool,
        constraints: list[Constraint],
        nominal: FloatArray,
        safe: FloatArray,
        iterations: int,
    ) -> Decision:
        """The decision when a path or a sensitivity was not finite: NONFINITE, hover input."""
        self._warm = None
        self._last_delta = None
        u_hover = self.model.hover_input()
        return Decision(
            u_operator=u_op,
            u_safe=u_hover,
            changed=bool((u_hover != u_op).any()),
            clipped=clipped,
            status=FilterStatus.NONFINITE,
            constraints=tuple(constraints),
            times=self._times,
            nominal_path=nominal,
            safe_path=safe,
            iterations=iterations,
            max_violation_m=math.inf,
        )

    def _iterate_compiled(
        self,
        xh: FloatArray,
        p0: FloatArray,
        rot: FloatArray,
        level: bool,
        u0: FloatArray,
        initial: list[tuple[FloatArray, FloatArray, float]],
        warm: FloatArray | None,
        lin: FloatArray,
        bounds: tuple[FloatArray, FloatArray] | None = None,
    ) -> IterationResult:
        """_iterate in one compiled call (avoidance.fastloop): the same steps, no Python
        objects until the end."""
        model, cfg = self.model, self.config
        u_lo, u_hi = (model.u_min, model.u_max) if bounds is None else bounds
        if initial:
            init_q = np.array([q for q, _, _ in initial])
            init_n = np.array([n for _, n, _ in initial])
        else:
            init_q = init_n = self._no_planes
        assert self._loop is not None and self._params is not None
        # (du, iterations, feasible, violation, contact_left, nonfinite, rows, record, safe,
        # nominal): see fastloop's loop
        out = self._loop(
            xh,
            p0,
            rot,
            level,
            u0,
            u_lo,
            u_hi,
            self._params,
            self._step,
            self._n_steps,
            self._hdiff,
            self._world_args,
            cfg.collision == "offset",
            self._sample_steps,
            cfg.clearance_m,
            TOUCH_TOLERANCE_M,
            CONSTRAINT_SLACK_M,
            PROGRESS_TOLERANCE_M,
            SAME_ITERATE_TOLERANCE,
            cfg.violation_tolerance_m,
            cfg.max_iterations,
            cfg.bounds_in_solve,
            cfg.deepest_point,
            cfg.velocity_constraints,
            cfg.velocity_horizon_s,
            self._exit_k,
            cfg.exit_speed_m_s,
            self._no_warm if warm is None else warm,
            warm is not None,
            lin,
            init_q,
            init_n,
            self.solver.transform,
            self._box_rows,
        )
        (r0, r1), record = out[6], out[7]
        az, bz, kind, cq, cn, cc, ctc, cte = record
        # the scalars as Python floats in one conversion per array (not one per element)
        constraints = [
            Constraint(_KINDS[k], q, n, c, tc, te, a, b)
            for k, q, n, c, tc, te, a, b in zip(
                kind[r0:r1].tolist(),
                cq[r0:r1],
                cn[r0:r1],
                cc[r0:r1].tolist(),
                ctc[r0:r1].tolist(),
                cte[r0:r1].tolist(),
                az[r0:r1],
                bz[r0:r1].tolist(),
                strict=True,
            )
        ]
        du, iterations, feasible, violation, contact_left, nonfinite = out[:6]
        return IterationResult(
            du,
            iterations,
            feasible,
            violation,
            contact_left,
            nonfinite,
            constraints,
            out[8],
            out[9],
        )

    # the Python loop (avoidance.iteration), the fallback search and the refinement
    # (avoidance.search), each in a file of its own
    _iterate = iteration.iterate
    _constraints_for = iteration.constraints_for
    _clear = search.clear
    _refine = search.refine
    _candidates = search.candidates
    _search = search.search
    _least_real_violation = search.least_real_violation

    def _initial_planes(
        self, p0: FloatArray, rho: float
    ) -> list[tuple[FloatArray, FloatArray, float]]:
        """Obstacles already inside the clearance at t = 0 (section 4.4.2, eq. 4.15).

        Each gives the plane to be pushed back behind. The normal points from the touched point
        to the vehicle; for a world with trusted normals, a vehicle that is behind a face (it
        has crossed the surface) is pushed back to the face's free side instead, unless another
        obstacle stands between it and that face.
        """
        world = self.world
        idx, dist, pts = world.near(p0, rho - TOUCH_TOLERANCE_M, 32)
        planes: list[tuple[FloatArray, FloatArray, float]] = []
        for t, d, q in zip(idx, dist, pts, strict=True):
            n = world.normals[t]
            if not world.two_sided and world.has_face[t]:
                signed = float(n @ (p0 - q))
                foot = p0 - float(n @ (p0 - world.triangles[t, 0])) * n
                off = foot - q
                if signed < 0 and float(off @ off) < 1e-18:
                    if not world.segment_crosses(p0, q, skip=int(t)):
                        planes.append((q, n.copy(), 0.0))
                        continue
            if d > 1e-12:
                normal = (p0 - q) / d
            elif world.has_face[t]:
                normal = n.copy()
            else:
                continue
            planes.append((q, normal, 0.0))
        # one plane per distinct direction, the most demanding one
        unique: list[tuple[FloatArray, FloatArray, float]] = []
        for q, n, t_c in planes:
            c = float(n @ q)
            for j, (q2, n2, _) in enumerate(unique):
                if float(n @ n2) > 0.9999:
                    if c > float(n2 @ q2):
                        unique[j] = (q, n, t_c)
                    break
            else:
                unique.append((q, n, t_c))
        return unique[:6]
