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


def test_from_inside_an_apex_and_a_ceiling_the_exit_backs_out_of_the_apex() -> None:
    """wedge-30's apex just under the ceiling, 11 cm inside the ceiling's clearance and 3 cm
    inside one wall's, 2 cm outside the other's; the operator holds full stick into the apex
    and the far wall (a campaign flight's state, seed 795511578 tick 350). No input met the
    linearized planes, and of the brakes tried hover violated least: the exit along the
    overlapped planes' summed normal ran into the other wall. Hover let a gust drift the
    vehicle onto the apex. The brake must back out of the apex and drop from the ceiling."""
    from groundstation.worlds import load_world

    world = load_world("wedge-30")
    flt = SafetyFilter(VelocityModel(), world, FilterConfig(tau_s=1.0))
    x = np.array([8.479, 0.027, 2.209, -0.001, -0.036, 0.023])
    d = flt(x, np.array([1.12, -2.0, 0.105]))
    start = world.distance(x[:3], 2.0)
    assert start < flt.config.clearance_m  # (inside, as the flight was)
    near = [world.distance(p, 2.0) for p in d.safe_path]
    assert min(near) >= start - 1e-3, (d.u_safe, min(near))  # never nearer anything
    assert near[-1] >= flt.config.clearance_m, (d.u_safe, near[-1])  # out by the horizon
    assert d.u_safe[0] < -0.3 and d.u_safe[2] < -0.1, d.u_safe  # back and down, not hover


def test_an_infeasible_brake_in_an_apex_comes_no_nearer_the_other_wall() -> None:
    """wedge-30's apex under the ceiling, 3 mm inside the clearance, the operator's full stick
    into the far wall (a campaign flight's state, seed 1809974676). No input met the planes,
    and the operator's own input violated the one overlapped plane least, so it won; but its
    path ran into the other wall, which gave no plane, to 4 mm of its surface. The infeasible
    answer's input must be one whose real path comes no nearer anything than the start."""
    from groundstation.worlds import load_world

    world = load_world("wedge-30")
    flt = SafetyFilter(VelocityModel(), world, FilterConfig(tau_s=1.0))
    x = np.array([8.4213, -0.0123, 2.0758, 0.0659, -0.0521, -0.0014])
    d = flt(x, np.array([1.177, 2.0, 0.155]))
    start = world.distance(x[:3], 2.0)
    assert start < flt.config.clearance_m  # (inside, as the flight was)
    near = min(world.distance(p, 2.0) for p in d.safe_path)
    assert near >= start - 3e-3, (d.status, d.u_safe, start, near)
    assert d.u_safe[0] < 0.0, d.u_safe  # backs out of the apex


@pytest.mark.parametrize("seed", [795511578, 2183551868])
def test_hovering_in_an_acute_apex_is_not_the_brake(seed: int) -> None:
    """The two collisions of 1,500 velocity flights in wedge-30 (`--seed 23`, the `corner`
    operator): in the apex under the ceiling every input was infeasible and hover, the brake
    that violated least, let a gust drift the vehicle 2-3 cm onto the walls."""
    from groundstation.campaign import fly_one

    r = fly_one("wedge-30", "best", seed, vehicle="velocity")
    assert not r.collided and r.min_clearance_m > 0.0, r


def _nearest_by_scipy(normals: np.ndarray, need: np.ndarray, base: np.ndarray) -> np.ndarray | None:
    """The same problem by a general solver: linprog says whether any velocity meets the
    planes, SLSQP finds the nearest one (started from a feasible point)."""
    from scipy.optimize import linprog, minimize

    lp = linprog(np.zeros(3), A_ub=-normals, b_ub=-need, bounds=[(None, None)] * 3)
    if lp.status == 2:
        return None
    assert lp.status == 0, lp.message
    res = minimize(
        lambda v: float(np.sum((v - base) ** 2)),
        lp.x,
        jac=lambda v: 2.0 * (v - base),
        constraints=[
            {"type": "ineq", "fun": lambda v: normals @ v - need, "jac": lambda v: normals}
        ],
        method="SLSQP",
        options={"ftol": 1e-12, "maxiter": 500},
    )
    assert res.success, res.message
    return np.asarray(res.x)


@pytest.mark.parametrize("trial", range(200))
def test_the_corner_exit_is_the_nearest_velocity_that_meets_the_planes(trial: int) -> None:
    """_least_velocity (the corner exit's solve, by active sets of at most three planes)
    against scipy on random corners: one to six planes, some to leave at a speed and some
    only not to approach, the base the operator's velocity or none; some sets are slots no
    velocity meets. It must find the same nearest velocity, and none exactly where none is."""
    from avoidance.filter import _least_velocity

    rng = np.random.default_rng(1000 + trial)
    k = int(rng.integers(1, 7))
    normals = rng.normal(size=(k, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    need = np.where(rng.random(k) < 0.6, rng.uniform(0.1, 1.0, k), 0.0)
    base = rng.normal(size=3) * float(rng.choice([0.0, 1.0, 2.0]))
    got = _least_velocity(list(normals), list(need), base)
    want = _nearest_by_scipy(normals, need, base)
    if want is None:
        assert got is None, got
        return
    assert got is not None, want
    assert np.all(normals @ got >= need - 1e-7), normals @ got - need  # meets every plane
    # as near the base as the general solver's answer (to its tolerance), and the same point
    assert np.linalg.norm(got - base) <= np.linalg.norm(want - base) + 1e-5
    assert np.allclose(got, want, atol=1e-4), (got, want)


def test_under_a_boxs_edge_over_the_floor_the_brake_leaves_slower_than_the_corner_exit() -> None:
    """clutter: 11 cm inside the clearance of a box's bottom edge (the edge's normal half
    along the floor, 6 cm of room above the floor's clearance), the operator's stick back,
    right and down, into the box (a campaign flight's state: seed 3329827014, tick 440, with
    the scaled start near rest). No input met the planes. The corner exit leaves the edge at
    exit_speed_m_s only by going north at 0.89 m/s, which ran into a box a metre on, so of the
    brakes tried hover violated least, and a gust drifted the vehicle 1.4 cm onto the edge.
    The brake must leave the edge (north, here at half the gentle exit, and down), no faster
    than the box beyond allows."""
    from groundstation.worlds import load_world

    world = load_world("clutter")
    flt = SafetyFilter(VelocityModel(), world, FilterConfig(tau_s=1.0))
    x = np.array([-0.65650, -0.73793, 0.45875, -0.06069, -0.05240, -0.00567])
    d = flt(x, np.array([-2.0, -1.069, -0.405]))
    start = world.distance(x[:3], 2.0)
    assert start < flt.config.clearance_m  # (inside, as the flight was)
    assert d.u_safe[1] > 0.1, d.u_safe  # north, away from the edge: not hover
    near = [world.distance(p, 2.0) for p in d.safe_path]
    assert min(near) >= start - 2e-3, (d.u_safe, min(near))  # no nearer anything
    assert near[-1] > start + 0.02, (d.u_safe, near[-1])  # and away by the horizon


def test_the_clutter_flight_that_hovered_under_a_boxs_edge_does_not_collide() -> None:
    """The flight of the state above, whole (`campaign --world clutter --vehicle velocity
    --runs 300 --seed 11`): 1.4 cm onto the edge before the slower exits."""
    from groundstation.campaign import fly_one

    r = fly_one("clutter", "best", 3329827014, vehicle="velocity")
    assert not r.collided and r.min_clearance_m > 0.0, r


# near rest just outside the floor's clearance of the lab, sinking at 0.15 m/s, full stick down
# and on: by an edge, in a corner, and a state of a campaign's flight (velocity vehicle, 7 m/s,
# ArduCopter's shaping, `campaign --vehicle velocity --world lab --seed 11 --sweep speed=7
# --shaping arducopter`), where hover's own path sinks into the floor's clearance
_SINKING = [
    ((2.49, 0.0, 0.44, 0.0, 0.0, -0.15), (3.5, 0.0, -1.0)),
    ((2.49, -1.48, 0.44, 0.0, 0.0, -0.15), (3.5, -7.0, -1.0)),
    (
        (2.493692762044049, -1.479850293482612, 0.4372592575937107, 0.0798, -0.0018, -0.1492),
        (3.362213226622576, -7.0, -0.9105602666325827),
    ),
]


@pytest.mark.parametrize(("x", "u"), _SINKING)
def test_near_rest_where_even_hover_sinks_in_the_answer_is_clear_not_a_brake(
    x: tuple, u: tuple
) -> None:
    # before: INFEASIBLE, hover sent tick after tick (the brake): the scaled start's families
    # start from hover and gave up where hover is not clear, and the grid's budget ran out on
    # the inputs toward the walls (2.6 % of that campaign's ticks). Now they start from an
    # input that draws away from what hover's path enters (a slow climb here)
    from avoidance import VelocityParams
    from groundstation.worlds import load_world

    world = load_world("lab")
    model = VelocityModel(VelocityParams(max_speed_xy_m_s=7.0, shaping="arducopter"))
    flt = SafetyFilter(model, world, FilterConfig(tau_s=1.0))
    xs, us = np.array(x), np.array(u)
    rho = flt.config.clearance_m
    assert world.distance(xs[:3], 1.0) > rho  # outside the clearance
    assert not flt._clear(xs, np.zeros(3), 0.0, rho)  # where hover's path is not clear
    d = flt(xs, us)
    assert d.status is FilterStatus.CONSTRAINED, d
    # its path stays out of the clearance (measured here, not by the filter's own check)
    assert min(world.distance(p, 1.0) for p in d.safe_path) >= rho - 1e-3
    # and it is as near the operator's input as the nearest clear input of a fine grid, in
    # the filter's own metric (the bisection's resolution, a 32nd of a family, allowed)
    best = math.inf
    for a in np.linspace(-7.0, 7.0, 29):
        for b in np.linspace(-7.0, 7.0, 29):
            for c in np.linspace(-1.0, 1.0, 17):
                v = np.array([a, b, c])
                dv = flt._wdist(v - us)
                if dv < best and flt._clear(xs, v, 0.0, rho):
                    best = dv
    assert math.isfinite(best)
    assert math.sqrt(flt._wdist(d.u_safe - us)) <= 1.1 * math.sqrt(best)
