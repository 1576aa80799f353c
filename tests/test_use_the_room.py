"""Issue 12 point 3: the answer is the nearest clear input, found well enough that the
vehicle goes on toward where the operator points and reaches the offset walls, with a
saturating model and a long horizon (on real ArduCopter at 7 m/s and tau 3.5 the vehicle
stopped 8.5 m short of a 30 degree apex)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from avoidance import FilterConfig, FilterStatus, SafetyFilter, VelocityModel, VelocityParams
from groundstation.worlds import load_world

NORTH = math.pi / 2  # heading: forward is +y, toward the apex
FULL = np.array([7.0, 0.0, 0.0])
REACHABLE_Y = 30.0 - 1.0 / math.sin(math.radians(15.0))  # clearance 1 m


@pytest.fixture(scope="module")
def flt() -> SafetyFilter:
    model = VelocityModel(VelocityParams(max_speed_xy_m_s=7.0))
    return SafetyFilter(model, load_world("apex-30"), FilterConfig(tau_s=3.5, margin_m=0.7))


def _nearest_clear_on_a_grid(flt: SafetyFilter, x: np.ndarray) -> np.ndarray:
    best, best_d = None, math.inf
    for a in np.linspace(-7, 7, 57):
        for b in np.linspace(-7, 7, 57):
            u = np.array([a, b, 0.0])
            if np.hypot(a - 7.0, b) < best_d and flt._clear(x, u, NORTH, 1.0):
                best, best_d = u, float(np.hypot(a - 7.0, b))
    assert best is not None
    return best


@pytest.mark.parametrize("p", [(0.0, 17.78), (0.0, 22.0), (-2.0, 17.78), (1.5, 20.0)])
def test_the_answer_is_as_near_as_the_nearest_clear_input_on_a_grid(
    flt: SafetyFilter, p: tuple[float, float]
) -> None:
    x = np.array([p[0], p[1], 3.0, 0.0, 0.0, 0.0])
    flt.reset()
    d = flt(x, FULL, NORTH)
    assert d.status is FilterStatus.CONSTRAINED
    assert flt._clear(x, d.u_safe, NORTH, 1.0)
    grid = _nearest_clear_on_a_grid(flt, x)
    # as near the operator's input as the grid's best (its spacing is 0.25 m/s), and forward
    assert np.hypot(*(d.u_safe - FULL)[:2]) <= np.hypot(*(grid - FULL)[:2]) + 0.25
    assert d.u_safe[0] > 0.5 * grid[0] > 0.0


def test_from_just_inside_the_clearance_by_an_inclined_wall_it_goes_on(flt: SafetyFilter) -> None:
    # 4 cm inside the clearance of the apex's west wall: out, and on toward the apex
    x = np.array([-2.279, 17.78, 3.0, 0.0, 0.0, 0.0])
    flt.reset()
    d = flt(x, FULL, NORTH)
    assert d.status is FilterStatus.CONSTRAINED
    assert d.u_safe[0] > 1.0  # forward, not the reverse it was (-3.5 m/s)
    assert d.u_safe[1] < 0.0  # and away from the west wall (left is west)


def test_full_stick_into_the_apex_reaches_it(flt: SafetyFilter) -> None:
    """Flown on the filter's own model at 20 Hz for 30 s from the back of the wedge."""
    x = np.array([0.0, 0.0, 3.0, 0.0, 0.0, 0.0])
    flt.reset()
    closest = math.inf
    for _ in range(600):
        d = flt(x, FULL, NORTH)
        assert d.status is not FilterStatus.INFEASIBLE
        x = flt.model.advance(x, _world(d.u_safe), 0.05)
        closest = min(closest, REACHABLE_Y - float(x[1]))
        assert flt.world.distance(x[:3], 2.0) > 1.0 - 0.02  # never more than 2 cm into it
    # (8.5 m short on ArduCopter before; the answer is improved only where the halfspaces'
    # one is worse than stopping, so the last metres are crept at the pace the horizon
    # allows: 0.97 m short after 30 s while the scaled start's grid was 0.22 m/s apart near
    # hover, where 0.22 m/s over 3.5 s already reached the wall; 0.17 m with its first
    # interval searched on a grid of its own, 2 cm more clearance kept there)
    assert closest < 0.25, f"stopped {closest:.2f} m short of the reachable apex"


def _world(u: np.ndarray) -> np.ndarray:
    # the plant flies world-frame setpoints: facing north, (forward, left) is (-left, forward)
    return np.array([-u[1], u[0], u[2]])


# a 90 degree corner (square-20: walls at +-10 m, clearance 2 m) with a diagonal full stick
# at 7 m/s over the default horizon, the ArduCopter trial's row
DIAGONAL = np.array([7.0 / math.sqrt(2.0), -7.0 / math.sqrt(2.0), 0.0])  # forward and right


@pytest.fixture(scope="module")
def corner() -> SafetyFilter:
    model = VelocityModel(VelocityParams(max_speed_xy_m_s=7.0))
    return SafetyFilter(model, load_world("square-20"), FilterConfig(tau_s=1.25, margin_m=1.7))


def test_at_rest_before_a_corner_the_answer_slides_toward_it(corner: SafetyFilter) -> None:
    # at rest 0.16 m from the east clearance and 0.5 m from the north one, the stick
    # toward the corner (north-east). The second wall's halfspace, linearized at an input the
    # acceleration limit saturates, had no gradient left: the answer was a full reverse brake
    # (-4.1 m/s forward, 7 m/s left), or hover with the last answer warm, where going on north
    # is clear (ArduCopter SITL held 0.9 m from the corner, tick after tick)
    x = np.array([7.844, 7.5, 3.0, 0.0, 0.0, 0.0])
    corner.reset()
    d = corner(x, DIAGONAL, NORTH)
    assert d.status is FilterStatus.CONSTRAINED
    assert corner._clear(x, d.u_safe, NORTH, 2.0)
    north, east = _world(d.u_safe)[1], _world(d.u_safe)[0]
    assert north > 0.3, d.u_safe  # on toward the corner
    assert abs(east) < 0.2, d.u_safe  # not away from it, nor through the east wall


def test_a_diagonal_full_stick_into_a_corner_reaches_it(corner: SafetyFilter) -> None:
    """Flown on the filter's own model at 20 Hz for 30 s from the room's centre."""
    x = np.array([0.0, 0.0, 3.0, 0.0, 0.0, 0.0])
    corner.reset()
    for _ in range(600):
        d = corner(x, DIAGONAL, NORTH)
        x = corner.model.advance(x, _world(d.u_safe), 0.05)
        assert corner.world.distance(x[:3], 3.0) > 2.0 - 0.02  # never 2 cm into the clearance
    # the corner of the clearance is (8, 8): it stopped 1.05 m from it before the scaled
    # start, 0.18 m with it (the last clear input of 5 halvings of each family: 0.22 m/s
    # apart at 7 m/s; 8 halvings everywhere came to 2 cm, but then the next tick's answer was
    # a brake more often in the campaigns), 3.4 cm with the first interval's own 5 halvings
    # where no point of the grid above hover is clear (2 cm from each wall's clearance: the
    # first interval keeps 2 cm more)
    assert math.hypot(x[0] - 8.0, x[1] - 8.0) < 0.05, x


# the ArduCopter trial's own model at the defaults: full stick 2 m/s, tau 1.25 s, clearance 1 m
@pytest.fixture(scope="module")
def apex_2() -> SafetyFilter:
    from groundstation.vehicles import filter_model

    model = filter_model("mavlink:tcp:127.0.0.1:5760?speed=2")
    return SafetyFilter(model, load_world("apex-30"), FilterConfig(tau_s=1.25, margin_m=0.7))


def test_at_rest_on_one_wall_of_the_apex_the_answer_slides_on_toward_it(
    apex_2: SafetyFilter,
) -> None:
    """At rest on the east wall's clearance, 0.25 m from the west one's, with full forward
    stick: the nearest clear input slides along the east wall toward the apex (about 0.4 m/s
    is clear). The halfspaces, linearized where the acceleration limit saturates, answered
    (-0.86, 0.05): backward, farther from the stick than stopping."""
    x = np.array([0.13, 25.648, 3.0, 0.0, 0.0, 0.0])
    apex_2.reset()
    d = apex_2(x, np.array([2.0, 0.0, 0.0]), NORTH)
    assert d.status is FilterStatus.CONSTRAINED
    assert apex_2._clear(x, d.u_safe, NORTH, 1.0)
    assert d.u_safe[0] > 0.2, d.u_safe  # forward, toward the apex
    assert d.u_safe[1] > 0.0, d.u_safe  # and left, along the east wall


def test_at_the_default_speed_full_stick_into_the_apex_reaches_it(apex_2: SafetyFilter) -> None:
    """Flown on the model for 30 s from the back of the wedge: it ends within 0.2 m of the
    reachable apex (it stopped 0.49 m short, as ArduCopter did, before the scaled start ran
    near rest at every horizon; 0.07 m now: the grid's points, 0.06 m/s apart, fly 8 cm over
    the horizon, and its first interval is not searched apart) and never more than 2 cm into
    the clearance."""
    x = np.array([0.0, 0.0, 3.0, 0.0, 0.0, 0.0])
    apex_2.reset()
    reachable = 30.0 - 1.0 / math.sin(math.radians(15.0))
    for _ in range(600):
        d = apex_2(x, np.array([2.0, 0.0, 0.0]), NORTH)
        x = apex_2.model.advance(x, _world(d.u_safe), 0.05)
        assert apex_2.world.distance(x[:3], 2.0) > 1.0 - 0.02
    assert reachable - x[1] < 0.2, f"stopped {reachable - x[1]:.2f} m short of the reachable apex"


def test_at_7_m_s_full_stick_into_the_apex_reaches_it() -> None:
    """The ArduCopter trial's row at 7 m/s (tau 1.25 s, clearance 1 m), flown on its model for
    30 s: within 0.12 m of the reachable apex (0.085 m: the first interval keeps 2 cm more
    clearance, 8 cm along the apex's axis), never more than 2 cm into the clearance. With the
    scaled start's grid alone (0.22 m/s apart near hover) it stopped 0.26 m short: every
    grid point above hover ran into the apex within the horizon."""
    from groundstation.vehicles import filter_model

    model = filter_model("mavlink:tcp:127.0.0.1:5760?speed=7")
    apex = SafetyFilter(model, load_world("apex-30"), FilterConfig(tau_s=1.25, margin_m=0.7))
    x = np.array([0.0, 0.0, 3.0, 0.0, 0.0, 0.0])
    for _ in range(600):
        d = apex(x, FULL, NORTH)
        x = model.advance(x, _world(d.u_safe), 0.05)
        assert apex.world.distance(x[:3], 2.0) > 1.0 - 0.02
    assert REACHABLE_Y - x[1] < 0.12, f"stopped {REACHABLE_Y - x[1]:.3f} m short of the apex"


def test_the_velocity_vehicles_search_has_the_budget_to_find_a_clear_input_not_a_reverse() -> None:
    """A state of the velocity vehicle's lab campaign at 7 m/s (ArduCopter's shaping): 1.8 m/s
    along -x and climbing at 0.5 m/s, 0.83 m under the lab's ceiling, with the stick at full
    climb and nearly full toward -x. The halfspaces leave nothing and
    the grid's nearest clear input is its 35th: with 500 RK4 steps the search gave up before
    it, and the brake sent instead was a full sideways reverse (6.5, -7 m/s) where hover's
    path was clear. The model's own budget reaches it."""
    from groundstation.campaign import make_filter, make_vehicle

    model, _ = make_vehicle("velocity", None, speed_m_s=7.0, shaping="arducopter")
    world = load_world("lab")
    x = np.array([1.3628, 0.7625, 1.6743, -1.7877, -0.2072, 0.5047])
    u = np.array([-6.56, -0.82, 1.0])
    flt = make_filter("best", model, world)
    assert flt.config.fallback_budget_steps is None and flt.search_budget_steps == 1500
    d = flt(x, u, 0.0)
    assert d.status is FilterStatus.CONSTRAINED and d.searched, d.status
    # its path clear of every triangle, measured point by point
    rho = flt.config.clearance_m
    assert min(world.distance(p, 2.0) for p in d.safe_path) > rho
    # and the grid's nearest clear input, each nearer candidate checked on its own path
    grid = flt._candidates()
    w = flt.solver.weight
    order = np.argsort(np.einsum("ij,jk,ik->i", grid - u, w, grid - u), kind="stable")
    first = next(g for g in order if flt._clear(x, grid[g], 0.0, rho))
    np.testing.assert_array_equal(d.u_safe, grid[first])
    # with the old budget: no answer but the brake, far from hover
    short = SafetyFilter(model, world, replace(flt.config, fallback_budget_steps=500))
    assert short.search_budget_steps == 500
    brake = short(x, u, 0.0)
    assert brake.status is FilterStatus.INFEASIBLE
    assert np.abs(brake.u_safe[:2]).max() > 5.0
    # the AR.Drone keeps the budget it had
    from avoidance import ArDroneModel

    assert SafetyFilter(ArDroneModel(), world).search_budget_steps == 500
