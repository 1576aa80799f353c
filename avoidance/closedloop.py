"""A pure closed loop: the filter in the loop with a model as the plant (no I/O, no clock).

The plant is integrated by RK4 with the same kernels as the prediction; it may be a different
model (or the same model with other gains) from the one the filter predicts with. What reaches
the plant each tick is avoidance.policy's command, the one the live loop sends: HOVER and LAND
send the model's hover input here (the pure loop has no driver to brake or land).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from avoidance.errors import AvoidanceError
from avoidance.filter import Decision, FilterConfig
from avoidance.models import VehicleModel
from avoidance.policy import Action, CommandPolicy, Health, PolicyConfig
from avoidance.world import World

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
class Disturbances:
    """What separates a real flight from the model: all off by default.

    pose_noise_m: standard deviation of the position the filter sees (velocity noise is that
    over 0.1 s); pose_latency_ticks: how many control ticks old the state it sees is;
    dropout: probability that a tick brings no new state (the last one is reused);
    command_latency_ticks: ticks between the filter's output and the plant;
    gust_m_s2: standard deviation of a random acceleration pushing the plant each tick.
    """

    pose_noise_m: float = 0.0
    pose_latency_ticks: int = 0
    dropout: float = 0.0
    command_latency_ticks: int = 0
    gust_m_s2: float = 0.0


@dataclass(frozen=True)
class ClosedLoopRun:
    """t (T,) s; x (T, n_x) states; u_operator, u_safe (T, n_u) (u_safe: what was sent);
    status (T,) FilterStatus values as strings; clearance (T,): distance from the centre to
    the nearest triangle minus the vehicle's radius (negative when touching), measured out to
    max(1 m, twice the clearance): a vehicle farther than that from everything reports that
    distance; reasons (T,): the policy's reason for each tick's command (policy.Command)."""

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


def run_closed_loop(
    flt: Filter,
    x0: FloatArray,
    operator: Operator,
    duration_s: float,
    *,
    control_dt_s: float = 0.02,
    plant: VehicleModel | None = None,
    substeps: int = 4,
    filter_on: bool = True,
    disturbances: Disturbances | None = None,
    rng: np.random.Generator | None = None,
    policy: PolicyConfig | None = None,
) -> ClosedLoopRun:
    """Fly for duration_s: each tick the operator's input goes through the filter (unless
    filter_on is False) and the policy's command is held for control_dt_s while the plant
    integrates. With disturbances, the filter sees a late, noisy, sometimes missing state (its
    age goes to the policy), its commands reach the plant late, and gusts push the plant; rng
    (default seed 0) draws them."""
    dist = disturbances or Disturbances()
    flt.reset()
    decide = CommandPolicy(
        flt.model.u_min, flt.model.u_max, flt.model.hover_input(), policy or PolicyConfig()
    )
    gen = rng if rng is not None else np.random.default_rng(0)
    plant_model = plant or flt.model
    x = np.array(x0, dtype=float)
    n = round(duration_s / control_dt_s)
    xs = np.empty((n + 1, len(x)))
    uo = np.empty((n, flt.model.n_u))
    us = np.empty((n, flt.model.n_u))
    status: list[str] = []
    clear = np.empty(n + 1)
    radius = flt.config.radius_m
    # the clearance is measured out to 1 m (or twice the clearance): farther is reported as
    # that, which keeps the search small (61 us at 4 m, 11 us at 1 m in the open lab)
    far = max(1.0, 2.0 * flt.config.clearance_m)
    xs[0] = x
    clear[0] = flt.world.distance(x[:3], far) - radius
    seen = x.copy()
    seen_tick = 0  # the tick whose state `seen` is
    reasons: list[str] = []
    pending = [flt.model.hover_input()] * dist.command_latency_ticks
    for i in range(n):
        t = i * control_dt_s
        if i == 0 or gen.random() >= dist.dropout:
            seen_tick = max(0, i - dist.pose_latency_ticks)
            seen = xs[seen_tick].copy()
            if dist.pose_noise_m > 0:
                seen[0:3] += gen.normal(0.0, dist.pose_noise_m, 3)
                seen[3:6] += gen.normal(0.0, dist.pose_noise_m / 0.1, 3)
        age = (i - seen_tick) * control_dt_s
        u = np.asarray(operator(t, seen), dtype=float)
        decision: Decision | None = None
        error = None
        if filter_on:
            try:
                decision = flt(seen, u)
            except AvoidanceError as exc:
                error = str(exc)
            status.append(decision.status.value if decision is not None else "error")
        else:
            status.append("off")
        cmd = decide(decision, u, Health(age, age, 0.0), t, filter_on=filter_on, error=error)
        u_out = cmd.u if cmd.action is Action.SEND else flt.model.hover_input()
        reasons.append(cmd.reason if cmd.action is Action.SEND else f"hover: {cmd.reason}")
        pending.append(u_out)
        u_cmd = pending.pop(0)
        uo[i] = u
        us[i] = u_out
        x = plant_model.advance(x, u_cmd, control_dt_s, substeps)
        if dist.gust_m_s2 > 0:
            x[3:6] += gen.normal(0.0, dist.gust_m_s2, 3) * control_dt_s
        xs[i + 1] = x
        clear[i + 1] = flt.world.distance(x[:3], far) - radius
    return ClosedLoopRun(
        np.arange(n + 1) * control_dt_s, xs, uo, us, tuple(status), clear, tuple(reasons)
    )
