"""The thesis scenarios flown closed-loop, the model as the plant (sections 4.7-4.8)."""

from __future__ import annotations

import numpy as np
import pytest

from avoidance import ArDroneModel, ArDroneParams, FilterConfig, LabLayout, SafetyFilter, lab
from avoidance.filter import FilterStatus
from groundstation.closedloop import ClosedLoopRun, run_closed_loop

LAY = LabLayout()
X_WALL = LAY.room_hi[0]  # the far wall, x = 3
Y_WALL = LAY.room_hi[1]  # the side wall with the protrusion, y = 2


def _fly(
    world_kw: dict[str, bool],
    p0: list[float],
    u: list[float],
    seconds: float,
    config: FilterConfig | None = None,
) -> tuple[ClosedLoopRun, SafetyFilter]:
    flt = SafetyFilter(ArDroneModel(), lab(**world_kw), config or FilterConfig())
    x0 = np.zeros(12)
    x0[:3] = p0
    run = run_closed_loop(flt, x0, lambda _t, _x: np.array(u), seconds)
    return run, flt


@pytest.mark.parametrize("velocity_constraints", [False, True])
@pytest.mark.parametrize("tau", [0.75, 1.25, 1.75])
def test_wall_approach_stops_without_overshoot(tau: float, velocity_constraints: bool) -> None:
    # section 4.7: full pitch at the far wall from 5 m away
    run, flt = _fly(
        {"bump": False, "protrusion": False},
        [-2.0, 0.0, 1.2],
        [0.0, 0.0, 0.35],
        8.0,
        FilterConfig(tau_s=tau, velocity_constraints=velocity_constraints),
    )
    virtual_wall = X_WALL - flt.config.clearance_m
    assert not run.collided
    assert run.x[:, 0].max() <= virtual_wall + 0.005  # no overshoot past the offset wall
    assert run.x[-1, 0] > virtual_wall - 0.05  # and it does get there
    assert np.max(np.abs(run.x[-50:, 3])) < 0.05  # at rest against it


def _approach_time(run: ClosedLoopRun, virtual_wall: float) -> float:
    reached = np.flatnonzero(run.x[:, 0] > virtual_wall - 0.05)
    return float(run.t[reached[0]]) if len(reached) else float("inf")


def test_velocity_constraints_only_slow_the_approach() -> None:
    # why they are off by default: the deepest-point position constraint already stops the
    # vehicle without overshoot (test above), and adding the velocity halfspace makes the
    # approach slower at every horizon, with the model as plant and with a plant whose drag
    # and attitude gains are 30 % higher than the filter's model
    plants = [None, ArDroneModel(ArDroneParams(k_drag=0.65, k_p2=260.0, k_d=31.2))]
    for plant in plants:
        for tau in (0.75, 1.25, 1.75):
            times = []
            for vc in (False, True):
                flt = SafetyFilter(
                    ArDroneModel(),
                    lab(bump=False, protrusion=False),
                    FilterConfig(tau_s=tau, velocity_constraints=vc),
                )
                x0 = np.zeros(12)
                x0[:3] = [-2.0, 0.0, 1.2]
                run = run_closed_loop(
                    flt, x0, lambda _t, _x: np.array([0.0, 0.0, 0.35]), 8.0, plant=plant
                )
                assert not run.collided
                times.append(_approach_time(run, X_WALL - flt.config.clearance_m))
            assert times[0] < times[1]


def test_wall_approach_thesis_options_overshoot_at_short_horizon() -> None:
    # the thesis's own options (position constraints only, bounds after the solve) overshoot
    # the offset wall at tau = 0.75 s, which the improved filter does not (test above)
    run, flt = _fly(
        {"bump": False, "protrusion": False},
        [-2.0, 0.0, 1.2],
        [0.0, 0.0, 0.35],
        8.0,
        FilterConfig.thesis(tau_s=0.75),
    )
    assert run.x[:, 0].max() > X_WALL - flt.config.clearance_m + 0.03


def test_strafing_along_an_angled_approach_fig_4_12() -> None:
    # roll toward the side wall and pitch forward: the perpendicular input is taken away as
    # the wall nears, the parallel one is kept, and the vehicle slides along to the corner
    run, flt = _fly({"bump": False, "protrusion": False}, [-2.5, 1.0, 1.2], [0.0, -0.15, 0.2], 6.0)
    rho = flt.config.clearance_m
    assert not run.collided
    assert run.x[:, 1].max() <= Y_WALL - rho + 0.005
    mid = (run.t[:-1] > 0.9) & (run.t[:-1] < 1.5)  # sliding, before the far wall matters
    assert np.all(np.abs(run.u_safe[mid, 1]) < 0.15 * 0.5)  # roll into the wall mostly removed
    np.testing.assert_allclose(run.u_safe[mid, 2], 0.2, atol=0.01)  # pitch along it kept
    assert run.x[-1, 0] > X_WALL - rho - 0.05 and run.x[-1, 1] > Y_WALL - rho - 0.05  # corner


def test_floor_and_speed_bump_fig_4_11() -> None:
    # down into the floor and forward: held off the floor, then deflected up over the bump
    run, flt = _fly({"protrusion": False}, [-2.5, 0.0, 0.5], [-0.3, 0.0, 0.35], 7.0)
    rho = flt.config.clearance_m
    assert not run.collided
    before = run.x[:, 0] < LAY.bump_x_base[0] - rho
    assert run.x[before, 2].min() >= rho - 0.005  # floor kept at the clearance
    assert run.x[before, 2].min() < rho + 0.08  # and flown down to it
    over = (run.x[:, 0] > LAY.bump_x_top[0]) & (run.x[:, 0] < LAY.bump_x_top[1])
    assert over.any()  # it went over the bump rather than stopping at it
    assert run.x[over, 2].min() >= LAY.bump_height + flt.config.radius_m
    assert run.x[-1, 0] > LAY.bump_x_base[1]  # and came down the far side
    assert run.x[-1, 2] < run.x[over, 2].max() - 0.1
    raised = run.u_safe[:, 0] - run.u_operator[:, 0]
    assert raised.max() > 0.3  # the vertical command was overridden upward to climb


def test_protruding_obstacle_fig_4_13() -> None:
    # forward and into the side wall: slides along it, then is steered around the post
    # (the input perpendicular to the wall is reversed) and back to the wall behind it
    run, flt = _fly({"bump": False}, [-2.5, 1.4, 1.2], [0.0, -0.1, 0.3], 6.0)
    rho = flt.config.clearance_m
    assert not run.collided
    x, y = run.x[:, 0], run.x[:, 1]
    beside = (x > LAY.protrusion_lo[0]) & (x < LAY.protrusion_hi[0])
    assert beside.any()  # it got past the post
    assert y[beside].max() <= LAY.protrusion_lo[1] - rho + 0.005
    assert np.any(run.u_safe[:, 1] > 0.0)  # roll reversed: away from the wall, around the post
    assert run.x[-1, 0] > LAY.protrusion_hi[0] + 1.0


def test_edge_fig_4_10_constant_roll_and_pitch_end_at_rest_in_the_corner() -> None:
    run, flt = _fly({"bump": False, "protrusion": False}, [-1.5, -0.5, 1.2], [0.0, -0.2, 0.25], 6.0)
    rho = flt.config.clearance_m
    assert not run.collided
    np.testing.assert_allclose(run.x[-1, :2], [X_WALL - rho, Y_WALL - rho], atol=0.02)
    # frame 6 of Fig. 4.10: with the operator's input unchanged, the algorithm's is about zero
    assert np.max(np.abs(run.u_safe[-25:, 1:])) < 0.01


def test_same_inputs_same_flight() -> None:
    a, _ = _fly({}, [-2.5, 1.4, 1.2], [0.0, -0.1, 0.3], 2.0)
    b, _ = _fly({}, [-2.5, 1.4, 1.2], [0.0, -0.1, 0.3], 2.0)
    np.testing.assert_array_equal(a.x, b.x)


def test_warm_start_or_refinement_bring_a_saturating_model_to_the_wall() -> None:
    from avoidance import VelocityModel

    results = []
    plain = {"warm_start": False, "scaled_start_steps": 0}  # the thesis's linearization alone
    for options in (plain, {**plain, "refine_steps": 4}, {}, {"warm_start": False}):
        flt = SafetyFilter(
            VelocityModel(), lab(bump=False, protrusion=False), FilterConfig(**options)
        )
        x0 = np.zeros(6)
        x0[:3] = [-2.0, 0.0, 1.2]
        run = run_closed_loop(flt, x0, lambda _t, _x: np.array([2.0, 0.0, 0.0]), 8.0)
        assert not run.collided
        results.append(run.min_clearance_m)
    # linearized at the saturated operator input the answer stops far short; the bisection
    # finds the clear input nearest the operator's on the same segment, and the warm start
    # (linearized at the last tick's answer, on the boundary) stops at the margin (0.1 m); so
    # does the scaled start without it, which near rest runs over any horizon
    cold, refined, warm, scaled = results
    assert cold > 0.4 and refined < 0.2 and 0.1 - 1e-3 < warm < 0.15
    assert 0.1 - 1e-3 < scaled < 0.15


def test_warm_start_saves_iterations_along_a_wall() -> None:
    # Fig. 4.9's slide: the last tick's answer is nearly this tick's, so one solve suffices
    its = {}
    for warm in (False, True):
        flt = SafetyFilter(ArDroneModel(), lab(), FilterConfig(warm_start=warm))
        x0 = np.zeros(12)
        x0[:3] = [-2.0, 0.0, 1.2]
        total = 0
        for _ in range(300):
            d = flt(x0, np.array([0.0, 0.0, 0.35]))
            total += d.iterations
            assert d.status is FilterStatus.CONSTRAINED or d.status is FilterStatus.FREE
            x0 = flt.model.advance(x0, d.u_safe, 0.02)
        its[warm] = total
    assert its[True] < 0.7 * its[False]


def test_a_filter_flown_twice_flies_the_same_flight() -> None:
    # run_closed_loop resets the filter: the warm start of the first flight's last answer
    # does not leak into the second flight
    flt = SafetyFilter(ArDroneModel(), lab(), FilterConfig())
    x0 = np.zeros(12)
    x0[:3] = [2.3, 0.0, 1.2]  # 0.7 m from the wall ahead, full pitch at it from the first tick
    runs = [run_closed_loop(flt, x0, lambda _t, _x: np.array([0.0, 0.0, 0.35]), 1.0)]
    runs.append(run_closed_loop(flt, x0, lambda _t, _x: np.array([0.0, 0.0, 0.35]), 1.0))
    assert runs[0].status[0] == "constrained" and runs[0].status[-1] == "constrained"
    np.testing.assert_array_equal(runs[0].u_safe, runs[1].u_safe)
