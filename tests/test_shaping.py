"""How a velocity vehicle shares out its acceleration limit (VelocityParams.shaping, issue 12):
ArduCopter's position controller keeps up to 1/sqrt(2) of the limit for the part of the
correction across the commanded velocity, so a vehicle told to reverse while it slides along
a wall first kills its velocity across the new command and comes nearer the wall than a
plain clip of the whole correction says. On ArduCopter SITL that was 13 cm past the margin
with the clip in the filter's model, and out of the margin with the ArduCopter shaping."""

from __future__ import annotations

import math

import numpy as np
import pytest

from avoidance import FilterConfig, SafetyFilter, VelocityModel, VelocityParams
from drivers.sim import SimConfig
from groundstation.closedloop import run_closed_loop
from groundstation.emulate import make_sitl
from groundstation.vehicles import filter_model, vehicle_profile
from groundstation.worlds import load_world


def _accel(params: VelocityParams, v: tuple[float, ...], u: tuple[float, ...]) -> np.ndarray:
    model = VelocityModel(params)
    dx = np.zeros(6)
    model._kernel(np.array([0.0, 0.0, 0.0, *v]), np.array(u, dtype=float), model._params, dx)
    return dx[3:6]


CLIP = VelocityParams(max_speed_xy_m_s=7.0)
ARDUCOPTER = VelocityParams(max_speed_xy_m_s=7.0, shaping="arducopter")


def test_the_clip_scales_the_whole_correction_to_the_limit() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        v, u = rng.uniform(-7, 7, 3), rng.uniform(-7, 7, 3)
        want = (u - v) / 0.4
        want *= min(1.0, 2.5 / np.linalg.norm(want))
        np.testing.assert_allclose(_accel(CLIP, tuple(v), tuple(u)), want, rtol=1e-12)


def test_the_arducopter_shaping_keeps_each_loop_within_its_own_limit() -> None:
    rng = np.random.default_rng(4)
    for _ in range(500):
        v, u = rng.uniform(-7, 7, 3), rng.uniform(-7, 7, 3)
        a = _accel(ARDUCOPTER, tuple(v), tuple(u))
        assert math.hypot(a[0], a[1]) <= 2.5 + 1e-9
        assert abs(a[2]) <= 1.0 + 1e-12  # ArduCopter's WPNAV_ACCEL_Z
        want_z = np.clip((u[2] - v[2]) / 0.4, -1.0, 1.0)
        assert a[2] == pytest.approx(want_z)  # the vertical loop apart
        # below the limit the correction is the first-order one, unshaped
        small = v[:2] + rng.uniform(-0.7, 0.7, 2)
        a = _accel(ARDUCOPTER, (*v[:2], 0.0), (*small, 0.0))
        np.testing.assert_allclose(a[:2], (small - v[:2]) / 0.4, rtol=1e-12)


def test_reversing_while_sliding_kills_the_velocity_across_the_command_first() -> None:
    """The ArduCopter SITL case: sliding along a wall at (0.96, 3.85) m/s, told (0.36, -6.97):
    once its jerk limit let it, it braked across the command at 0.9-1.0 m/s^2 (toward -x,
    into the wall it slid along), where the clip says 0.27 and the shaping 1.2."""
    v, u = (0.96, 3.85, 0.0), (0.36, -6.97, 0.0)
    unit = np.array(u[:2]) / np.hypot(*u[:2])
    across = np.array([-unit[1], unit[0]])  # perpendicular to the command, toward +x
    clip, shaped = _accel(CLIP, v, u), _accel(ARDUCOPTER, v, u)
    assert float(clip[:2] @ across) > -0.5
    assert float(shaped[:2] @ across) < -0.8
    # all of the limit still used, and at most 1/sqrt(2) of it across the command
    assert math.hypot(*shaped[:2]) == pytest.approx(2.5)
    assert abs(float(shaped[:2] @ across)) <= 2.5 / math.sqrt(2) + 1e-9


def test_the_shaping_fades_into_the_clip_as_the_command_goes_to_zero() -> None:
    """ArduCopter clips the whole correction for a zero command; the model fades into that
    below 0.2 m/s of command, so a path is continuous in the input."""
    v = (1.0, 3.5, 0.0)
    at_zero = _accel(ARDUCOPTER, v, (0.0, 0.0, 0.0))
    flat = _accel(VelocityParams(max_speed_xy_m_s=7.0), (*v[:2], 0.0), (0.0, 0.0, 0.0))
    np.testing.assert_allclose(at_zero[:2], flat[:2], rtol=1e-12)
    prev = at_zero
    for s in np.linspace(1e-4, 0.3, 60):
        a = _accel(ARDUCOPTER, v, (s, -s, 0.0))
        assert np.linalg.norm(a - prev) < 0.2, s
        prev = a


def test_the_stopping_time_is_the_slower_loop() -> None:
    m = VelocityModel(ARDUCOPTER)
    assert m.stopping_time_s(np.array([2.5, 0.0, 0.0])) == pytest.approx(0.4 + 1.0)
    assert m.stopping_time_s(np.array([0.0, 0.0, 1.5])) == pytest.approx(0.4 + 1.5)
    clip = VelocityModel(CLIP)
    assert clip.stopping_time_s(np.array([0.0, 0.0, 1.5])) == pytest.approx(0.4 + 0.6)


def test_a_mavlink_vehicle_is_shaped_as_arducopter_and_a_simulated_one_clips() -> None:
    assert vehicle_profile("mavlink:tcp:127.0.0.1:5760").shaping == "arducopter"
    assert vehicle_profile("mavlink:tcp:127.0.0.1:5760?shaping=clip").shaping == "clip"
    assert vehicle_profile("sim://lab?model=velocity").shaping == "clip"
    model = filter_model("sim://lab?model=velocity&shaping=arducopter&accel_z=1.5")
    assert isinstance(model, VelocityModel)
    assert model.params.shaping == "arducopter" and model.params.max_accel_z_m_s2 == 1.5
    # the emulated ArduCopter flies the shaping its URI's model assumes
    core, _world = make_sitl("lab")
    plant = core.vehicle.plant
    assert isinstance(plant, VelocityModel) and plant.params.shaping == "arducopter"


def _reverse_along_the_wall(model_shaping: str) -> float:
    """An ArduCopter-shaped vehicle pushed at full stick (7 m/s) into the west wall of a 30
    degree wedge, so the filter slides it along that wall toward the apex; at 4 s the
    operator pulls full back. The result: how far it came into the 0.4 m margin (m)."""
    plant = VelocityModel(ARDUCOPTER)
    model = VelocityModel(VelocityParams(max_speed_xy_m_s=7.0, shaping=model_shaping))
    flt = SafetyFilter(model, load_world("apex-30"), FilterConfig(tau_s=1.0, margin_m=0.4))
    c, s = math.cos(0.3), math.sin(0.3)

    def operator(t: float, x: object) -> np.ndarray:
        return np.array([-7 * s, 7 * c, 0.0]) if t < 4.0 else np.array([7 * s, -7 * c, 0.0])

    run = run_closed_loop(
        flt,
        np.array([-5.3, -3.0, 2.0, 0.0, 0.0, 0.0]),
        operator,
        7.0,
        plant=plant,
        sim=SimConfig(floor_z_m=None),
    )
    assert max(run.x[:, 4]) > 5.0  # it did slide fast toward the apex
    return max(0.0, 0.4 - run.min_clearance_m)


def test_a_filter_told_the_shaping_keeps_the_margin_when_the_operator_reverses() -> None:
    told = _reverse_along_the_wall("arducopter")
    untold = _reverse_along_the_wall("clip")
    assert told <= 0.005, told
    # the hazard is real: the clip in the model let it 12.7 cm into the margin
    assert untold > 0.05, untold
