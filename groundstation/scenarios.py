"""`groundstation scenario NAME`: the thesis's scenarios flown closed-loop in simulation.

The plant is the filter's own AR.Drone model (no noise, latency or model error yet: the
simulated vehicle of issue 3 brings those). Each scenario is a start state, a scripted operator
and a world; the report measures what the thesis's figures show.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from avoidance import ArDroneModel, FilterConfig, SafetyFilter, World, lab
from avoidance.closedloop import run_closed_loop

FloatArray = np.ndarray


def _constant(u: list[float]) -> Callable[[float, FloatArray], FloatArray]:
    arr = np.array(u)
    return lambda _t, _x: arr


def _there_and_back(t: float, _x: FloatArray) -> FloatArray:
    # Fig. 4.9: full pitch at the wall ahead, then at the one behind
    return np.array([0.0, 0.0, 0.35 if t < 5.0 else -0.35])


@dataclass(frozen=True)
class Scenario:
    """A thesis scenario: start position (m, world ENU, at rest), operator input over time
    (vertical speed m/s, roll rad, pitch rad), world and duration."""

    name: str
    figure: str
    start: tuple[float, float, float]
    operator: Callable[[float, FloatArray], FloatArray]
    duration_s: float
    bump: bool = True
    protrusion: bool = True

    def world(self) -> World:
        return lab(bump=self.bump, protrusion=self.protrusion)


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("wall", "Fig. 4.9", (-2.0, 0.0, 1.2), _there_and_back, 10.0, False, False),
        Scenario(
            "edge", "Fig. 4.10", (-1.5, -0.5, 1.2), _constant([0.0, -0.2, 0.25]), 6.0, False, False
        ),
        Scenario(
            "speed-bump",
            "Fig. 4.11",
            (-2.5, 0.0, 0.5),
            _constant([-0.3, 0.0, 0.35]),
            7.0,
            True,
            False,
        ),
        Scenario(
            "angled-wall",
            "Fig. 4.12",
            (-2.5, 1.0, 1.2),
            _constant([0.0, -0.15, 0.2]),
            6.0,
            False,
            False,
        ),
        Scenario(
            "protrusion",
            "Fig. 4.13",
            (-2.5, 1.4, 1.2),
            _constant([0.0, -0.1, 0.3]),
            6.0,
            False,
            True,
        ),
        Scenario(
            "tau-wall", "Fig. 4.7", (-2.0, 0.0, 1.2), _constant([0.0, 0.0, 0.35]), 8.0, False, False
        ),
    )
}

FILTERS = ("best", "thesis", "none")


def run_scenario(
    name: str, tau_s: float = 1.25, filter_kind: str = "best", world: World | None = None
) -> dict[str, object]:
    """Fly one scenario and report it (see the README for each key); `world` replaces the
    scenario's own lab (the start must then be in its free space)."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    if filter_kind not in FILTERS:
        raise ValueError(f"unknown filter {filter_kind!r}; known: {', '.join(FILTERS)}")
    sc = SCENARIOS[name]
    config = (
        FilterConfig.thesis(tau_s=tau_s) if filter_kind == "thesis" else FilterConfig(tau_s=tau_s)
    )
    flt = SafetyFilter(ArDroneModel(), world if world is not None else sc.world(), config)
    x0 = np.zeros(12)
    x0[:3] = sc.start
    if flt.world.distance(x0[:3], 10.0) <= config.clearance_m:
        raise ValueError(
            f"scenario {name} starts at {list(sc.start)}, within {config.clearance_m} m of an "
            f"obstacle of world {flt.world.name!r}"
        )
    # load the compiled kernels before the clock starts
    flt(x0, sc.operator(0.0, x0))
    flt.model.advance(x0, flt.model.hover_input(), 0.02)
    t0 = time.perf_counter()
    run = run_closed_loop(flt, x0, sc.operator, sc.duration_s, filter_on=filter_kind != "none")
    wall_s = time.perf_counter() - t0
    rho = config.clearance_m
    # distance from the centre to the offset surface (the virtual wall), negative past it
    gap = run.clearance + config.radius_m - rho
    du = run.u_safe - np.clip(run.u_operator, flt.model.u_min, flt.model.u_max)
    changed = np.any(run.u_safe != run.u_operator, axis=1)
    weight = flt.solver.weight
    near = np.flatnonzero(gap <= 0.05)
    return {
        "scenario": name,
        "figure": sc.figure,
        "world": flt.world.name,
        "filter": filter_kind,
        "tau_s": tau_s,
        "collided": bool(run.collided),
        "min_clearance_m": run.min_clearance_m,
        "overshoot_m": float(max(0.0, -float(np.min(gap)))),
        "override_fraction": float(np.mean(changed)),
        "mean_override": float(np.mean(np.sqrt(np.einsum("ij,jk,ik->i", du, weight, du)))),
        "approach_s": float(run.t[near[0]]) if len(near) else None,
        "duration_s": sc.duration_s,
        "realtime_factor": sc.duration_s / wall_s if wall_s > 0 else math.inf,
        "final_position_m": [float(v) for v in run.x[-1, :3]],
    }


def format_report(r: dict[str, object]) -> str:
    approach = r["approach_s"]
    return (
        f"{r['scenario']} ({r['figure']}), filter {r['filter']}, tau {r['tau_s']} s: "
        f"{'COLLIDED' if r['collided'] else 'no collision'}; "
        f"min clearance {r['min_clearance_m']:.3f} m, overshoot {r['overshoot_m']:.3f} m, "
        f"input changed on {100 * float(r['override_fraction']):.0f} % of ticks "  # type: ignore[arg-type]
        f"(mean override {r['mean_override']:.3f}), "
        f"approach {'never' if approach is None else f'{approach:.2f} s'}, "
        f"{r['duration_s']} s flown at {r['realtime_factor']:.0f}x real time"
    )
