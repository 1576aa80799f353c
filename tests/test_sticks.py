"""Sticks to filter inputs: the Loiter-like velocity mapping and the AR.Drone tilt mapping."""

from __future__ import annotations

import numpy as np
import pytest

from groundstation.sticks import LoiterMapping, Sticks, TiltMapping


def test_loiter_sticks_give_body_velocity_with_a_throttle_dead_band() -> None:
    m = LoiterMapping(max_speed_xy_m_s=2.0, max_climb_m_s=1.5, max_descent_m_s=0.5)
    u, yaw = m(Sticks(pitch=1.0))
    assert u == pytest.approx([2.0, 0.0, 0.0]) and yaw == 0.0
    u, yaw = m(Sticks(roll=1.0, yaw=1.0))
    assert u == pytest.approx([0.0, -2.0, 0.0]) and yaw == pytest.approx(-1.0)  # right, cw
    assert m(Sticks(throttle=0.08))[0][2] == 0.0  # centred: hold height
    assert m(Sticks(throttle=0.55))[0][2] == pytest.approx(0.75)  # half way past the band
    assert m(Sticks(throttle=-1.0))[0][2] == pytest.approx(-0.5)


def test_a_full_diagonal_is_loiters_top_speed_not_sqrt2_times_it() -> None:
    """Loiter limits the roll-pitch stick as a vector: full forward and full left together fly
    LOIT_SPEED along the diagonal (per axis it would be 2.83 m/s, faster than the vehicle's
    limit and than the filter's model of it); inside the unit circle nothing changes."""
    m = LoiterMapping(max_speed_xy_m_s=2.0, deadband=0.0)
    u, _ = m(Sticks(pitch=1.0, roll=-1.0))
    assert u[0] == pytest.approx(u[1]) and float(np.hypot(u[0], u[1])) == pytest.approx(2.0)
    u, _ = m(Sticks(pitch=0.5, roll=-0.5))
    assert u == pytest.approx([1.0, 1.0, 0.0])


def test_tilt_sticks_follow_the_ardrone_signs() -> None:
    u, _ = TiltMapping(max_tilt_rad=0.35, max_vz_m_s=0.7)(
        Sticks(roll=-1.0, pitch=1.0, throttle=1.0)
    )
    assert u == pytest.approx([0.7, -0.35, 0.35])  # bank left, nose down (forward), climb
    with pytest.raises(ValueError, match="stick roll"):
        Sticks(roll=1.5)
