"""Identifying the velocity model from a logged flight (issue 12 point 6): the project's
simulated vehicle, flown in simulated time with a command delay, pose noise and gusts, gives
back the time constant and acceleration limit it was built with."""

from __future__ import annotations

import numpy as np
import pytest

from avoidance import VelocityModel, VelocityParams
from drivers.sim import SimConfig, SimVehicle
from estimation.identify import IdentificationError, fit_velocity_response, simulate_velocity
from groundstation.arducopter import STEPS, step_operator


def _step_flight(
    t_const: float,
    accel: float,
    *,
    latency: float = 0.0,
    noise: float = 0.0,
    gust: float = 0.0,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The identification's step sequence at 20 Hz on the simulated vehicle (world frame =
    heading frame: yaw 0): times, commands, measured velocities."""
    plant = VelocityModel(VelocityParams(t_const, accel, max_speed_xy_m_s=5.0))
    cfg = SimConfig(command_latency_s=latency, pose_noise_m=noise, gust_m_s2=gust, floor_z_m=None)
    sim = SimVehicle(
        plant, np.array([0, 0, 3.0, 0, 0, 0]), config=cfg, rng=np.random.default_rng(seed)
    )
    op = step_operator(5.0)
    ts, us, vs = [], [], []
    total = sum(d for d, _ in STEPS)
    for k in range(int(total / 0.05)):
        now = k * 0.05
        sim.advance_to(now)
        tel = sim.observe(now)
        u = op(now, tel)
        sim.command(u, now)
        ts.append(now)
        us.append(u)
        vs.append(tel.velocity_m_s if tel is not None else np.full(3, np.nan))
    return np.array(ts), np.array(us), np.array(vs)


@pytest.mark.parametrize(("t_const", "accel"), [(0.4, 2.5), (0.8, 4.0), (0.25, 1.5)])
def test_the_fit_recovers_the_simulated_vehicle(t_const: float, accel: float) -> None:
    fit = fit_velocity_response(*_step_flight(t_const, accel))
    assert fit.time_constant_s == pytest.approx(t_const, rel=0.05)
    assert fit.max_accel_m_s2 == pytest.approx(accel, rel=0.05)
    assert fit.delay_s < 0.03 and fit.explained > 0.995


def test_the_fit_sees_a_command_delay_and_stands_noise_and_gusts() -> None:
    fit = fit_velocity_response(*_step_flight(0.5, 3.0, latency=0.1, noise=0.01, gust=0.2, seed=3))
    assert fit.time_constant_s == pytest.approx(0.5, rel=0.1)
    assert fit.max_accel_m_s2 == pytest.approx(3.0, rel=0.1)
    assert fit.delay_s == pytest.approx(0.1, abs=0.03)
    assert fit.explained > 0.98


def test_the_model_is_the_filters() -> None:
    """simulate_velocity is the filter's VelocityModel (RK4, the norm of the acceleration
    clipped), fed the same held commands."""
    m = VelocityModel(VelocityParams(0.6, 2.0, max_speed_xy_m_s=5.0))
    t = np.arange(0, 6, 0.05)
    u = np.where((t > 0.5)[:, None], [4.0, -3.0, 0.0], 0.0)
    x = np.zeros(6)
    v = []
    for i in range(len(t)):
        v.append(x[3:5].copy())
        x = m.advance(x, u[i], 0.05)
    np.testing.assert_allclose(simulate_velocity(t, u[:, :2], np.zeros(2), 0.6, 2.0), v, atol=5e-3)


@pytest.mark.parametrize(
    ("t", "u", "v", "message"),
    [
        (np.arange(10.0), np.zeros((10, 2)), np.zeros((10, 2)), "at least 20"),
        (np.arange(30.0), np.zeros((30, 2)), np.zeros((29, 2)), "one row per sample"),
        (np.arange(30.0), np.zeros((30, 2)), np.zeros((30, 2)), "fly a step"),
        (np.zeros(30), np.ones((30, 2)), np.zeros((30, 2)), "must increase"),
    ],
)
def test_a_log_that_cannot_identify_says_why(
    t: np.ndarray, u: np.ndarray, v: np.ndarray, message: str
) -> None:
    with pytest.raises(IdentificationError, match=message):
        fit_velocity_response(t, u, v)


def test_identify_refuses_a_flight_the_failsafe_cut_short(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """`groundstation identify` on a vehicle whose position arrives 5 s old: the policy lands
    it on the first ticks. The fit of those ticks' velocities would be a profile from no step
    at all; the command says the flight was cut and by what, and fits nothing."""
    from groundstation.cli import main

    uri = "sim://square-20?model=velocity&pose_delay_s=5&speed=3"
    assert main(["identify", "--vehicle", uri]) == 2
    err = capsys.readouterr().err
    assert "cut after" in err and "stale position" in err and "nothing to fit" in err, err
