"""The closed loop: the filter flying the project's one simulator (no I/O, no clock).

The vehicle is a `drivers.sim.SimVehicle` flown through the flight modes of
`drivers.sim.SimFlight`, exactly as the `sim://` driver flies it: the plant may be a
different model (or the same model with other gains) from the one the filter predicts with,
and the simulator's `SimConfig` holds everything else that separates the flight from the
model (frames, command latency and rate, gusts, pose noise, delay and dropouts). Each control
tick the filter sees the newest pose sample, and what reaches the vehicle is avoidance.policy's
command, the one the live loop sends: HOVER hovers the vehicle (the AR.Drone brakes to a stop,
as its own hover mode does) and LAND lands it. The scenarios, the campaign, the tau study and
the bench fly this loop.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from avoidance.filter import Decision, FilterConfig
from avoidance.models import VehicleModel
from avoidance.policy import (
    Action,
    CommandPolicy,
    Health,
    PolicyConfig,
    commanded_acceleration,
    sent_input,
)
from avoidance.world import World
from drivers.sim import SimConfig, SimFlight, SimVehicle
from estimation import EstimatorConfig, StateAssembler, StateEstimate
from estimation.disturbance import DisturbanceConfig, DisturbanceObserver

FloatArray = np.ndarray
Operator = Callable[[float, FloatArray], FloatArray]  # (t, state) -> operator input


class Filter(Protocol):
    """What the loop needs of a filter: SafetyFilter and the StopSlideFilter baseline."""

    model: VehicleModel
    world: World
    config: FilterConfig

    def __call__(self, x: object, u: object, heading_rad: float = 0.0) -> Decision: ...

    def reset(self) -> None:
        """Forget what earlier calls left (a new flight starts)."""


@dataclass(frozen=True)
class ClosedLoopRun:
    """t (T,) s; x (T, n_x) states; u_operator, u_safe (T, n_u) (u_safe: what was sent);
    status (T,) FilterStatus values as strings ("off" with the filter off, "error" when it
    raised, "stale" when the pose was too old to filter); clearance (T,): distance from the
    centre to the nearest triangle minus the vehicle's radius (negative when touching),
    measured out to max(1 m, twice the clearance): a vehicle farther than that from everything
    reports that distance; reasons (T,): the policy's reason for each tick's command
    (policy.Command); x_seen (T - 1, n_x): the state the filter was given each tick (the
    newest pose sample, or the estimate from it); heading_seen (T - 1,): the heading it was
    given (rad); disturbance_seen (T - 1, 3): the acceleration the filter predicted with each
    tick (SafetyFilter.disturbance, world ENU, m/s^2; NaN rows where it had none), None for a
    flight without a disturbance observer."""

    t: FloatArray
    x: FloatArray
    u_operator: FloatArray
    u_safe: FloatArray
    status: tuple[str, ...]
    clearance: FloatArray
    reasons: tuple[str, ...] = ()
    x_seen: FloatArray | None = None
    heading_seen: FloatArray | None = None
    disturbance_seen: FloatArray | None = None

    def state_error(self) -> tuple[float, float]:
        """The RMS error of the position (m) and the velocity (m/s) the filter was given,
        against the truth at the same tick (so a pose's delay counts as error)."""
        if self.x_seen is None or len(self.x_seen) == 0:
            return 0.0, 0.0
        d = self.x_seen[:, 0:6] - self.x[: len(self.x_seen), 0:6]
        pos = float(np.sqrt(np.mean(np.sum(d[:, 0:3] ** 2, axis=1))))
        vel = float(np.sqrt(np.mean(np.sum(d[:, 3:6] ** 2, axis=1))))
        return pos, vel

    @property
    def hover_ticks(self) -> int:
        """Ticks on which the policy sent hover or land instead of a filtered input."""
        return sum(r.startswith(("hover", "land")) for r in self.reasons)

    @property
    def longest_hover_s(self) -> float:
        """The longest run of hover ticks, seconds."""
        if len(self.t) < 2:
            return 0.0
        best = run = 0
        for r in self.reasons:
            run = run + 1 if r.startswith(("hover", "land")) else 0
            best = max(best, run)
        return best * float(self.t[1] - self.t[0])

    def smoothness(self, u_min: FloatArray, u_max: FloatArray) -> Smoothness:
        """How much the sent input moved from tick to tick (issue 17), each input as a
        fraction of its range [u_min, u_max]."""
        return smoothness(self.u_safe, self.u_operator, u_min, u_max)

    @property
    def min_clearance_m(self) -> float:
        return float(np.min(self.clearance))

    @property
    def collided(self) -> bool:
        return self.min_clearance_m < 0.0


@dataclass(frozen=True)
class Smoothness:
    """How much a flight's sent input moved from one tick to the next, each input as a
    fraction of its range: max_step, the largest move of any input; mean_step, the mean move
    over ticks and inputs; jumps_over_half and jumps_over_quarter, the ticks on which some
    input moved more than 50 % (25 %) of its range while the operator's own input moved less
    than 25 % of it (a jump the operator did not ask for)."""

    max_step: float
    mean_step: float
    jumps_over_half: int
    jumps_over_quarter: int


OPERATOR_JUMP = 0.25  # an operator input that moved this much of its range asked for a jump


def smoothness(
    u_sent: FloatArray, u_operator: FloatArray, u_min: FloatArray, u_max: FloatArray
) -> Smoothness:
    """Smoothness of the sent inputs u_sent (T, m) against the operator's u_operator (T, m)
    (clipped to the bounds first), inputs within [u_min, u_max]; rows of NaN (ticks that sent
    nothing) are left out of both sides of a step."""
    span = np.asarray(u_max, dtype=float) - np.asarray(u_min, dtype=float)
    if len(u_sent) < 2:
        return Smoothness(0.0, 0.0, 0, 0)
    step = np.abs(np.diff(u_sent, axis=0)) / span
    op = np.clip(u_operator, u_min, u_max)
    asked = (np.abs(np.diff(op, axis=0)) / span >= OPERATOR_JUMP).any(axis=1)
    ok = np.isfinite(step).all(axis=1)
    step, asked = step[ok], asked[ok]
    if len(step) == 0:
        return Smoothness(0.0, 0.0, 0, 0)
    worst = step.max(axis=1)
    return Smoothness(
        float(worst.max()),
        float(step.mean()),
        int(np.sum((worst > 0.5) & ~asked)),
        int(np.sum((worst > 0.25) & ~asked)),
    )


def takes_disturbance(flt: object) -> bool:
    """Whether a filter predicts with a disturbance it is told (SafetyFilter.set_disturbance:
    an RK4 model, compiled), so a loop runs a disturbance observer for it."""
    return bool(getattr(flt, "takes_disturbance", False))


# The observer's low-pass on an estimator told the commands: that estimator's acceleration
# less the model's is its random walk's part, already the model's error smoothed by the
# estimator (commanded_jerk_psd), so the observer need not smooth it for a second; 1 s on top
# made the pair slow to see a gust (README, "The model's error")
TOLD_COMMANDS_TIME_CONSTANT_S = 0.1


def told_commands(estimate: bool | str) -> bool:
    """Whether a flight's choice of state (True: the estimate, the default; "commands": the
    same; "kinematic": the estimate not told the commands; False: the raw pose sample) is an
    estimator told each command's acceleration."""
    return estimate is True or estimate == "commands"


def default_disturbance(
    model: VehicleModel, on: bool = True, estimate: bool | str = True
) -> DisturbanceConfig | None:
    """The disturbance observer a flight that asked for one (`on`: `fly`'s disturbance =
    true, --disturbance; the default) runs, for a model whose error can be observed
    (VehicleModel.disturbance_observable: the AR.Drone's) flown on an estimate: on the
    estimate told the commands (estimate True or "commands", the default) with the low-pass
    TOLD_COMMANDS_TIME_CONSTANT_S, on the kinematic estimate ("kinematic") with
    DisturbanceConfig()'s; None for the other models, when `on` is False and without an
    estimate (False: the raw pose sample). The campaign, the scenarios and `fly` all ask
    this, so they fly the same thing."""
    if not (on and estimate is not False and getattr(model, "disturbance_observable", False)):
        return None
    if told_commands(estimate):
        return DisturbanceConfig(time_constant_s=TOLD_COMMANDS_TIME_CONSTANT_S)
    return DisturbanceConfig()


def observe_disturbance(
    observer: DisturbanceObserver,
    flt: Any,
    e: StateEstimate,
    u_in_force: FloatArray,
    heading_rad: float,
    decide: CommandPolicy | None = None,
    now_s: float = 0.0,
) -> None:
    """One tick's disturbance: the estimate's acceleration against the model's at the estimate
    under the input in force at the heading the filter is given, folded into the observer,
    and the filter told the result before it is asked. The input in force is the last
    command's (u_in_force: avoidance.policy.sent_input), or for a filter whose model follows
    each input its command delay late (SafetyFilter.command_delay_s) the one that delay old
    (the first of decide.in_flight at the tick's time now_s, on the clock decide.tick is
    given): the
    vehicle still flies it, and the newest one read against it would be a push that is not
    there. The closed loop and `fly` both call this, so they fly the same filter."""
    delay = float(getattr(flt, "command_delay_s", 0.0))
    if delay > 0.0 and decide is not None:
        u_in_force = decide.in_flight(now_s, delay, heading_rad)[0][1]
    flt.set_disturbance(observer.update(e.t_s, e.x, e.acceleration, u_in_force, heading_rad))


def sim_kind(model: VehicleModel) -> str:
    """The simulator's flight-mode kind for a plant: the AR.Drone's inputs (its braking
    hover), or any other model's (hover is its hover input)."""
    return "ardrone" if model.name.startswith("ardrone") else "velocity"


def run_closed_loop(
    flt: Filter,
    x0: FloatArray,
    operator: Operator,
    duration_s: float,
    *,
    control_dt_s: float = 0.02,
    plant: VehicleModel | None = None,
    filter_on: bool = True,
    sim: SimConfig | None = None,
    rng: np.random.Generator | None = None,
    policy: PolicyConfig | None = None,
    estimator: EstimatorConfig | None = None,
    disturbance: DisturbanceConfig | None = None,
) -> ClosedLoopRun:
    """Fly for duration_s from x0 (in the air): each tick the operator's input, from the
    newest pose sample, goes through the filter (unless filter_on is False) and the policy's
    command goes to the simulated vehicle. sim: the simulator's imperfections (default none,
    and no floor: the world's own surfaces are what the vehicle can hit); rng (default seed
    0) draws them. The pose's age (delay and dropouts) goes to the policy. estimator: feed
    the filter the state estimated from the pose samples (estimation.KinematicEstimator:
    position and velocity fused, and for the AR.Drone its attitude, predicted to the tick:
    estimation.StateAssembler) instead of the newest sample itself
    (None: the sample, noise and delay and all). disturbance: with an estimator, measure the
    model's error each tick (estimation.DisturbanceObserver) and have the filter predict with
    it (observe_disturbance), as `fly` does; None: the model alone."""
    cfg = sim if sim is not None else SimConfig(floor_z_m=None)
    flt.reset()
    model = flt.model
    u_hover = model.hover_input()
    decide = CommandPolicy(model.u_min, model.u_max, u_hover, policy or PolicyConfig())
    plant_model = plant or model
    vehicle = SimVehicle(
        plant_model, x0, config=cfg, rng=rng if rng is not None else np.random.default_rng(0)
    )
    flight = SimFlight(
        vehicle,
        sim_kind(plant_model),  # type: ignore[arg-type]
        period_s=control_dt_s,
        airborne=True,
        command_timeout_s=max(0.5, 5 * control_dt_s),
    )
    n = round(duration_s / control_dt_s)
    xs = np.empty((n + 1, plant_model.n_x))
    uo = np.empty((n, model.n_u))
    us = np.empty((n, model.n_u))
    status: list[str] = []
    reasons: list[str] = []
    clear = np.empty(n + 1)
    radius = flt.config.radius_m
    # the clearance is measured out to 1 m (or twice the clearance): farther is reported as
    # that, which keeps the search small (61 us at 4 m, 11 us at 1 m in the open lab)
    far = max(1.0, 2.0 * flt.config.clearance_m)
    distance = flt.world.distance
    landing = False
    est = None
    if estimator is not None:
        est = StateAssembler(12 if model.n_x == 12 else 6, estimator)
    fused = None
    observer = None
    if disturbance is not None and est is not None and filter_on and takes_disturbance(flt):
        observer = DisturbanceObserver(model, disturbance)
    u_in_force = u_hover  # the input the vehicle flies: the flight starts in hover
    x_seen = np.empty((n, plant_model.n_x))
    heading_seen = np.empty(n)
    d_seen = np.full((n, 3), np.nan) if observer is not None else None
    for i in range(n):
        t = i * control_dt_s
        flight.advance_to(t)
        x_true = vehicle.state
        xs[i] = x_true
        clear[i] = distance(x_true[:3], far) - radius
        seen = flight.latest
        assert seen is not None  # a flight starts from a known pose
        age = t - seen.t_s
        u = np.asarray(operator(t, seen.x), dtype=float)
        x_in = seen.x
        heading = seen.yaw_rad
        health = Health(age, age)
        if est is not None:
            if seen is not fused:  # a new sample: fused as `fly` fuses the sim driver's
                est.add_telemetry(vehicle.sample_telemetry(seen, flight.t_s, seen.t_s))
                fused = seen
            e = est.estimate(t)
            if e is not None:
                x_in = seen.x.copy()
                x_in[: est.n_x] = e.x
                if e.attitude_age_s is not None:  # the heading predicted with the attitude
                    heading = e.yaw_rad
                v_age = e.velocity_age_s
                health = Health(e.position_age_s, e.position_age_s if v_age is None else v_age)
                if observer is not None:
                    observe_disturbance(observer, flt, e, u_in_force, heading, decide, t)
        if d_seen is not None:
            d_now = flt.disturbance  # type: ignore[attr-defined]
            if d_now is not None:
                d_seen[i] = d_now
        x_seen[i] = x_in
        heading_seen[i] = heading
        tick = decide.tick(flt if filter_on else None, x_in, u, heading, health, t)
        cmd = tick.command
        if not filter_on:
            status.append("off")
        elif tick.decision is not None:
            status.append(tick.decision.status.value)
        else:
            status.append("error" if tick.filtered else "stale")
        if landing:
            reasons.append(f"land: {cmd.reason}")
        elif cmd.action is Action.SEND:
            flight.send(cmd.u, t)
            reasons.append(cmd.reason)
        elif cmd.action is Action.HOVER:
            flight.hover(t)
            reasons.append(f"hover: {cmd.reason}")
        else:  # LAND: the live loop lands the vehicle and ends its flight
            flight.land(t)
            landing = True
            reasons.append(f"land: {cmd.reason}")
        u_in_force = sent_input(model, cmd)
        if est is not None and est.takes_commands:  # for the estimate's next prediction
            acc = commanded_acceleration(model, x_in, heading, cmd)
            if acc is not None:
                est.add_acceleration(t, acc)
        uo[i] = u
        us[i] = flight.last_input
    flight.advance_to(n * control_dt_s)
    xs[n] = vehicle.state
    clear[n] = distance(xs[n, :3], far) - radius
    return ClosedLoopRun(
        np.arange(n + 1) * control_dt_s,
        xs,
        uo,
        us,
        tuple(status),
        clear,
        tuple(reasons),
        x_seen,
        heading_seen,
        d_seen,
    )
