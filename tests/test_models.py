"""Vehicle models: equilibria, the attitude loop, the exact linearization (eq. 4.7-4.10)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad_vec, solve_ivp
from scipy.linalg import expm

from avoidance import (
    ArDroneModel,
    ArDroneParams,
    FilterConfig,
    SafetyFilter,
    VelocityModel,
    World,
    linear_ardrone_model,
    make_model,
)
from avoidance.errors import InvalidInputError
from avoidance.models import VehicleModel


def test_ardrone_hover_is_an_equilibrium() -> None:
    m = ArDroneModel()
    x = np.zeros(12)
    x[2] = 1.0
    np.testing.assert_allclose(m.f(x, np.zeros(3)), 0.0, atol=1e-12)


def test_printed_eq_4_2_would_fall_ours_holds_height() -> None:
    # with u1 = vz the printed eq. 4.2 gives no thrust; ours keeps the vertical speed at u1
    m = ArDroneModel()
    x = np.zeros(12)
    x[5] = 0.3
    assert m.f(x, np.array([0.3, 0.0, 0.0]))[5] == pytest.approx(-0.5 * 0.3)  # drag only


def _settling_time(t: np.ndarray, y: np.ndarray, target: float) -> float:
    outside = np.flatnonzero(np.abs(y - target) > 0.02 * abs(target))
    return float(t[outside[-1] + 1]) if len(outside) else 0.0


def test_attitude_loop_settles_in_a_few_tenths_of_a_second() -> None:
    m = ArDroneModel()
    u = np.array([0.0, 0.0, 0.2])
    sol = solve_ivp(
        lambda _t, x: m.f(x, u), (0, 1.5), np.zeros(12), max_step=0.002, rtol=1e-9, atol=1e-12
    )
    pitch = sol.y[7]
    ts = _settling_time(sol.t, pitch, 0.2)
    assert 0.15 < ts < 0.45
    assert pitch.max() < 0.2 * 1.05  # little overshoot
    assert sol.y[3, -1] > 0.5  # positive pitch accelerates forward (+x)


def test_positive_roll_moves_right() -> None:
    m = ArDroneModel()
    x = np.zeros(12)
    x[6] = 0.1
    assert m.f(x, np.array([0.0, 0.1, 0.0]))[4] < 0  # toward -y, the body's right


def test_linear_matrices_are_the_jacobian_at_hover() -> None:
    m = ArDroneModel()
    a, b = m.linear_matrices()
    x0 = np.zeros(12)
    u0 = np.zeros(3)
    h = 1e-6
    ja = np.column_stack(
        [(m.f(x0 + h * e, u0) - m.f(x0 - h * e, u0)) / (2 * h) for e in np.eye(12)]
    )
    jb = np.column_stack([(m.f(x0, u0 + h * e) - m.f(x0, u0 - h * e)) / (2 * h) for e in np.eye(3)])
    np.testing.assert_allclose(ja, a, atol=1e-6)
    np.testing.assert_allclose(jb, b, atol=1e-6)


def test_transition_matrices_are_exact() -> None:
    lm = linear_ardrone_model()
    t = 0.9
    f, g = lm.transition(t)
    np.testing.assert_allclose(f, expm(lm.a * t), atol=1e-12)
    integral, _ = quad_vec(lambda s: expm(lm.a * (t - s)), 0.0, t, epsabs=1e-12)
    np.testing.assert_allclose(g, integral @ lm.b, atol=1e-9)


def test_linear_prediction_equals_integration() -> None:
    lm = linear_ardrone_model()
    rng = np.random.default_rng(3)
    x0 = rng.normal(size=12) * 0.2
    u = np.array([0.3, -0.1, 0.2])
    pr = lm.predict(x0, u, 1.25, 0.02)
    sol = solve_ivp(
        lambda _t, x: lm.f(x, u), (0, 1.25), x0, t_eval=pr.times, rtol=1e-11, atol=1e-12
    )
    np.testing.assert_allclose(pr.positions, sol.y[0:3].T, atol=1e-8)
    np.testing.assert_allclose(pr.velocities, sol.y[3:6].T, atol=1e-8)


def test_eq_4_10_solves_for_the_input_that_reaches_a_point() -> None:
    lm = linear_ardrone_model()
    tau = 1.25
    f, g = lm.transition(tau)
    x0 = np.zeros(12)
    x0[3] = 1.0  # flying forward at 1 m/s
    p_c = np.array([0.8, 0.1, 0.05])
    pg = g[0:3]
    u = np.linalg.solve(pg, p_c - f[0:3] @ x0)  # eq. 4.10
    pr = lm.predict(x0, u, tau, 0.02)
    np.testing.assert_allclose(pr.positions[-1], p_c, atol=1e-10)


def test_nonlinear_sensitivity_matches_central_differences() -> None:
    m = ArDroneModel()
    x0 = np.zeros(12)
    x0[3:6] = [1.0, -0.5, 0.2]
    x0[6:8] = [0.05, -0.1]
    u = np.array([0.2, 0.1, 0.25])
    pr = m.predict(x0, u, 1.25, 0.02)
    h = 1e-5
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        diff = (
            m.predict(x0, u + e, 1.25, 0.02).positions[-1]
            - m.predict(x0, u - e, 1.25, 0.02).positions[-1]
        ) / (2 * h)
        np.testing.assert_allclose(pr.gp[-1][:, j], diff, rtol=1e-4, atol=1e-7)


def test_linear_and_nonlinear_agree_near_hover() -> None:
    nl = ArDroneModel()
    lm = linear_ardrone_model()
    u = np.array([0.05, 0.02, 0.03])
    x0 = np.zeros(12)
    a = nl.predict(x0, u, 1.0, 0.01).positions[-1]
    b = lm.predict(x0, u, 1.0, 0.01).positions[-1]
    np.testing.assert_allclose(a, b, atol=2e-3)


def test_velocity_model_tracks_with_its_time_constant_and_accel_limit() -> None:
    m = VelocityModel()
    x0 = np.zeros(6)
    small = m.predict(x0, np.array([0.2, 0.0, 0.0]), 0.4, 0.001)  # 0.5 m/s^2, under the limit
    assert small.velocities[-1, 0] == pytest.approx(0.2 * (1 - np.exp(-1)), rel=1e-4)
    big = m.predict(x0, np.array([2.0, 0.0, 0.0]), 0.2, 0.001)  # 5 m/s^2 asked, 2.5 allowed
    assert big.velocities[-1, 0] == pytest.approx(2.5 * 0.2, rel=1e-3)


def test_yaw_turns_body_inputs_into_the_heading() -> None:
    # eq. 4.6: at 90 degrees of yaw, pitching forward moves along +y of the world
    flt = SafetyFilter(ArDroneModel(), World(np.zeros((0, 3, 3))), FilterConfig())
    x = np.zeros(12)
    x[2] = 1.0
    x[3] = 0.5  # world +x velocity
    pr = flt.predict(x, np.array([0.0, 0.0, 0.2]), heading_rad=np.pi / 2)
    pr0 = flt.predict(np.r_[x[:3], 0.0, -0.5, x[5:]], np.array([0.0, 0.0, 0.2]))
    # the same motion as at heading 0 with the world turned by 90 degrees
    turned = np.column_stack([-(pr0.positions[:, 1]), pr0.positions[:, 0], pr0.positions[:, 2]])
    np.testing.assert_allclose(pr.positions, turned, atol=1e-12)
    assert pr.positions[-1, 1] > 0.5
    np.testing.assert_allclose(
        pr.gp(-1)[:, 2], [-pr0.gp(-1)[1, 2], pr0.gp(-1)[0, 2], pr0.gp(-1)[2, 2]], atol=1e-12
    )


def test_bad_states_inputs_and_params_are_named() -> None:
    m = ArDroneModel()
    with pytest.raises(InvalidInputError, match="shape"):
        m.check_state(np.zeros(6))
    with pytest.raises(InvalidInputError, match="not finite"):
        m.check_input([0.0, np.nan, 0.0])
    with pytest.raises(InvalidInputError, match="tau"):
        m.predict(np.zeros(12), np.zeros(3), 0.0, 0.02)
    with pytest.raises(InvalidInputError, match="unknown model"):
        make_model("helicopter")
    with pytest.raises(InvalidInputError):
        VelocityModel(__import__("avoidance").VelocityParams(time_constant_s=0.0))
    assert ArDroneParams().max_tilt_rad <= 0.52  # within what the AR.Drone accepts


@pytest.mark.parametrize("model", [ArDroneModel(), VelocityModel()], ids=lambda m: m.name)
def test_sensitivities_of_a_given_path_equal_the_full_prediction(model: VehicleModel) -> None:
    # the filter predicts the path first and asks for its sensitivities only when it needs a
    # halfspace: the two-step answer must be the one-step answer, bit for bit
    rng = np.random.default_rng(5)
    for _ in range(5):
        x = np.zeros(model.n_x)
        x[3:6] = rng.uniform(-1.0, 1.0, 3)
        u = rng.uniform(model.u_min, model.u_max)
        full = model.predict(x, u, 1.25, 0.025)
        _, pos, vel = model.predict_path(x, u, 1.25, 0.025)
        gp, gv = model.sensitivities(x, u, 1.25, 0.025, pos, vel)
        np.testing.assert_array_equal(pos, full.positions)
        np.testing.assert_array_equal(gp, full.gp)
        np.testing.assert_array_equal(gv, full.gv)


def test_filter_prediction_computes_sensitivities_on_demand() -> None:
    flt = SafetyFilter(ArDroneModel(), World(np.zeros((0, 3, 3))), FilterConfig())
    x = np.zeros(12)
    x[3:5] = [0.5, -0.2]
    u = np.array([0.1, 0.05, 0.2])
    pred = flt.predict(x, u, 0.7)
    assert pred._gp is None  # only the path so far
    rot = np.array([[np.cos(0.7), -np.sin(0.7), 0], [np.sin(0.7), np.cos(0.7), 0], [0, 0, 1]])
    xh = x.copy()
    xh[3:6] = rot.T @ x[3:6]
    full = flt.model.predict(xh, u, 1.25, 0.025)
    np.testing.assert_allclose(pred.gp(50), rot @ full.gp[50], rtol=0, atol=1e-12)
    assert pred._gp is not None
