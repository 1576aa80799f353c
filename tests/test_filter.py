"""The filter's promises: unchanged when clear, clear when possible, safe on bad input."""

from __future__ import annotations

import numpy as np
import pytest

from avoidance import (
    ArDroneModel,
    FilterConfig,
    FilterStatus,
    InvalidInputError,
    SafetyFilter,
    VelocityModel,
    World,
    box,
    lab,
    linear_ardrone_model,
    make_model,
    room,
)
from avoidance.filter import TOUCH_TOLERANCE_M


def _hover_at(model_name: str, p: list[float], v: list[float] | None = None) -> np.ndarray:
    n = 12 if model_name.startswith("ardrone") else 6
    x = np.zeros(n)
    x[:3] = p
    if v is not None:
        x[3:6] = v
    return x


def _clear(flt: SafetyFilter, path: np.ndarray) -> bool:
    rho = flt.config.clearance_m
    return flt.world.first_contact(path, rho - TOUCH_TOLERANCE_M) is None


@pytest.mark.parametrize("model_name", ["ardrone", "ardrone-linear", "velocity"])
def test_promise_in_the_lab(model_name: str) -> None:
    """Random states and inputs: the input is unchanged when the operator's path is clear, and
    the safe path is clear whenever any of 150 random bounded inputs gives a clear path."""
    model = make_model(model_name)
    world = lab()
    flt = SafetyFilter(model, world)
    rho = flt.config.clearance_m
    rng = np.random.default_rng(2024)
    checked = 0
    for _ in range(150):
        x = np.zeros(model.n_x)
        while True:
            x[0:3] = rng.uniform([-2.9, -1.9, 0.05], [2.9, 1.9, 2.45])
            if world.distance(x[:3]) > rho:
                break
        x[3:6] = rng.uniform(-1.5, 1.5, 3) * [1, 1, 0.4]
        if model.n_x == 12:
            x[6:8] = rng.uniform(-0.15, 0.15, 2)
        u = rng.uniform(model.u_min, model.u_max)
        psi = float(rng.uniform(-np.pi, np.pi))
        d = flt(x, u, psi)
        assert np.all(d.u_safe >= model.u_min) and np.all(d.u_safe <= model.u_max)
        if _clear(flt, d.nominal_path):
            assert d.status is FilterStatus.FREE
            assert np.array_equal(d.u_safe, u) and not d.changed
            continue
        assert d.changed
        trials = rng.uniform(model.u_min, model.u_max, size=(150, model.n_u))
        if any(_clear(flt, flt.predict(x, g, psi).positions) for g in trials):
            checked += 1
            assert _clear(flt, d.safe_path), (x.tolist(), u.tolist(), psi, d.status)
            assert d.status is FilterStatus.CONSTRAINED
    assert checked > 30  # the property was exercised, not vacuous


def test_free_flight_is_untouched() -> None:
    flt = SafetyFilter(ArDroneModel(), lab())
    u = np.array([0.1, -0.05, 0.05])
    d = flt(_hover_at("ardrone", [-2.0, 0.0, 1.2]), u)
    assert d.status is FilterStatus.FREE and d.iterations == 0
    assert d.u_safe is not u and np.array_equal(d.u_safe, u)
    assert d.constraints == ()
    np.testing.assert_array_equal(d.nominal_path, d.safe_path)


def test_corner_of_fig_3_2_needs_two_constraints() -> None:
    # flying diagonally into the corner of two walls: the first constraint alone still
    # collides with the other wall; the second solves it
    world = World(room([-3, -3, -1], [1.0, 1.0, 5]))
    flt = SafetyFilter(VelocityModel(), world, FilterConfig(velocity_constraints=False))
    x = _hover_at("velocity", [0.0, 0.0, 2.0])
    d = flt(x, np.array([1.0, 0.8, 0.0]))
    assert d.status is FilterStatus.CONSTRAINED
    normals = {tuple(np.round(c.normal, 6)) for c in d.constraints}
    assert normals == {(-1.0, 0.0, 0.0), (0.0, -1.0, 0.0)}
    assert d.iterations == 2
    assert _clear(flt, d.safe_path)
    # the safe input is still the nearest one: it meets both constraints with equality
    for c in d.constraints:
        assert float(c.a @ d.delta_u) == pytest.approx(c.b, abs=1e-9)


def test_unlatches_when_the_operator_turns_away() -> None:
    flt = SafetyFilter(ArDroneModel(), lab(bump=False, protrusion=False))
    x = _hover_at("ardrone", [2.0, 0.0, 1.2], [1.0, 0.0, 0.0])
    assert flt(x, np.array([0.0, 0.0, 0.3])).changed  # toward the wall at x = 3
    away = flt(x, np.array([0.0, 0.0, -0.3]))
    assert away.status is FilterStatus.FREE and not away.changed


def test_inside_the_margin_is_pushed_out_not_ignored() -> None:
    # eq. 4.15: at rest 0.35 m from a wall (inside the 0.4 m clearance), even a hover input is
    # replaced by one that moves the vehicle back out
    flt = SafetyFilter(ArDroneModel(), lab(bump=False, protrusion=False))
    x = _hover_at("ardrone", [2.65, 0.0, 1.2])
    d = flt(x, np.zeros(3))
    assert d.status is FilterStatus.CONSTRAINED
    assert d.constraints[0].contact_time_s == 0.0
    np.testing.assert_allclose(d.constraints[0].normal, [-1.0, 0.0, 0.0], atol=1e-12)
    assert d.safe_path[-1, 0] <= 3.0 - flt.config.clearance_m + 1e-6
    assert d.u_safe[2] < 0  # pitched back, away from the wall


def test_a_vehicle_past_a_wall_is_pulled_back_to_the_free_side() -> None:
    # the centre is 0.1 m beyond the room's +x wall: the wall's own normal says where free
    # space is, so the vehicle is pulled back in rather than pushed further out
    flt = SafetyFilter(ArDroneModel(), lab(bump=False, protrusion=False))
    x = _hover_at("ardrone", [3.1, 0.0, 1.2])
    d = flt(x, np.zeros(3))
    np.testing.assert_allclose(d.constraints[0].normal, [-1.0, 0.0, 0.0], atol=1e-12)
    assert d.u_safe[2] < 0


def test_box_far_face_does_not_pull_through_the_box() -> None:
    # 0.1 m in front of a thin (0.05 m) box: the far face is within the clearance but hidden
    # behind the near face, so only the near face pushes
    world = World(box([1.0, -1.0, 0.0], [1.05, 1.0, 2.0]))
    flt = SafetyFilter(ArDroneModel(), world)
    x = _hover_at("ardrone", [0.9, 0.0, 1.0])
    d = flt(x, np.zeros(3))
    assert all(c.normal[0] < 0 for c in d.constraints)
    assert d.u_safe[2] < 0


def test_heading_is_respected() -> None:
    # yawed 90 degrees left, pitching forward flies toward +y: the +y wall must stop it
    world = lab(bump=False, protrusion=False)
    flt = SafetyFilter(ArDroneModel(), world)
    x = _hover_at("ardrone", [0.0, 1.0, 1.2], [0.0, 1.0, 0.0])
    d0 = flt(x, np.array([0.0, 0.0, 0.3]), heading_rad=0.0)
    d90 = flt(x, np.array([0.0, 0.0, 0.3]), heading_rad=np.pi / 2)
    assert d90.status is FilterStatus.CONSTRAINED
    assert d90.nominal_path[-1, 1] > 2.0  # without the filter it would be through the wall
    assert d90.safe_path[-1, 1] <= 2.0 - flt.config.clearance_m + 1e-3
    assert d90.u_safe[2] < d0.u_safe[2]  # less forward pitch at 90 degrees


def test_bounds_hold_where_the_thesis_solve_would_saturate() -> None:
    # fast at a wall: the unconstrained solution of eq. 3.11 asks for more tilt than allowed
    world = lab(bump=False, protrusion=False)
    m = ArDroneModel()
    x = _hover_at("ardrone", [1.8, 0.0, 1.2], [2.5, 0.0, 0.0])
    best = SafetyFilter(m, world)(x, np.array([0.0, 0.0, 0.35]))
    thesis = SafetyFilter(
        m, world, FilterConfig(bounds_in_solve=False, velocity_constraints=False, fallback_grid=0)
    )
    raw = thesis(x, np.array([0.0, 0.0, 0.35]))
    assert np.all(best.u_safe >= m.u_min - 1e-12) and np.all(best.u_safe <= m.u_max + 1e-12)
    assert np.all(raw.u_safe >= m.u_min - 1e-12) and np.all(raw.u_safe <= m.u_max + 1e-12)
    assert best.u_safe[2] == pytest.approx(m.u_min[2])  # full braking, exactly at the limit


def test_linear_model_filter_matches_eq_4_10_on_one_wall() -> None:
    # a single wall and the linear model: the constraint holds with equality at tau
    lm = linear_ardrone_model()
    world = World(room([-10, -10, -10], [2.0, 10, 10]))
    flt = SafetyFilter(lm, world, FilterConfig(velocity_constraints=False, deepest_point=False))
    x = _hover_at("ardrone", [0.0, 0.0, 0.0], [1.0, 0.0, 0.0])
    d = flt(x, np.array([0.0, 0.0, 0.2]))
    assert d.status is FilterStatus.CONSTRAINED and d.iterations == 1
    c = d.constraints[0]
    assert d.safe_path[-1] @ c.normal == pytest.approx(c.offset_m, abs=1e-9)


def test_bad_input_is_a_clear_error() -> None:
    flt = SafetyFilter(ArDroneModel(), lab())
    x = _hover_at("ardrone", [0.0, 0.0, 1.0])
    with pytest.raises(InvalidInputError, match="state is not finite"):
        flt(np.r_[np.nan, x[1:]], np.zeros(3))
    with pytest.raises(InvalidInputError, match="input is not finite"):
        flt(x, np.array([0.0, np.inf, 0.0]))
    with pytest.raises(InvalidInputError, match="shape"):
        flt(x[:6], np.zeros(3))
    with pytest.raises(InvalidInputError, match="heading"):
        flt(x, np.zeros(3), heading_rad=float("nan"))
    for bad in (
        {"tau_s": 0.0},
        {"tau_s": -1.0},
        {"radius_m": float("nan")},
        {"dt_s": 2.0},
        {"max_iterations": 0},
        {"collision": "bogus"},
        {"fallback_budget_steps": 0},
        {"fallback_budget_steps": 1.5},
    ):
        with pytest.raises(InvalidInputError, match="filter config"):
            FilterConfig(**bad)  # type: ignore[arg-type]


def test_out_of_range_input_is_clipped_and_flagged() -> None:
    flt = SafetyFilter(ArDroneModel(), lab())
    d = flt(_hover_at("ardrone", [-2.0, 0.0, 1.2]), np.array([0.0, 0.0, 5.0]))
    assert d.clipped and d.changed
    assert d.u_safe[2] <= flt.model.u_max[2]


def test_empty_world_and_degenerate_triangles() -> None:
    empty = SafetyFilter(ArDroneModel(), World(np.zeros((0, 3, 3))))
    d = empty(_hover_at("ardrone", [0.0, 0.0, 1.0], [3.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.3]))
    assert d.status is FilterStatus.FREE
    # a world of one zero-area triangle (a rod across the path) still stops the vehicle
    rod = np.array([[[2.0, -3.0, 1.0], [2.0, 3.0, 1.0], [2.0, 0.0, 1.0]]])
    flt = SafetyFilter(VelocityModel(), World(rod))
    d = flt(_hover_at("velocity", [0.0, 0.0, 1.0], [1.5, 0.0, 0.0]), np.array([2.0, 0.0, 0.0]))
    assert d.status is FilterStatus.CONSTRAINED
    assert _clear(flt, d.safe_path)
    assert np.all(np.isfinite(d.u_safe))


def test_unavoidable_collision_returns_the_least_violation() -> None:
    # 2.5 m/s at 0.1 m from the clearance plane: nothing can stop it in time
    world = lab(bump=False, protrusion=False)
    flt = SafetyFilter(VelocityModel(), world)
    x = _hover_at("velocity", [2.5, 0.0, 1.2], [2.5, 0.0, 0.0])
    d = flt(x, np.array([2.0, 0.0, 0.0]))
    assert d.status is FilterStatus.INFEASIBLE
    assert d.max_violation_m > 0
    assert np.all(np.isfinite(d.u_safe))
    # with violation_tolerance_m = 0, the exact least violation: brake as hard as allowed (to
    # 1e-4 m/s: one halfspace's gradient all but vanishes, and the least violation is certified
    # to 1e-10 of a violation scaled by its inverse)
    exact = SafetyFilter(VelocityModel(), world, FilterConfig(violation_tolerance_m=0.0))
    e = exact(x, np.array([2.0, 0.0, 0.0]))
    assert e.status is FilterStatus.INFEASIBLE
    assert e.u_safe[0] == pytest.approx(flt.model.u_min[0], abs=1e-4)
    # by default, the nearest input within 5 mm of that violation: still a hard brake (the
    # acceleration saturates either way), not the last corner of the bounds
    tol = flt.config.violation_tolerance_m
    assert e.max_violation_m < d.max_violation_m <= e.max_violation_m + tol + 1e-9
    assert d.u_safe[0] < -0.5


def test_inside_one_margin_the_path_is_still_checked_against_the_rest() -> None:
    # found by the campaign: 0.39 m from the side wall (inside the clearance, leaving it) and
    # flying at 2.4 m/s at the back wall; the satisfied exit constraint must not end the call
    flt = SafetyFilter(ArDroneModel(), lab(bump=False, protrusion=False))
    x = _hover_at("ardrone", [-1.29, -1.61, 1.64], [-2.4, 0.05, 0.19])
    d = flt(x, np.array([-0.7, -0.22, -0.27]))
    assert d.status is FilterStatus.CONSTRAINED
    assert any(c.normal[0] > 0.99 for c in d.constraints)  # the back wall was seen
    assert d.safe_path[:, 0].min() >= -3.0 + flt.config.clearance_m - 1e-3
    # and the side wall the vehicle overlaps is left by exit_time_s and not re-entered
    k_exit = round(flt.config.exit_time_s / flt.config.dt_s)
    assert d.safe_path[k_exit:, 1].min() >= -2.0 + flt.config.clearance_m - 1e-3


def test_refinement_never_moves_toward_an_obstacle_it_is_already_inside() -> None:
    # regression: the bisection's clear-path check sees a path only when it enters the
    # clearance, so from inside it took an input straight down as clear (a campaign collision)
    world = World(np.array([[[-9.0, -9.0, 0.0], [9.0, -9.0, 0.0], [0.0, 9.0, 0.0]]]))
    for warm in (False, True):
        flt = SafetyFilter(VelocityModel(), world, FilterConfig(refine_steps=4, warm_start=warm))
        x = np.array([0.0, 0.0, 0.39, 0.0, 0.0, -0.05])  # 1 cm inside the 0.4 m clearance
        d = flt(x, np.array([0.0, 0.0, -1.0]))
        assert d.u_safe[2] >= 0.0, d
