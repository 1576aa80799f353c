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
from typing import Protocol

import numpy as np

from avoidance.filter import Decision, FilterConfig
from avoidance.models import VehicleModel
from avoidance.policy import Action, CommandPolicy, Health, PolicyConfig
from avoidance.world import World
from drivers.sim import SimConfig, SimFlight, SimVehicle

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
    (policy.Command)."""

    t: FloatArray
    x: FloatArray
    u_operator: FloatArray
    u_safe: FloatArray
    status: tuple[str, ...]
    clearance: FloatArray
    reasons: tuple[str, ...] = ()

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

    @property
    def min_clearance_m(self) -> float:
        return float(np.min(self.clearance))

    @property
    def collided(self) -> bool:
        return self.min_clearance_m < 0.0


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
) -> ClosedLoopRun:
    """Fly for duration_s from x0 (in the air): each tick the operator's input, from the
    newest pose sample, goes through the filter (unless filter_on is False) and the policy's
    command goes to the simulated vehicle. sim: the simulator's imperfections (default none,
    and no floor: the world's own surfaces are what the vehicle can hit); rng (default seed
    0) draws them. The pose's age (delay and dropouts) goes to the policy."""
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
        tick = decide.tick(flt if filter_on else None, seen.x, u, seen.yaw_rad, Health(age, age), t)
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
        uo[i] = u
        us[i] = flight.last_input
    flight.advance_to(n * control_dt_s)
    xs[n] = vehicle.state
    clear[n] = distance(xs[n, :3], far) - radius
    return ClosedLoopRun(
        np.arange(n + 1) * control_dt_s, xs, uo, us, tuple(status), clear, tuple(reasons)
    )
