"""The state each model needs, assembled from late, noisy measurements (estimation.state),
checked against the simulated AR.Drone's true state."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from avoidance import ArDroneModel, ArDroneParams
from drivers.sim import SimConfig, SimVehicle
from estimation import EstimatorConfig, StateAssembler, heading_relative
from estimation.kinematic import EstimatorError


def _quat(r: np.ndarray, yaw: float) -> np.ndarray:
    return (Rotation.from_euler("z", yaw) * Rotation.from_rotvec(r)).as_quat()


def test_heading_relative_takes_the_yaw_out() -> None:
    for yaw in (-3.0, -0.4, 0.0, 1.2, 3.1):
        r = np.array([0.1, -0.2, 0.0])
        y, r2 = heading_relative(_quat(r, yaw))
        assert math.remainder(y - yaw, math.tau) == pytest.approx(0.0, abs=2e-3)
        np.testing.assert_allclose(r2[:2], r[:2], atol=5e-3)
        assert abs(r2[2]) < 5e-3


def test_heading_relative_splits_every_attitude_exactly() -> None:
    """Any attitude at all, upside down included (where the heading of the body's x axis is
    a poor first guess: the secant steps once missed 0.2 % of random attitudes, by up to 0.02
    rad of r_z): Rz(yaw) exp(r) is the attitude again, and r has no z part."""
    qs = Rotation.random(20000, random_state=3).as_quat()
    # and the body turned half a turn about level axes (no z and no w: the fallback)
    qs = np.vstack([qs, [[1.0, 0.0, 0.0, 0.0], [0.6, 0.8, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0]]])
    for q in qs:
        yaw, r = heading_relative(q)
        assert -math.pi <= yaw <= math.pi
        assert abs(r[2]) < 1e-12, q
        back = (Rotation.from_euler("z", yaw) * Rotation.from_rotvec(r)).as_quat()
        assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 1e-9, q


def _flight(seed: int, delay_s: float, noise_rad: float, seconds: float = 6.0):  # type: ignore[no-untyped-def]
    """A simulated AR.Drone rocking its attitude (roll and pitch commands as sines) while
    turning; samples at 100 Hz delay_s late, position with 1 cm noise, attitude with
    noise_rad; yields (t, truth x, truth yaw, sample time, sample x, sample quaternion)."""
    rng = np.random.default_rng(seed)
    plant = ArDroneModel(ArDroneParams())
    v = SimVehicle(
        plant, np.array([0, 0, 1.0] + [0.0] * 9), config=SimConfig(frame_s=0.01), rng=rng
    )
    hist = []
    t = 0.0
    dt = 0.01
    while t < seconds:
        u = np.array([0.0, 0.2 * math.sin(2.1 * t), 0.15 * math.sin(1.3 * t + 0.5)])
        v.command(u, t, yaw_rate_rad_s=0.5)
        t = round(t + dt, 10)
        v.advance_to(t)
        x = v.state.copy()
        hist.append((t, x, v.yaw_rad))
    n_delay = round(delay_s / dt)
    for i in range(n_delay, len(hist)):
        t_now, x_true, yaw_true = hist[i]
        t_s, x_s, yaw_s = hist[i - n_delay]
        noisy = Rotation.from_rotvec(rng.normal(0, noise_rad, 3)) * Rotation.from_quat(
            _quat(x_s[6:9], yaw_s)
        )
        p = x_s[:3] + rng.normal(0, 0.01, 3)
        yield t_now, x_true, yaw_true, t_s, p, x_s, noisy.as_quat()


def test_the_ardrone_state_predicted_to_the_tick_beats_the_late_sample() -> None:
    """30 ms late, 2 mrad noisy attitudes: the assembled r is nearer the truth at the tick
    than the newest sample's own r, and w (= dr/dt) follows the true rates."""
    a = StateAssembler(12, EstimatorConfig(position_noise_m=0.01))
    err_r, err_late, err_w, err_p, err_yaw = [], [], [], [], []
    for t_now, x_true, yaw_true, t_s, p, x_s, q in _flight(1, 0.03, 0.002):
        a.add_position(t_s, p)
        assert a.add_attitude(t_s, q)
        e = a.estimate(t_now)
        assert e is not None and e.x.shape == (12,)
        if t_now < 1.0:
            continue  # the filters settling
        assert e.attitude_age_s == pytest.approx(0.03, abs=1e-9)
        err_r.append(np.linalg.norm(e.x[6:8] - x_true[6:8]))
        err_late.append(np.linalg.norm(x_s[6:8] - x_true[6:8]))
        err_w.append(np.linalg.norm(e.x[9:11] - x_true[9:11]))
        err_p.append(np.linalg.norm(e.x[:3] - x_true[:3]))
        err_yaw.append(abs(math.remainder(e.yaw_rad - yaw_true, math.tau)))
    rms = lambda v: float(np.sqrt(np.mean(np.square(v))))  # noqa: E731
    w_scale = rms([0.2 * 2.1, 0.15 * 1.3])  # the commanded rocking's rates, roughly
    assert rms(err_r) < 0.6 * rms(err_late)
    assert rms(err_w) < 0.5 * w_scale
    assert rms(err_p) < 0.03
    assert rms(err_yaw) < 5e-3  # 0.5 rad/s of turn, 30 ms late: 15 mrad without prediction


def test_the_velocity_vehicle_state_is_position_and_velocity() -> None:
    a = StateAssembler(6)
    assert a.estimate(0.0) is None
    a.add_position(0.0, [1.0, 2.0, 3.0])
    a.add_velocity(0.0, [0.5, 0.0, 0.0])
    e = a.estimate(0.1)
    assert e is not None and e.x.shape == (6,)
    assert e.x[0] == pytest.approx(1.05, abs=0.01)
    assert e.attitude_age_s is None and e.velocity_age_s == pytest.approx(0.1)
    assert e.covariance.shape == (6, 6)


def test_bad_and_outlying_attitudes_are_counted_and_dropped() -> None:
    a = StateAssembler(12)
    a.add_position(0.0, [0, 0, 1.0])
    assert a.estimate(0.0) is None  # no attitude yet: no AR.Drone state
    level = np.array([0, 0, 0, 1.0])
    assert a.add_attitude(0.00, level)
    assert not a.add_attitude(0.01, [math.nan, 0, 0, 1])
    assert not a.add_attitude(0.01, [0, 0, 0, 3.0])
    assert not a.add_attitude(-0.01, level)  # older than the newest
    flipped = Rotation.from_euler("x", 2.0).as_quat()  # 2 rad in 10 ms: 200 rad/s
    assert not a.add_attitude(0.01, flipped)
    assert a.counts["attitude_nonfinite"] == 2
    assert a.counts["attitude_late"] == 1
    assert a.counts["attitude_gated"] == 1
    # it persists: after reset_after in a row it is taken as real
    for i in range(2, 6):
        a.add_attitude(0.01 * i, flipped)
    assert a.counts["attitude_resets"] == 1
    e = a.estimate(0.06)
    assert e is not None and e.x[6] == pytest.approx(2.0, abs=1e-6)
    with pytest.raises(EstimatorError, match="6 or 12"):
        StateAssembler(9)


def test_quaternion_arithmetic_matches_scipy() -> None:
    from estimation import quaternion_from

    rng = np.random.default_rng(5)
    for _ in range(200):
        r = rng.normal(0, 0.4, 3)
        r[2] = 0.0
        yaw = float(rng.uniform(-math.pi, math.pi))
        q = quaternion_from(r, yaw)
        want = _quat(r, yaw)
        assert abs(abs(float(q @ want)) - 1.0) < 1e-12
        y2, r2 = heading_relative(q)
        assert math.remainder(y2 - yaw, math.tau) == pytest.approx(0.0, abs=1e-8)
        np.testing.assert_allclose(r2, r, atol=1e-8)
    tiny = quaternion_from(np.array([1e-9, 0, 0]), 0.0)
    np.testing.assert_allclose(tiny, (5e-10, 0, 0, 1), atol=1e-15)
