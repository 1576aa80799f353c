"""The safety filter's configuration (FilterConfig) and the tolerances every loop shares."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from avoidance.errors import InvalidInputError

FloatArray = np.ndarray
TOUCH_TOLERANCE_M = 1e-6  # a path this close to the offset surface counts as clear
# Each halfspace is pushed this much further out than the clearance: the linearization of a
# nonlinear model then lands its iterate just outside instead of just inside (section 4.3
# offsets the thesis's halfspaces "slightly" for the same reason).
CONSTRAINT_SLACK_M = 1e-3
# A new halfspace that the current input violates by no more than this beyond the worst
# violation the last solve left adds nothing, and is not solved for again. Far above the
# rounding of the least violation (the exact LP gives it continuously: two loops that differ
# in the last bits then agree on every such choice), far below anything physical.
PROGRESS_TOLERANCE_M = 1e-6
# A solve whose answer moves no input by more than this from the iterate its halfspaces were
# linearized at ends the iteration: the same iterate has the same path, contacts and halfspaces,
# so solving again adds copies of rows already there (with the bounds clipped after the solve,
# rather than in it, it otherwise ran to max_iterations). Far above the two loops' rounding.
SAME_ITERATE_TOLERANCE = 1e-6
# The fallback search's budget of RK4 steps (FilterConfig.fallback_budget_steps None): the
# model's own. Where the dynamics saturate (the velocity vehicle's acceleration limit) the
# operator's full stick lies far from the clear inputs, hover among them, and every nearer
# candidate is a path checked until it collides: in the velocity vehicle's lab campaign at 7 m/s
# (ArduCopter's shaping, 40 flights) the search ran 1,249 times, and found a clear grid input in
# 96 of them within 500 steps, in 1,167 within 1,500 (the same input wherever both found one);
# where it gave up, the brake sent instead could be a full reverse with hover's path clear
# (issue 12). 3,000 steps flew the same campaign figures as 1,500. The AR.Drone's search answers
# the same with either in all but 1 of the bench's 1,000 random states, and 1,500 steps cost
# that case's p99 a third more: it keeps 500 (README: "The search's budget")
SEARCH_BUDGET_STEPS = 500
SATURATING_SEARCH_BUDGET_STEPS = 1500


@dataclass(frozen=True)
class FilterConfig:
    """Parameters of the filter, SI units.

    tau_s: the horizon; dt_s: the RK4 step (the path has round(tau/dt) segments; None, the
    default: the model's own, VehicleModel.step_s, 25 ms for the AR.Drone and 50 ms for the
    velocity vehicle's profiles, no longer than tau; SafetyFilter.config holds it resolved);
    radius_m: the vehicle's enclosing sphere; margin_m: the safety margin added to it;
    max_iterations: the thesis's limit of 10 (section 4.8);
    velocity_constraints: also bound the velocity at tau toward each obstacle by the gap left
    at tau over velocity_horizon_s (the thesis's future work against the overshoot of section
    4.7). Off by default: with deepest_point the overshoot is already gone, and this halfspace
    only slows the approach (tests/test_scenarios.py measures both);
    deepest_point: constrain the position at the time of deepest penetration of each
    obstacle's plane along the current path rather than always at tau (the same as the thesis
    when the path approaches monotonically);
    bounds_in_solve: solve with the input limits as hard constraints (against Fig. 4.9's
    saturation); without them the result is clipped afterwards, as the thesis did;
    velocity_horizon_s: T_v of the velocity constraint;
    path_segments: how many straight segments of the predicted path the collision test uses
    (None: one per RK4 step; the thesis used 1, the first and last point, section 4.3);
    collision: "swept" (the exact swept sphere) or "offset" (the thesis's offset faces);
    fallback_grid: when the halfspaces leave no input (their linearization is conservative in
    non-convex corners) or the iteration limit comes first, try this many evenly spaced values
    per input axis over the bounds, nearest to the operator's input first (in the R-metric),
    and take the first whose predicted path is clear; 0 turns the search off;
    fallback_budget_steps: the most RK4 steps the search may integrate in one call (a
    candidate's path is checked as it is integrated and dropped at its first contact, so most
    cost a few steps); when they are spent the search gives up and the least-violating answer
    stands: this bounds a call's worst case (README, bench). None: the model's own,
    SATURATING_SEARCH_BUDGET_STEPS for a model whose dynamics saturate (the velocity
    vehicle), SEARCH_BUDGET_STEPS otherwise;
    exit_time_s: a vehicle already inside the clearance is to be back out by this time (the
    thesis: by tau);
    exit_speed_m_s: from deeper inside than this speed undoes by exit_time_s, it is to be back
    out by the time this speed takes (or, if the horizon is shorter, that much nearer by its
    end): a gentle push out, never a full reverse for a depth no input can undo in time
    (the thesis: any depth by tau, inf);
    violation_tolerance_m: when no input meets every halfspace, the answer is the nearest input
    whose violations are within this of the least possible, rather than the least exactly:
    a halfspace that the inputs can hardly move (where the path touches in the next tenth of
    a second, already decided by the state) drove the exact least violation to a corner of
    the bounds (full climb, full roll) for the last fraction of a millimetre, and the sent
    input jumped there and back (issue 17). It is spent inside the margin; 0: the exact
    least violation (the thesis clipped an unconstrained answer instead);
    stop_margin_s: the horizon is at least the time the vehicle takes to stop from its current
    speed (the model's stopping_time_s) plus this, up to max_horizon_s: with a tau shorter than
    the stopping time, a wall beyond the horizon is seen only when it can no longer be avoided
    (issue 12, point 2: 9 cm deep at tau 0.75). None: tau whatever the speed (the thesis);
    max_horizon_s: the longest horizon that rule may set;
    refine_steps: after a clear input is found for a nonlinear model, bisect this many times
    on the segment from the operator's input to it for the clear input nearest the operator's
    (the halfspaces are linearized at the operator's input: where the model saturates, as the
    velocity model's acceleration limit does, their answer can stop the vehicle far short of
    the wall). Off (0) by default: the warm start does the same at one prediction, not five;
    never from inside the clearance (a path that starts inside is not seen entering it);
    scaled_start_steps: for a saturating model, when the answer is constrained or infeasible,
    bisect this many times for the largest clear share of the operator's input (from hover;
    near rest, where no share above hover is clear, the first interval is bisected as many
    times again, with 2 cm more clearance: avoidance.filter.FIRST_INTERVAL_SLACK_M)
    and solve once more linearized there; the nearer clear answer is kept (issue 12 point 3:
    an answer linearized at a saturated input can reverse where the nearest clear input goes
    on more slowly). Over horizons of 2.5 s or more, and over any horizon near rest (up to
    1 m/s). 0: off (the thesis);
    smooth_step: how far the filter's correction (the sent input less the operator's) may move
    from one call to the next, as a fraction of each input's range: a cleared answer that
    moves it further is replaced by the correction moved this far (or twice this far) toward
    it, if that input's path is clear too; otherwise the answer stands (issue 17: noise on the
    state moved the nearest clear input across half its range and back in one tick, where an
    input between the two was as safe). Only while the operator holds the sticks (their input
    moved less than this of each range since the last call): an input the
    operator moved is answered at once by the nearest clear input, and a FREE one is then the
    operator's own. The avoidance's own change is what is limited, as ArduPilot's
    AVOID_ACCEL_MAX limits its own. Where the line toward the new answer leaves the clear
    set, the nearest clear input to the operator's within one (then two) steps of the last
    correction is solved for, the step's box as the bounds. A brake (an infeasible answer) is
    eased the same way, by an input whose path is clear. From inside the clearance (where
    a path that starts inside is not seen entering it) only as smooth_inside says; 0: off
    (the thesis);
    smooth_tolerance_m: what of the margin an eased input may spend when no input within its
    step is clear: its path may come this far inside the clearance, or, easing a brake, no
    deeper than the brake's own path, never to the radius (issue 17: near a wall a 1 cm
    pose noise moved the clear set out of a step's reach, and the answer jumped across half
    a range for the last centimetre of a margin of 10); 0: eased only onto clear paths;
    smooth_hold: while the operator holds the sticks, a `constrained` answer whose
    correction moved less than this fraction of every input's range from the last call's is
    not sent if the last correction, on the operator's input now, is no nearer the
    operator's input than the answer (in the solve's metric) and still has a clear path:
    that is sent instead (the same input to the bit), until the answer moves further, asks
    for more correction, or the last correction's path is no longer clear (issue 17: the
    state's noise moved the nearest clear input a few hundredths of a range from tick to
    tick, most of the mean step of a disturbed flight). So only a correction's easing off is
    delayed, never its growth, and the input sent is within this of the nearest clear
    input. Never from inside the clearance, and only with smooth_step on; 0: off (the
    thesis);
    smooth_inside: with smooth_step on, from inside the clearance too: an answer
    (`constrained` or `infeasible`) that moves the correction more than a step is replaced
    by the correction moved one (or two) steps toward it where that input's path leaves the
    clearance as an eased input must (SafetyFilter._leaves: out of it at the exit step and
    clear after; never nearer anything before then than the answer's own path less
    smooth_tolerance_m, never to the radius; never more than smooth_tolerance_m into a
    clearance it did not start inside). Only the line toward the answer is tried (issue 17:
    most of the campaigns' jumps left came from a few millimetres inside, where a noisy
    velocity sent full climb or full reverse for one tick); False: nothing eased from
    inside (the thesis);
    smooth_hold_calls: the most calls in a row that hold the last correction (10: 0.2 s at
    50 Hz); the next call sends its answer, and the hold may start again from there. Held
    without a bound, a correction the vehicle needs less and less of was still clear and
    stayed: at rest short of a wall, with full stick toward it, the vehicle stayed 9-13 cm
    short of the offset wall (tests/test_scenarios.py), the tilt that would let it on being
    within the band;
    disturbance_one_sided_m: a disturbance the filter is told (SafetyFilter.set_disturbance)
    is predicted with less each part of it that pushes the vehicle away from a triangle
    within this distance of its centre, or farther by what the vehicle closes on it at its
    speed over the horizon (up to 3 m farther; nearest first, up to 8): only what tightens the
    constraints is believed. A push away from a wall lets the vehicle
    approach it faster, and a gust that reverses within the observer's time constant then
    finds it too fast (issue 12: a corner run of the lab's campaign kept 2.5 cm with the whole
    disturbance). 0: the whole disturbance;
    warm_start: when the operator's path is not clear, linearize the first halfspace at the
    last call's answer (if it was CONSTRAINED) rather than at the operator's input; that
    answer is on the boundary already, so one solve usually lands on it again (sliding along
    a wall: about one solve per call instead of two), and a saturating model is no longer
    stopped far short of the wall (velocity vehicle: 0.53 m short without, at the margin
    with). Every answer's path is still checked; reset() forgets the last answer;
    weight: R of eq. 3.4, or None for the model's default.
    """

    tau_s: float = 1.25
    dt_s: float | None = None
    radius_m: float = 0.3
    margin_m: float = 0.1
    max_iterations: int = 10
    velocity_constraints: bool = False
    deepest_point: bool = True
    bounds_in_solve: bool = True
    velocity_horizon_s: float = 0.5
    path_segments: int | None = None
    collision: str = "swept"
    fallback_grid: int = 5
    fallback_budget_steps: int | None = None
    exit_time_s: float = 0.5
    exit_speed_m_s: float = 0.5
    violation_tolerance_m: float = 0.005
    stop_margin_s: float | None = 0.25
    max_horizon_s: float = 6.0
    refine_steps: int = 0
    scaled_start_steps: int = 5
    smooth_step: float = 0.1
    smooth_tolerance_m: float = 0.01
    smooth_hold: float = 0.05
    smooth_inside: bool = True
    smooth_hold_calls: int = 10
    disturbance_one_sided_m: float = 0.5
    warm_start: bool = True
    weight: FloatArray | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        for name in ("tau_s", "dt_s", "radius_m"):
            v = getattr(self, name)
            if name == "dt_s" and v is None:  # the model's own step (VehicleModel.step_s)
                continue
            if not (
                isinstance(v, int | float)
                and not isinstance(v, bool)
                and math.isfinite(v)
                and v > 0
            ):
                raise InvalidInputError(f"filter config: {name} must be > 0, got {v!r}")
        if not (math.isfinite(self.margin_m) and self.margin_m >= 0):
            raise InvalidInputError(f"filter config: margin_m must be >= 0, got {self.margin_m}")
        if self.max_iterations < 1:
            raise InvalidInputError("filter config: max_iterations must be at least 1")
        if self.dt_s is not None and self.dt_s > self.tau_s:
            raise InvalidInputError("filter config: dt_s must not exceed tau_s")
        if self.path_segments is not None and self.path_segments < 1:
            raise InvalidInputError("filter config: path_segments must be at least 1")
        if not (self.exit_speed_m_s > 0):  # (inf allowed: any depth by exit_time_s)
            raise InvalidInputError(
                f"filter config: exit_speed_m_s must be > 0, got {self.exit_speed_m_s!r}"
            )
        if not (math.isfinite(self.violation_tolerance_m) and self.violation_tolerance_m >= 0):
            raise InvalidInputError(
                "filter config: violation_tolerance_m must be >= 0, "
                f"got {self.violation_tolerance_m!r}"
            )
        if self.stop_margin_s is not None and not (
            math.isfinite(self.stop_margin_s) and self.stop_margin_s >= 0
        ):
            raise InvalidInputError(
                f"filter config: stop_margin_s must be >= 0 or None, got {self.stop_margin_s!r}"
            )
        if not (math.isfinite(self.max_horizon_s) and self.max_horizon_s >= self.tau_s):
            raise InvalidInputError(
                "filter config: max_horizon_s must be a finite number >= tau_s, "
                f"got {self.max_horizon_s!r}"
            )
        if not (math.isfinite(self.smooth_step) and self.smooth_step >= 0):
            raise InvalidInputError(
                f"filter config: smooth_step must be >= 0, got {self.smooth_step!r}"
            )
        if not (math.isfinite(self.smooth_hold) and self.smooth_hold >= 0):
            raise InvalidInputError(
                f"filter config: smooth_hold must be >= 0, got {self.smooth_hold!r}"
            )
        if not (
            isinstance(self.smooth_hold_calls, int)
            and not isinstance(self.smooth_hold_calls, bool)
            and self.smooth_hold_calls >= 1
        ):
            raise InvalidInputError(
                "filter config: smooth_hold_calls must be an integer >= 1, "
                f"got {self.smooth_hold_calls!r}"
            )
        if not (math.isfinite(self.smooth_tolerance_m) and self.smooth_tolerance_m >= 0):
            raise InvalidInputError(
                f"filter config: smooth_tolerance_m must be >= 0, got {self.smooth_tolerance_m!r}"
            )
        if not (math.isfinite(self.disturbance_one_sided_m) and self.disturbance_one_sided_m >= 0):
            raise InvalidInputError(
                "filter config: disturbance_one_sided_m must be >= 0, "
                f"got {self.disturbance_one_sided_m!r}"
            )
        if self.refine_steps < 0:
            raise InvalidInputError("filter config: refine_steps must be >= 0")
        if self.scaled_start_steps < 0:
            raise InvalidInputError("filter config: scaled_start_steps must be >= 0")
        budget = self.fallback_budget_steps
        if budget is not None and (
            isinstance(budget, bool) or not isinstance(budget, int) or budget < 1
        ):
            raise InvalidInputError(
                "filter config: fallback_budget_steps must be None or an integer >= 1, "
                f"got {budget!r}"
            )
        if self.fallback_grid < 0 or self.fallback_grid == 1:
            raise InvalidInputError("filter config: fallback_grid must be 0 or at least 2")
        if self.collision not in ("swept", "offset"):
            raise InvalidInputError(
                f"filter config: collision must be 'swept' or 'offset', got {self.collision!r}"
            )

    @classmethod
    def thesis(cls, **overrides: object) -> FilterConfig:
        """The thesis's own options: position constraints at tau only, the path's first and
        last points, offset faces, the bounds applied after the solve."""
        base: dict[str, object] = {
            "velocity_constraints": False,
            "deepest_point": False,
            "bounds_in_solve": False,
            "path_segments": 1,
            "collision": "offset",
            "fallback_grid": 0,
            "exit_time_s": 1e9,
            "exit_speed_m_s": math.inf,
            "violation_tolerance_m": 0.0,
            "stop_margin_s": None,
            "refine_steps": 0,
            "scaled_start_steps": 0,
            "smooth_step": 0.0,
            "smooth_hold": 0.0,
            "smooth_inside": False,
            "warm_start": False,
        }
        base.update(overrides)
        return cls(**base)  # type: ignore[arg-type]

    @property
    def clearance_m(self) -> float:
        """rho = radius + margin: the distance kept between the centre and every triangle."""
        return self.radius_m + self.margin_m
