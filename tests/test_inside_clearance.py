"""From inside the clearance: pushed out gently, never locked out (issue 12, point 1).

A gust, noise or a model that is off can put the vehicle a little inside the clearance. The
filter must then ask for a gentle way back out (section 4.4.2, eq. 4.15) and keep the rest of
the operator's input (the slide along the wall), not answer every input with the same full
reverse: on ArduCopter SITL that was "hover instead of your input" for seconds on end.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from avoidance import FilterConfig, FilterStatus, SafetyFilter, VelocityModel, World
from avoidance.world import room
from groundstation.closedloop import run_closed_loop


def _room_filter(**cfg: float) -> SafetyFilter:
    # the reproduction: a 20 x 20 m room (walls at +-10 m), clearance 2 m
    world = World(room([-10.0, -10.0, 0.0], [10.0, 10.0, 10.0]))
    return SafetyFilter(VelocityModel(), world, FilterConfig(tau_s=1.25, margin_m=1.7, **cfg))


@pytest.mark.parametrize("depth_m", [0.005, 0.1, 0.3, 0.6, 1.0])
@pytest.mark.parametrize(
    "u_op", [(2.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 1.5, 0.0)]
)
def test_from_inside_the_answer_is_a_gentle_push_out(depth_m: float, u_op: tuple) -> None:
    # at rest, depth_m inside the clearance of the wall at y = 10, facing it (yaw pi/2: the
    # heading frame's forward is +y); before: INFEASIBLE with (-2, 1.78, 0.21) from 5 mm in,
    # and the same full reverse for every input from 0.3 m in
    flt = _room_filter()
    x = np.array([0.0, 8.0 + depth_m, 5.0, 0.0, 0.0, 0.0])
    d = flt(x, np.array(u_op), math.pi / 2)
    assert d.status is FilterStatus.CONSTRAINED, d
    forward, left, up = d.u_safe
    # back out, well short of full reverse (-2): at most 1.1 m/s from 0.3 m in with the
    # slide, which shares the acceleration limit
    assert -1.25 <= forward < 0.0
    assert left == pytest.approx(u_op[1], abs=0.65)  # the slide the operator asks is kept
    assert abs(up) < 0.05  # nothing the operator did not ask for
    # the answer's path meets the exit requirement: out by exit_time_s (0.5 s), or from
    # deeper in at exit_speed_m_s (0.5 m/s), or as near as that speed gets by tau
    cfg = flt.config
    t_exit = max(cfg.exit_time_s, (depth_m + 1e-3) / cfg.exit_speed_m_s)
    k = min(len(d.times) - 1, math.ceil(t_exit / cfg.dt_s - 1e-9))
    allowed = max(0.0, depth_m - cfg.exit_speed_m_s * d.times[k])
    assert d.safe_path[k:, 1].max() <= 8.0 + allowed + 1e-3


def test_the_thesis_options_still_ask_for_the_exit_by_tau() -> None:
    # FilterConfig.thesis(): eq. 4.15 as written, out by tau from any depth (no exit speed)
    flt = _room_filter(exit_speed_m_s=math.inf)
    assert flt.config.exit_speed_m_s == math.inf
    d = flt(np.array([0.0, 8.3, 5.0, 0.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.0]), math.pi / 2)
    assert d.status is FilterStatus.CONSTRAINED
    assert d.safe_path[round(flt.config.exit_time_s / flt.config.dt_s) :, 1].max() <= 8.0 + 1e-3
    assert FilterConfig.thesis().exit_speed_m_s == math.inf


def test_leaning_into_a_wall_from_inside_slides_and_is_never_locked_out() -> None:
    # closed loop on the one simulator: 0.3 m inside the +x wall's clearance, the operator
    # holds full forward into the wall and half speed to the left for 4 s
    flt = _room_filter()
    x0 = np.array([8.3, 0.0, 5.0, 0.0, 0.0, 0.0])
    run = run_closed_loop(flt, x0, lambda t, x: np.array([2.0, 1.0, 0.0]), 4.0)
    assert set(run.status) <= {"free", "constrained"}, set(run.status)  # every tick cleared
    assert run.hover_ticks == 0
    assert run.u_safe[:, 0].min() >= -1.0  # never a full reverse
    assert run.x[-1, 0] <= 8.0 + 1e-3  # back out of the clearance
    assert run.x[-1, 1] >= 3.0  # and slid along the wall as asked (1 m/s for 4 s)
    assert run.clearance.min() >= 10.0 - 8.3 - flt.config.radius_m - 0.05  # no deeper


@pytest.mark.parametrize("seed", [3632909664, 3911500109])
def test_a_gust_into_a_ceiling_in_an_acute_corner_is_left(seed: int) -> None:
    """Two of the campaign's flights in wedge-30 (the `corner` operator, gusts the velocity
    loop does not hold against): a gust pushed the vehicle up into the ceiling's clearance at
    the apex, every input there was infeasible, and the brake, hover, let it drift on into the
    ceiling (5 cm deep). A gentle exit is among the brakes tried now."""
    from groundstation.campaign import fly_one

    r = fly_one("wedge-30", "best", seed, vehicle="velocity")
    assert not r.collided and r.min_clearance_m > 0.0, r
