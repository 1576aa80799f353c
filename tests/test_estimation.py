"""The state estimator (estimation.KinematicEstimator): fused, predicted to now, robust to late,
reordered, outlying and bad measurements; and the campaign flown on its estimate."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimation import EstimatorConfig, EstimatorError, KinematicEstimator
from groundstation.campaign import fly_one


def _truth(t: float) -> tuple[np.ndarray, np.ndarray]:
    """A manoeuvring vehicle: 1.5 m/s^2 swings in x, a slow circle in y, level in z."""
    w = 1.2
    p = np.array([1.5 * math.sin(w * t) / w**2, math.cos(0.5 * t), 1.0])
    v = np.array([1.5 * math.cos(w * t) / w, -0.5 * math.sin(0.5 * t), 0.0])
    return p, v


def _rms(errors: list[np.ndarray]) -> float:
    return float(np.sqrt(np.mean(np.sum(np.square(errors), axis=1))))


def test_noisy_late_samples_are_fused_and_predicted_to_now() -> None:
    # 50 Hz samples 40 ms old, with the campaign's noise (1 cm, 0.1 m/s): the estimate at the
    # tick must beat the newest sample itself, which is noisy and where the vehicle was
    rng = np.random.default_rng(3)
    est = KinematicEstimator()
    raw_p, raw_v, est_p, est_v = [], [], [], []
    for i in range(1500):
        now = 0.02 * i
        p_then, v_then = _truth(now - 0.04)
        zp = p_then + rng.normal(0.0, 0.01, 3)
        zv = v_then + rng.normal(0.0, 0.1, 3)
        assert est.add(now - 0.04, zp, zv)
        e = est.estimate(now)
        assert e is not None
        if i >= 100:  # after the start
            p, v = _truth(now)
            raw_p.append(zp - p)
            raw_v.append(zv - v)
            est_p.append(e.position - p)
            est_v.append(e.velocity - v)
    assert _rms(est_p) < 0.5 * _rms(raw_p)  # measured: 0.009 m against 0.042 m
    # measured: 0.090 m/s against 0.178 m/s (most of what is left is the lag of a model
    # without the vehicle's commands, in the 1.5 m/s^2 swings)
    assert _rms(est_v) < 0.6 * _rms(raw_v)
    assert est.counts["fused"] == 1500 and est.counts["gated"] == 0


@pytest.mark.parametrize("kind", ["position", "velocity", "both", "mixed"])
def test_the_estimate_is_the_nine_state_kalman_filters(kind: str) -> None:
    """The estimator runs one axis's 3 x 3 covariance and plain floats (the axes share their
    model and noise); it must give what the textbook 9-state filter gives: filterpy's
    KalmanFilter on (p, v, a) x 3 axes, the same transition, white-jerk noise and
    measurements (in order, none gated), at irregular intervals."""
    from filterpy.common import Q_continuous_white_noise
    from filterpy.kalman import KalmanFilter

    cfg = EstimatorConfig()
    rng = np.random.default_rng(11)
    est = KinematicEstimator(cfg)
    i3 = np.eye(3)
    kf = KalmanFilter(dim_x=9, dim_z=3)
    p0, v0 = _truth(0.0)
    assert est.add(0.0, p0, v0)
    kf.x = np.concatenate([p0, v0, np.zeros(3)])
    kf.P = np.kron(np.diag([cfg.position_noise_m**2, cfg.velocity_noise_m_s**2, 25.0]), i3)
    h_p = np.hstack([i3, np.zeros((3, 6))])
    h_v = np.hstack([np.zeros((3, 3)), i3, np.zeros((3, 3))])
    t = 0.0
    for i in range(400):
        dt = float(rng.uniform(0.004, 0.05))
        t += dt
        f1 = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
        kf.predict(F=np.kron(f1, i3), Q=np.kron(Q_continuous_white_noise(3, dt, cfg.jerk_psd), i3))
        p, v = _truth(t)
        zp, zv = p + rng.normal(0, 0.01, 3), v + rng.normal(0, 0.1, 3)
        what = kind if kind != "mixed" else ("position", "velocity", "both")[i % 3]
        if what in ("position", "both"):
            kf.update(zp, R=cfg.position_noise_m**2 * i3, H=h_p)
        if what in ("velocity", "both"):
            kf.update(zv, R=cfg.velocity_noise_m_s**2 * i3, H=h_v)
        measured = {
            "position": {"position": zp},
            "velocity": {"velocity": zv},
            "both": {"position": zp, "velocity": zv},
        }[what]
        assert est.add(t, **measured)
        e = est.estimate(t)
        assert e is not None
        np.testing.assert_allclose(e.position, kf.x[0:3], rtol=0, atol=1e-9)
        np.testing.assert_allclose(e.velocity, kf.x[3:6], rtol=0, atol=1e-9)
        np.testing.assert_allclose(e.acceleration, kf.x[6:9], rtol=0, atol=1e-8)
        np.testing.assert_allclose(e.covariance, kf.P[0:6, 0:6], rtol=1e-9, atol=1e-15)
    # and predicted ahead of the last measurement, as the 9-state filter's prediction
    e = est.estimate(t + 0.1)
    assert e is not None
    f1 = np.array([[1.0, 0.1, 0.005], [0.0, 1.0, 0.1], [0.0, 0.0, 1.0]])
    ahead = np.kron(f1, i3) @ kf.x
    np.testing.assert_allclose(e.position, ahead[0:3], rtol=0, atol=1e-9)


def test_the_process_noise_is_filterpys_for_every_interval_to_the_bit() -> None:
    """Computed in closed form each fusion (a live stream's intervals never repeat, so a
    cache of filterpy's answers missed every time): the same bits as filterpy's."""
    from filterpy.common import Q_continuous_white_noise

    est = KinematicEstimator(EstimatorConfig(jerk_psd=2.7))
    rng = np.random.default_rng(4)
    dts = [*rng.uniform(1e-4, 0.5, 500), 1 / 120, 0.02, 1.0, 3.0]
    for dt in [*dts, *(np.float64(d) for d in dts[:20])]:
        m = Q_continuous_white_noise(3, dt, 2.7)
        want = (m[0, 0], m[0, 1], m[0, 2], m[1, 1], m[1, 2], m[2, 2])
        got = est._process_noise(dt)
        assert got == tuple(float(v) for v in want), dt
        assert all(type(v) is float for v in got)


def test_the_estimate_reports_its_covariance_and_ages() -> None:
    est = KinematicEstimator()
    assert est.estimate(0.0) is None  # nothing yet
    assert not est.add(0.0, velocity=[1.0, 0.0, 0.0])  # a velocity alone seeds the start
    assert est.counts["before_position"] == 1
    assert est.add(0.1, position=[0.0, 0.0, 1.0])
    first = est.estimate(0.1)
    assert first is not None
    np.testing.assert_allclose(first.velocity, [1.0, 0.0, 0.0])
    for i in range(2, 30):
        est.add(0.05 * i, position=[0.05 * i - 0.1, 0.0, 1.0], velocity=[1.0, 0.0, 0.0])
    later = est.estimate(1.5)
    assert later is not None
    assert later.covariance.shape == (6, 6)
    np.testing.assert_allclose(later.covariance, later.covariance.T)
    assert np.all(np.linalg.eigvalsh(later.covariance) > 0)
    assert later.covariance[3, 3] < first.covariance[3, 3]  # more sure of the velocity
    assert later.position_age_s == pytest.approx(1.5 - 0.05 * 29)
    assert later.velocity_age_s == pytest.approx(1.5 - 0.05 * 29)
    # predicting further out grows the uncertainty, and changes nothing inside
    far = est.estimate(3.0)
    assert far is not None and far.covariance[0, 0] > later.covariance[0, 0]
    again = est.estimate(1.5)
    assert again is not None
    np.testing.assert_array_equal(again.position, later.position)


def _two_sources(rng: np.random.Generator) -> list[tuple[float, float, object, object]]:
    """(arrival, capture, position, velocity): poses 10 ms late, velocities 60 ms late, 4 s."""
    meas: list[tuple[float, float, object, object]] = []
    for i in range(200):
        t = 0.02 * i
        p, v = _truth(t)
        meas.append((t + 0.01, t, p + rng.normal(0, 0.01, 3), None))
        meas.append((t + 0.06, t + 0.001, None, v + rng.normal(0, 0.1, 3)))
    return meas


def test_measurements_out_of_order_are_fused_in_capture_order() -> None:
    # two sources with different latencies: poses 10 ms late, velocities 60 ms late, arriving
    # interleaved; the estimate equals the one from the same measurements in capture order
    meas = _two_sources(np.random.default_rng(5))
    in_order = KinematicEstimator()
    for _, t, p, v in sorted(meas, key=lambda m: m[1]):
        in_order.add(t, p, v)
    arrived = KinematicEstimator()
    for _, t, p, v in sorted(meas, key=lambda m: m[0]):
        arrived.add(t, p, v)
    assert arrived.counts["reordered"] > 100
    a, b = arrived.estimate(4.1), in_order.estimate(4.1)
    assert a is not None and b is not None
    np.testing.assert_allclose(a.position, b.position, atol=1e-12)
    np.testing.assert_allclose(a.velocity, b.velocity, atol=1e-12)
    np.testing.assert_allclose(a.covariance, b.covariance, atol=1e-15)


def test_a_measurement_older_than_the_history_is_dropped() -> None:
    est = KinematicEstimator(EstimatorConfig(history_s=0.2))
    for i in range(20):
        est.add(0.02 * i, position=[0.0, 0.0, 1.0])
    before = est.estimate(0.4)
    assert not est.add(0.1, position=[5.0, 5.0, 5.0])  # 0.28 s older than the newest
    assert est.counts["late"] == 1
    after = est.estimate(0.4)
    assert before is not None and after is not None
    np.testing.assert_array_equal(after.position, before.position)


def test_an_outlier_is_gated_and_a_jump_that_persists_restarts_the_filter() -> None:
    est = KinematicEstimator(EstimatorConfig(reset_after=5))
    for i in range(50):
        est.add(0.02 * i, position=[0.0, 0.0, 1.0], velocity=[0.0, 0.0, 0.0])
    # one sample 1 m off (a mocap marker swap): dropped, the estimate stays
    assert not est.add(1.0, position=[1.0, 0.0, 1.0], velocity=[0.0, 0.0, 0.0])
    assert est.counts["gated"] == 1
    e = est.estimate(1.0)
    assert e is not None and np.linalg.norm(e.position - [0.0, 0.0, 1.0]) < 0.01
    # the same jump five times in a row is real (the body re-acquired elsewhere): restart
    for i in range(1, 5):
        est.add(1.0 + 0.02 * i, position=[1.0, 0.0, 1.0], velocity=[0.0, 0.0, 0.0])
    assert est.counts["resets"] == 1
    e = est.estimate(1.1)
    assert e is not None and np.linalg.norm(e.position - [1.0, 0.0, 1.0]) < 0.01


@pytest.mark.parametrize(
    "bad",
    [
        {"position": [np.nan, 0.0, 1.0]},
        {"position": [0.0, 1.0]},
        {"velocity": [0.0, np.inf, 0.0]},
        {"position": "here"},
        {},
    ],
)
def test_a_bad_measurement_is_counted_and_dropped(bad: dict[str, object]) -> None:
    est = KinematicEstimator()
    est.add(0.0, position=[0.0, 0.0, 1.0])
    before = est.estimate(0.1)
    assert not est.add(0.05, **bad)  # type: ignore[arg-type]
    assert est.counts["nonfinite"] == 1
    after = est.estimate(0.1)
    assert before is not None and after is not None
    np.testing.assert_array_equal(after.position, before.position)
    assert not est.add(math.nan, position=[0.0, 0.0, 1.0])
    assert est.counts["nonfinite"] == 2


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("position_noise_m", 0.0),
        ("velocity_noise_m_s", -1.0),
        ("jerk_psd", math.inf),
        ("gate_probability", 1.5),
        ("reset_after", 0),
        ("history_s", math.nan),
    ],
)
def test_a_bad_configuration_names_its_field(field: str, value: float) -> None:
    with pytest.raises(EstimatorError, match=field):
        EstimatorConfig(**{field: value})  # type: ignore[arg-type]


def test_the_campaign_flown_on_the_estimate() -> None:
    # the campaign's own disturbances (noise, delay, dropouts, gusts, a plant off by 30 %): fed
    # the estimate (the default, as `fly` flies), the filter sees a state nearer the truth and
    # sends a smoother command than fed the newest pose sample (--raw-pose)
    raw = [fly_one("lab", "best", s, estimate=False) for s in (3, 4, 5, 6)]
    est = [fly_one("lab", "best", s) for s in (3, 4, 5, 6)]
    assert not any(r.collided for r in raw + est)
    for r, e in zip(raw, est, strict=True):
        assert e.position_error_m < 0.6 * r.position_error_m
        assert e.velocity_error_m_s < r.velocity_error_m_s
    assert sum(e.mean_step for e in est) < 0.8 * sum(r.mean_step for r in raw)


def test_the_campaign_report_says_what_the_filter_was_fed() -> None:
    from groundstation.campaign import run_campaign

    raw = run_campaign("lab", 3, 7, jobs=1, estimate=False)
    est = run_campaign("lab", 3, 7, jobs=1)
    assert raw["estimate"] is False and est["estimate"] is True
    e_raw, e_est = raw["state_error_rms"], est["state_error_rms"]
    assert isinstance(e_raw, dict) and isinstance(e_est, dict)
    assert 0 < e_est["position_m"] < e_raw["position_m"]
    assert 0 < e_est["velocity_m_s"] < e_raw["velocity_m_s"]


# ---- the commands' accelerations (add_acceleration) ------------------------------------------

TOLD = EstimatorConfig(use_commands=True)  # (the default since 2026-12-20)
KINEMATIC = EstimatorConfig(use_commands=False)


def _piecewise(t: float, switches: list[tuple[float, np.ndarray]], p0, v0):  # type: ignore[no-untyped-def]
    """Position and velocity at t of a motion from (p0, v0) at 0 under a piecewise-constant
    acceleration: switches[i] = (from when, acceleration)."""
    p, v, t_at = np.array(p0, float), np.array(v0, float), 0.0
    for i, (t_i, a) in enumerate(switches):
        end = switches[i + 1][0] if i + 1 < len(switches) else math.inf
        if t <= t_i:
            break
        span = min(t, end) - max(t_at, t_i)
        p = p + v * span + 0.5 * a * span * span
        v = v + a * span
        t_at = min(t, end)
    return p, v


def test_known_accelerations_are_integrated_exactly() -> None:
    # noise-free measurements of a motion under accelerations that switch between samples:
    # told the accelerations, the estimate is the motion itself at any time (each switch
    # integrated exactly within the interval it falls in); not told, it lags the switches
    rng = np.random.default_rng(8)
    switches = [(0.0, np.zeros(3))]
    for k in range(1, 40):
        switches.append((0.05 * k + 0.013, rng.uniform(-2.0, 2.0, 3)))
    p0, v0 = [0.5, -1.0, 1.2], [0.3, 0.0, -0.1]
    told, blind = KinematicEstimator(TOLD), KinematicEstimator(KINEMATIC)
    events = [(t, "acc", a) for t, a in switches]
    events += [(0.02 * i, "meas", None) for i in range(100)]
    events.sort(key=lambda e: (e[0], e[1] == "meas"))  # (a command at a sample's instant first)
    for t, what, a in events:
        if what == "acc":
            assert told.add_acceleration(t, a)
        else:
            p, v = _piecewise(t, switches, p0, v0)
            told.add(t, p, v)
            blind.add(t, p, v)
    for now in (1.98, 1.99, 2.013, 2.04):  # between samples, across a switch, ahead of both
        p, v = _piecewise(now, switches, p0, v0)
        e, b = told.estimate(now), blind.estimate(now)
        assert e is not None and b is not None
        np.testing.assert_allclose(e.position, p, atol=1e-9)
        np.testing.assert_allclose(e.velocity, v, atol=1e-9)
        assert float(np.linalg.norm(b.velocity - v)) > 0.01
        # and its acceleration is dv/dt: the command's in force, nothing left to the random
        # walk (what a disturbance observer compares with the model's)
        in_force = [a for t_i, a in switches if t_i <= now][-1]
        np.testing.assert_allclose(e.acceleration, in_force, atol=1e-6)


def test_commands_take_out_the_lag_and_the_noise_of_the_velocity() -> None:
    # the manoeuvre of the first test, 40 ms late, with the campaign's noise; the loop tells
    # the estimator what each 20 ms command asks, from a model 30 % off (0.7 of the truth's
    # acceleration at the tick): the velocity at the tick is nearer the truth and moves less
    # from tick to tick than the kinematic model's alone
    def fly(told: bool) -> tuple[float, float]:
        rng = np.random.default_rng(3)
        est = KinematicEstimator(TOLD if told else KINEMATIC)
        errs = []
        for i in range(1500):
            now = 0.02 * i
            p_then, v_then = _truth(now - 0.04)
            est.add(now - 0.04, p_then + rng.normal(0, 0.01, 3), v_then + rng.normal(0, 0.1, 3))
            e = est.estimate(now)
            assert e is not None
            if i >= 100:
                errs.append(e.velocity - _truth(now)[1])
            if told:
                h = 1e-4  # the truth's acceleration, by a central difference
                a = (_truth(now + h)[1] - _truth(now - h)[1]) / (2 * h)
                est.add_acceleration(now, 0.7 * a)
        steps = np.diff(np.array(errs), axis=0)
        return _rms(errs), float(np.sqrt(np.mean(np.sum(steps**2, axis=1))))

    rms_told, step_told = fly(True)
    rms_blind, step_blind = fly(False)
    # measured: 0.055 m/s against 0.090 m/s, and 0.032 against 0.064 m/s a tick
    assert rms_told < 0.7 * rms_blind
    assert step_told < 0.7 * step_blind


def test_accelerations_with_late_measurements_give_the_in_order_estimate() -> None:
    # a loop adds each tick's acceleration as it goes while late measurements arrive; the
    # estimate equals that of an estimator told every acceleration first and given the
    # measurements in capture order
    rng = np.random.default_rng(6)
    meas = _two_sources(rng)
    ticks = [(0.02 * k + 0.015, rng.uniform(-1.0, 1.0, 3)) for k in range(200)]
    ref = KinematicEstimator(TOLD)
    for t, a in ticks:
        ref.add_acceleration(t, a)
    for _, t, p, v in sorted(meas, key=lambda m: m[1]):
        ref.add(t, p, v)
    live = KinematicEstimator(TOLD)
    events = [(arr, 1, (t, p, v)) for arr, t, p, v in meas] + [(t, 0, (t, a)) for t, a in ticks]
    for _, kind, item in sorted(events, key=lambda e: (e[0], e[1])):
        if kind == 1:
            live.add(*item)
        else:
            assert live.add_acceleration(*item)
    assert live.counts["reordered"] > 100
    a, b = live.estimate(4.1), ref.estimate(4.1)
    assert a is not None and b is not None
    np.testing.assert_allclose(a.position, b.position, atol=1e-12)
    np.testing.assert_allclose(a.velocity, b.velocity, atol=1e-12)


def test_a_bad_acceleration_is_counted_and_use_commands_off_ignores_them() -> None:
    est = KinematicEstimator(TOLD)
    est.add(0.0, position=[0.0, 0.0, 1.0], velocity=[0.0, 0.0, 0.0])
    assert not est.add_acceleration(0.0, [np.nan, 0.0, 0.0])
    assert not est.add_acceleration(math.inf, [0.0, 0.0, 0.0])
    assert est.counts["nonfinite"] == 2
    before = est.estimate(0.5)
    assert KinematicEstimator().config.use_commands is True  # the default
    off = KinematicEstimator(KINEMATIC)
    off.add(0.0, position=[0.0, 0.0, 1.0], velocity=[0.0, 0.0, 0.0])
    assert not off.add_acceleration(0.0, [3.0, 0.0, 0.0])
    still = off.estimate(0.5)
    assert before is not None and still is not None
    np.testing.assert_array_equal(still.position, before.position)
    # a command does not change what was measured before it: one stamped earlier counts from
    # the newest measurement on
    est.add(0.1, position=[0.0, 0.0, 1.0], velocity=[0.0, 0.0, 0.0])
    assert est.add_acceleration(0.05, [2.0, 0.0, 0.0])
    e = est.estimate(0.3)
    assert e is not None
    assert e.velocity[0] == pytest.approx(2.0 * 0.2, abs=1e-9)
    with pytest.raises(EstimatorError, match="use_commands"):
        EstimatorConfig(use_commands="yes")  # type: ignore[arg-type]


def test_the_campaign_flown_with_the_commands_known() -> None:
    # the campaign's flights (noise, delay, dropouts, gusts, a plant 30 % off its model) with
    # the estimator told each command's acceleration (the default) or not
    # (--estimate-kinematic): nearer the truth's velocity, a smoother command, and no
    # collision either way in these (README, "The commands in the prediction")
    seeds = (3, 4, 5, 6)
    told = [fly_one("lab", "best", s) for s in seeds]
    assert told == [fly_one("lab", "best", s, estimate="commands") for s in seeds]
    blind = [fly_one("lab", "best", s, estimate="kinematic") for s in seeds]
    assert not any(r.collided for r in told + blind)
    # measured: 0.23 against 0.37 m/s summed over the 4 flights; mean step 0.031 against 0.047
    assert sum(r.velocity_error_m_s for r in told) < 0.8 * sum(r.velocity_error_m_s for r in blind)
    assert sum(r.mean_step for r in told) < 0.9 * sum(r.mean_step for r in blind)


@pytest.mark.parametrize("bad", ["command", 1, None])
def test_an_unknown_choice_of_state_is_named(bad: object) -> None:
    from groundstation.campaign import run_campaign
    from groundstation.scenarios import fly_scenario

    with pytest.raises(ValueError, match=r"'commands'.*'kinematic'"):
        fly_one("lab", "best", 3, estimate=bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"'commands'.*'kinematic'"):
        fly_scenario("wall", estimate=bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"'commands'.*'kinematic'"):
        run_campaign("lab", 2, 1, jobs=1, estimate=bad)  # type: ignore[arg-type]


@pytest.mark.parametrize("vehicle", ["velocity", "ardrone"])
def test_world_acceleration_is_what_the_filters_prediction_starts_with(vehicle: str) -> None:
    # the acceleration a command asks (fed to the estimator) in the filter's own frames: the
    # first step of the path the filter predicts, in the world, at a heading of 0.9 rad
    from avoidance import ArDroneModel, FilterConfig, SafetyFilter, VelocityModel, World

    model = VelocityModel() if vehicle == "velocity" else ArDroneModel()
    x = np.zeros(model.n_x)
    x[0:6] = [1.0, 2.0, 1.5, 0.4, -0.3, 0.1]
    if vehicle == "ardrone":
        x[6:8] = [0.05, -0.08]  # tilted: the AR.Drone accelerates by its attitude
        u = np.array([0.2, 0.1, -0.15])
    else:
        u = np.array([1.5, 0.5, -0.2])
    flt = SafetyFilter(model, World(np.zeros((0, 3, 3))), FilterConfig(dt_s=0.001, tau_s=0.01))
    path = flt.predict(x, u, 0.9)
    a_path = (path.velocities[1] - path.velocities[0]) / (path.times[1] - path.times[0])
    a = model.world_acceleration(x, u, 0.9)
    assert float(np.linalg.norm(a)) > 0.3
    np.testing.assert_allclose(a, a_path, rtol=0.02, atol=0.01)


def test_the_loops_feed_a_commands_acceleration_only_where_the_model_predicts_it() -> None:
    # the AR.Drone's model was identified on the vehicle (its acceleration is mostly its
    # measured tilt); the velocity vehicle's first-order response lacks an autopilot's shaping
    # delay, so its commands are not fed; hover sends the hover input's acceleration
    from avoidance import ArDroneModel, VelocityModel
    from avoidance.policy import Action, Command, commanded_acceleration

    drone, vel = ArDroneModel(), VelocityModel()
    x = np.zeros(12)
    x[3:8] = [0.5, 0.0, 0.0, 0.0, 0.1]  # moving forward, pitched nose down
    send = Command(Action.SEND, np.array([0.0, 0.0, 0.2]), "constrained")
    hover = Command(Action.HOVER, np.array([0.0, 0.0, 0.2]), "stale position 0.4 s")
    a = commanded_acceleration(drone, x, 0.0, send)
    assert a is not None and a[0] > 0.5  # accelerating forward, by its tilt
    a_hover = commanded_acceleration(drone, x, 0.0, hover)
    assert a_hover is not None
    np.testing.assert_array_equal(a_hover, drone.world_acceleration(x, drone.hover_input(), 0.0))
    assert commanded_acceleration(drone, None, 0.0, send) is None
    assert commanded_acceleration(drone, np.full(12, np.nan), 0.0, send) is None
    cmd = Command(Action.SEND, np.array([2.0, 0.0, 0.0]), "free")
    assert commanded_acceleration(vel, np.zeros(6), 0.0, cmd) is None


@pytest.mark.parametrize("k", [1, 2, 3, 4, 5, 6, 9, 12])
def test_the_gates_chi_squared_quantile_is_scipys(k: int) -> None:
    """The gate's threshold, in closed form (estimation.kinematic.chi2_isf), against
    scipy.stats.chi2, which the estimator no longer imports (0.6 s of every start)."""
    from scipy.stats import chi2

    from estimation.kinematic import chi2_isf, chi2_sf

    for p in (1e-12, 1e-9, 1e-6, 1e-3, 0.05, 0.5, 0.95):
        assert chi2_isf(p, k) == pytest.approx(float(chi2.isf(p, k)), rel=1e-12)
    for x in (0.0, 1e-3, 0.7, 3.0, 12.0, 40.0, 90.0):
        assert chi2_sf(x, k) == pytest.approx(float(chi2.sf(x, k)), rel=1e-12)
    with pytest.raises(ValueError, match="0 < p < 1"):
        chi2_isf(0.0, k)


def test_flying_does_not_import_scipy_stats_or_optimize() -> None:
    """A flight's estimator starts without scipy.stats (0.6 s of import, for one quantile),
    and without scipy.optimize, which only `groundstation identify`'s fit needs (0.3 s)."""
    import subprocess
    import sys

    from tests.conftest import REPO

    script = (
        "import sys, groundstation.fly, groundstation.campaign\n"
        "from estimation import StateAssembler\n"
        "StateAssembler(12)\n"
        "print([m for m in ('scipy.stats', 'scipy.optimize') if m in sys.modules])\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"
