"""The AC_Avoid baseline: its speed limit and its one-obstacle-at-a-time projection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from avoidance import ArDroneModel, FilterConfig, FilterStatus, VelocityModel, World, lab, plane
from avoidance.errors import InvalidInputError
from avoidance.stopslide import StopSlideFilter, max_speed_toward


def test_speed_limit_is_linear_then_square_root() -> None:
    a, kp = 1.0, 1.0
    assert max_speed_toward(-0.1, a, kp) == 0.0
    assert max_speed_toward(0.5, a, kp) == pytest.approx(0.5)  # d <= a / kP^2: kP d
    assert max_speed_toward(1.0, a, kp) == pytest.approx(1.0)  # the two parts meet
    assert max_speed_toward(3.0, a, kp) == pytest.approx(math.sqrt(2 * (3.0 - 0.5)))


def test_toward_the_wall_is_limited_along_it_is_kept() -> None:
    world = World.union(plane([2.0, 0.0, 0.0], [-1.0, 0.0, 0.0]), name="wall")
    f = StopSlideFilter(VelocityModel(), world, FilterConfig(radius_m=0.3, margin_m=0.1))
    x = np.zeros(6)
    x[0] = 2.0 - 0.4 - 0.25  # 0.25 m beyond the margin
    d = f(x, np.array([2.0, 1.5, 0.0]))
    assert d.status == FilterStatus.CONSTRAINED
    assert d.u_safe == pytest.approx([0.25, 1.5, 0.0])  # kP d toward it, slide kept
    away = f(x, np.array([-1.0, 0.5, 0.0]))
    assert away.status == FilterStatus.FREE and not away.changed
    # at a heading of 90 degrees "forward" is +y: along the wall, untouched
    side = f(x, np.array([2.0, 0.0, 0.0]), heading_rad=math.pi / 2)
    assert side.status == FilterStatus.FREE


def test_only_velocity_vehicles() -> None:
    with pytest.raises(InvalidInputError, match="velocity vehicle"):
        StopSlideFilter(ArDroneModel(), lab())
