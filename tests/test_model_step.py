"""The RK4 step a filter predicts with: the model's own unless the configuration names one.

The velocity vehicle's fastest response is its velocity loop (0.4 s), so it predicts with
50 ms steps, half the work of the AR.Drone's 25 ms (whose attitude is fast). What that must
not cost is the path: at its own step the velocity vehicle's predicted path, points and the
straight segments between them that the collision test sweeps, stays within a millimetre of
the same path integrated at 1 ms.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from avoidance import ArDroneModel, FilterConfig, SafetyFilter, VelocityModel
from avoidance.errors import InvalidInputError
from avoidance.models import DEFAULT_STEP_S, LONG_STEP_S, VelocityParams
from avoidance.world import World
from groundstation.vehicles import MAVLINK_PROFILE
from groundstation.worlds import load_world


def _segment_distances(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The distance of each point p (n, 3) from the segment a-b."""
    d = b - a
    t = np.clip((p - a) @ d / max(float(d @ d), 1e-18), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * d), axis=1)


@pytest.mark.parametrize("shaping", ["clip", "arducopter"])
@pytest.mark.parametrize("speed", [2.0, 7.0, 10.0])
def test_the_velocity_vehicles_own_step_keeps_its_path_within_a_millimetre(
    shaping: str, speed: float
) -> None:
    profile = dataclasses.replace(MAVLINK_PROFILE, max_speed_xy_m_s=speed, shaping=shaping)
    model = VelocityModel(profile)
    step = model.step_s
    assert step == LONG_STEP_S
    fine = 0.001
    rng = np.random.default_rng(7)
    worst_point = worst_chord = 0.0
    for _ in range(25):
        # any velocity the vehicle can have, any full-stick or centred input: reversals,
        # turns across the velocity, stops, the acceleration limit reached and left
        x = np.zeros(6)
        x[3:6] = rng.uniform(-1.0, 1.0, 3) * model.u_max
        u = rng.choice([-1.0, 0.0, 1.0], 3) * model.u_max
        t_c, p_c, _ = model.predict_path(x, u, 3.5, step)
        t_f, p_f, _ = model.predict_path(x, u, 3.5, fine)
        at = np.round(t_c / fine).astype(int)
        np.testing.assert_allclose(t_f[at], t_c, atol=1e-12)
        worst_point = max(worst_point, float(np.max(np.linalg.norm(p_c - p_f[at], axis=1))))
        for k in range(len(t_c) - 1):  # the fine path against the segment the test sweeps
            near = _segment_distances(p_f[at[k] : at[k + 1] + 1], p_c[k], p_c[k + 1])
            worst_chord = max(worst_chord, float(near.max()))
    assert worst_point < 1e-3, worst_point
    assert worst_chord < 1e-3, worst_chord


def test_a_filter_predicts_with_its_models_step_unless_told_one() -> None:
    world = load_world("lab")
    velocity = SafetyFilter(VelocityModel(), world, FilterConfig())
    assert velocity.dt_s == velocity.config.dt_s == LONG_STEP_S == 0.05
    # the path it predicts has that step (1.25 s: 25 segments)
    d = velocity(np.array([0.0, 0.0, 1.5, 0.0, 0.0, 0.0]), np.zeros(3))
    assert d.times[1] == pytest.approx(0.05)
    ardrone = SafetyFilter(ArDroneModel(), world, FilterConfig())
    assert ardrone.dt_s == ardrone.config.dt_s == DEFAULT_STEP_S == 0.025
    told = SafetyFilter(VelocityModel(), world, FilterConfig(dt_s=0.025))
    assert told.dt_s == 0.025
    # never longer than the horizon
    short = SafetyFilter(VelocityModel(), world, FilterConfig(tau_s=0.03, max_horizon_s=1.0))
    assert short.dt_s == 0.03
    # an eighth of the velocity loop's time constant, within [25, 50] ms
    for tc, step in ((0.1, 0.025), (0.3, 0.0375), (0.4, 0.05), (2.0, 0.05)):
        assert VelocityModel(VelocityParams(time_constant_s=tc)).step_s == pytest.approx(step)


def test_a_rehearsal_twin_or_a_replay_gets_the_step_that_was_flown() -> None:
    # the configuration a filter holds names its step: a second filter made from it (fly's
    # rehearsal twin, a log's replay) predicts with the same one, on any model
    flt = SafetyFilter(VelocityModel(), World(np.zeros((0, 3, 3))), FilterConfig())
    again = SafetyFilter(ArDroneModel(), World(np.zeros((0, 3, 3))), flt.config)
    assert again.dt_s == 0.05


@pytest.mark.parametrize("bad", [0.0, -0.01, math.nan, math.inf, True, "0.05"])
def test_a_bad_step_is_an_error_that_names_it(bad: object) -> None:
    with pytest.raises(InvalidInputError, match="dt_s"):
        FilterConfig(dt_s=bad)  # type: ignore[arg-type]
