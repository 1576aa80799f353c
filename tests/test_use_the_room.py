"""Issue 12 point 3: the answer is the nearest clear input, found well enough that the
vehicle goes on toward where the operator points and reaches the offset walls, with a
saturating model and a long horizon (on real ArduCopter at 7 m/s and tau 3.5 the vehicle
stopped 8.5 m short of a 30 degree apex)."""

from __future__ import annotations

import math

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
    """Flown on the filter's own model at 20 Hz for 20 s from the back of the wedge."""
    x = np.array([0.0, 0.0, 3.0, 0.0, 0.0, 0.0])
    flt.reset()
    closest = math.inf
    for _ in range(400):
        d = flt(x, FULL, NORTH)
        assert d.status is not FilterStatus.INFEASIBLE
        x = flt.model.advance(x, _world(d.u_safe), 0.05)
        closest = min(closest, REACHABLE_Y - float(x[1]))
        assert flt.world.distance(x[:3], 2.0) > 1.0 - 0.02  # never more than 2 cm into it
    # (8.5 m short on ArduCopter before; the answer is improved only where the halfspaces'
    # one is worse than stopping, so the last metres are crept at the warm start's pace)
    assert closest < 2.0, f"stopped {closest:.2f} m short of the reachable apex"


def _world(u: np.ndarray) -> np.ndarray:
    # the plant flies world-frame setpoints: facing north, (forward, left) is (-left, forward)
    return np.array([-u[1], u[0], u[2]])
