"""Sticks to filter inputs: the Loiter-like velocity mapping and the AR.Drone tilt mapping."""

from __future__ import annotations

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


def test_tilt_sticks_follow_the_ardrone_signs() -> None:
    u, _ = TiltMapping(max_tilt_rad=0.35, max_vz_m_s=0.7)(
        Sticks(roll=-1.0, pitch=1.0, throttle=1.0)
    )
    assert u == pytest.approx([0.7, -0.35, 0.35])  # bank left, nose down (forward), climb
    with pytest.raises(ValueError, match="stick roll"):
        Sticks(roll=1.5)
