"""One vehicle profile (speed, climb, acceleration, time constant, yaw rate) that the URI sets
and the driver, the filter's model and the stick mapping all read (issue 12 point 4)."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from avoidance import FilterConfig, SafetyFilter, VelocityModel, VelocityParams, lab
from drivers.errors import UriError
from groundstation.assist import fly_assisted
from groundstation.sticks import LoiterMapping, Sticks
from groundstation.vehicles import filter_model, open_vehicle, split_profile, vehicle_profile


@pytest.mark.parametrize(
    ("uri", "shaping"),
    [
        (
            "mavlink:tcp:127.0.0.1:5760?speed=7&climb=1.5&accel=3&time_constant=0.6&yaw_rate=0.8",
            "arducopter",  # a MAVLink vehicle's default: ArduPilot's GUIDED
        ),
        (
            "sim://lab?model=velocity&speed=7&climb=1.5&accel=3&time_constant=0.6&yaw_rate=0.8",
            "clip",
        ),
    ],
)
def test_the_uri_sets_one_profile_that_driver_model_and_mapping_share(
    uri: str, shaping: str
) -> None:
    p = vehicle_profile(uri)
    assert p == VelocityParams(0.6, 3.0, 7.0, 1.5, 0.8, shaping=shaping)
    driver, model = open_vehicle(uri), filter_model(uri)
    np.testing.assert_allclose(driver.u_max, [7.0, 7.0, 1.5])
    np.testing.assert_allclose(model.u_max, driver.u_max)
    np.testing.assert_allclose(model.u_min, driver.u_min)
    assert isinstance(model, VelocityModel) and model.params == p
    stick = LoiterMapping.for_profile(p)
    u, yaw_rate = stick(Sticks(pitch=1.0, yaw=1.0))
    np.testing.assert_allclose(u, [7.0, 0.0, 0.0])
    assert yaw_rate == pytest.approx(-0.8)
    # a full diagonal asks the profile's speed along the diagonal, as Loiter does
    u, _ = stick(Sticks(pitch=1.0, roll=1.0))
    assert np.hypot(u[0], u[1]) == pytest.approx(7.0)


def test_the_simulated_plant_follows_the_profile_with_its_mismatch() -> None:
    d = open_vehicle("sim://lab?model=velocity&time_constant=0.5&accel=4&mismatch=0.2")
    plant = d.flight.vehicle.plant
    assert plant.params.time_constant_s == pytest.approx(0.6)
    assert plant.params.max_accel_m_s2 == pytest.approx(4.0)


def test_the_profile_keys_leave_the_uri_the_driver_parses() -> None:
    rest, p = split_profile("mavlink:udpin:0.0.0.0:14550?sysid=7&speed=5&key=k.txt")
    assert rest == "mavlink:udpin:0.0.0.0:14550?sysid=7&key=k.txt"
    assert p.max_speed_xy_m_s == 5.0
    assert split_profile("mavlink:tcp:127.0.0.1:5760")[0] == "mavlink:tcp:127.0.0.1:5760"


@pytest.mark.parametrize(
    ("query", "message"),
    [
        ("speed=-2", "speed must be a number > 0"),
        ("accel=fast", "accel must be a number > 0"),
        ("time_constant=nan", "time_constant must be"),
        ("shaping=px4", "shaping must be one of clip, arducopter, got 'px4'"),
        ("accel_z=0", "accel_z must be a number > 0"),
    ],
)
def test_a_bad_profile_value_names_the_key(query: str, message: str) -> None:
    for head in ("mavlink:tcp:127.0.0.1:5760", "sim://lab?model=velocity"):
        uri = f"{head}{'&' if '?' in head else '?'}{query}"
        with pytest.raises(UriError, match=message) as exc:
            open_vehicle(uri)
        assert uri in str(exc.value)


def test_assisted_flight_refuses_a_filter_made_for_another_speed() -> None:
    driver = open_vehicle("sim://lab?model=velocity&speed=7")
    flt = SafetyFilter(VelocityModel(), lab(), FilterConfig(tau_s=1.25))  # the 2 m/s default
    with pytest.raises(ValueError, match="disagree on full stick"):
        asyncio.run(fly_assisted(driver, flt, lambda t, tel: np.zeros(3), 1.0))
