"""A path that is not finite is never clear (issue 11, point 2).

The grid's cell range skipped NaN, so a path of NaN, or one that crossed a wall before its NaN
tail, came back from first_contact as clear, and the filter answered "free". Now the collision
test reports the first contact before the first non-finite point, or raises
NonFinitePathError; the filter answers NONFINITE (the hover input), never FREE or CONSTRAINED.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numba import njit

from avoidance import (
    ArDroneModel,
    FilterConfig,
    FilterStatus,
    RK4Model,
    SafetyFilter,
    VelocityModel,
    lab,
)
from avoidance.errors import NonFinitePathError

LAB = lab()
BAD = [np.nan, np.inf, -np.inf]


@st.composite
def paths_with_a_bad_point(draw: st.DrawFn) -> tuple[np.ndarray, int]:
    """A straight-ish path through the lab (it may cross walls), one coordinate made bad."""
    n = draw(st.integers(2, 40))
    a = np.array([draw(st.floats(-4, 4)), draw(st.floats(-3.5, 3.5)), draw(st.floats(-1, 3.5))])
    b = np.array([draw(st.floats(-4, 4)), draw(st.floats(-3.5, 3.5)), draw(st.floats(-1, 3.5))])
    path = np.linspace(a, b, n)
    j = draw(st.integers(0, n - 1))
    path[j, draw(st.integers(0, 2))] = BAD[draw(st.integers(0, 2))]
    return path, j


@pytest.mark.parametrize("method", ["swept", "offset"])
@given(case=paths_with_a_bad_point(), radius=st.floats(0.05, 0.6))
def test_a_path_with_a_bad_point_reports_the_contact_before_it_or_raises(
    method: str, case: tuple[np.ndarray, int], radius: float
) -> None:
    path, j = case
    prefix = path[:j]
    before = LAB.first_contact(prefix, radius, method) if j >= 2 else None
    if before is not None:
        got = LAB.first_contact(path, radius, method)
        assert got is not None
        assert (got.segment, got.triangle) == (before.segment, before.triangle)
        assert got.fraction == pytest.approx(before.fraction)
        assert got.segment + 1 < j  # both ends of the touched segment are finite
    else:
        with pytest.raises(NonFinitePathError) as err:
            LAB.first_contact(path, radius, method)
        assert err.value.first_index == j


def test_a_nan_path_that_crosses_a_wall_first_reports_the_wall() -> None:
    # through the far wall (x = 3 m) at point 5, NaN from point 8 on
    path = np.linspace([0.0, 0.0, 1.0], [5.0, 0.0, 1.0], 11)
    path[8:] = np.nan
    contact = LAB.first_contact(path, 0.4)
    assert contact is not None and contact.segment == 5


def test_an_all_nan_path_is_not_clear_even_in_an_empty_world() -> None:
    from avoidance import World

    path = np.full((10, 3), np.nan)
    for world in (LAB, World(np.zeros((0, 3, 3)))):
        with pytest.raises(NonFinitePathError):
            world.first_contact(path, 0.4)


@njit(cache=True)
def _root_f(x, u, prm, dx):  # type: ignore[no-untyped-def]
    """Velocity tracking whose rate is sqrt(limit - u): NaN for an input past the limit, as a
    user's model may be outside the range it was fitted on."""
    rate = np.sqrt(prm[0] - u[0]) + 2.0
    for i in range(3):
        dx[i] = x[3 + i]
        dx[3 + i] = rate * (u[i] - x[3 + i])


class _RootModel(RK4Model):
    name = "root"
    state_names = ("px", "py", "pz", "vx", "vy", "vz")
    input_names = ("vx", "vy", "vz")
    _kernel = staticmethod(_root_f)

    def __init__(self) -> None:
        self._params = np.array([2.0])
        self.u_max = np.array([2.0, 2.0, 1.0])
        self.u_min = -self.u_max


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("model", [ArDroneModel(), VelocityModel()], ids=["ardrone", "velocity"])
def test_a_path_that_overflows_is_nonfinite_never_free(model: RK4Model, compiled: bool) -> None:
    flt = SafetyFilter(model, LAB, FilterConfig(), compiled=compiled)
    x = np.zeros(model.n_x)
    x[:3] = [0.0, 0.0, 1.2]
    x[3] = 1.7e308  # finite, but the path overflows to inf within the horizon
    d = flt(x, model.u_max * 0.5)
    assert d.status is FilterStatus.NONFINITE
    assert not d.status.cleared
    assert np.array_equal(d.u_safe, model.hover_input())


@pytest.mark.parametrize("compiled", [True, False])
def test_sensitivities_that_are_not_finite_are_nonfinite(compiled: bool) -> None:
    model = _RootModel()
    flt = SafetyFilter(model, LAB, FilterConfig(), compiled=compiled)
    x = np.zeros(6)
    x[:3] = [2.0, 0.0, 1.2]
    x[3] = 2.0
    # full forward at the fitted limit: the path is finite and runs into the far wall; the
    # sensitivity's perturbed input lies past the limit, where the model gives NaN
    d = flt(x, np.array([2.0, 0.0, 0.0]))
    assert d.status is FilterStatus.NONFINITE
    # inside its range the same model is filtered as usual
    d2 = flt(x, np.array([1.0, 0.0, 0.0]))
    assert d2.status.cleared


def test_the_fallback_search_skips_candidates_whose_path_is_not_finite() -> None:
    model = _RootModel()
    flt = SafetyFilter(model, LAB, FilterConfig(), compiled=False)
    x = np.zeros(6)
    x[:3] = [0.0, 0.0, 1.2]
    rho = flt.config.clearance_m
    assert flt._clear(x, np.array([0.5, 0.0, 0.0]), 0.0, rho)
    # past the model's limit the path is NaN from the first step: not clear
    assert not flt._clear(x, np.array([2.5, 0.0, 0.0]), 0.0, rho)


def test_all_finite_is_exact_past_an_overflowing_sum() -> None:
    """The tick's fast finiteness check (one sum) is exact: a NaN or an inf anywhere is
    caught, and finite numbers whose sum overflows are still finite (as the drivers' copy)."""
    from avoidance.finite import all_finite
    from drivers.types import all_finite as drivers_all_finite

    for check in (all_finite, drivers_all_finite):
        assert check(np.array([1.0, -2.0, 3.0]))
        assert check(np.array([1e308, 1e308, 1e308]))  # the sum is inf, every number finite
        assert not check(np.array([1.0, np.nan, 3.0]))
        assert not check(np.array([np.inf, -np.inf]))  # the sum is NaN
        assert not check(np.array([1e308, np.inf]))
