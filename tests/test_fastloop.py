"""The compiled iteration (avoidance.fastloop) against the Python loop it replaces.

Both are run on the same states, inputs, headings and warm starts; they must take the same
steps (status, solves, halfspaces) and give the same answer to within what the order of a sum
of three products changes (forward differences magnify a last-bit difference in an iterate to
about 1e-9 in a gradient; measured: at most 3e-9 in a CONSTRAINED answer). The thesis's
options (offset faces, the path's first and last point) run through the same compiled loop.
"""

from __future__ import annotations

import numpy as np
import pytest

from avoidance import (
    FilterConfig,
    FilterStatus,
    InvalidInputError,
    SafetyFilter,
    World,
    lab,
    linear_ardrone_model,
    make_model,
)

CONFIGS = {
    "best": FilterConfig(),
    "velocity-rows": FilterConfig(velocity_constraints=True),
    "clipped-after": FilterConfig(bounds_in_solve=False, deepest_point=False),
    "thesis": FilterConfig.thesis(),  # offset faces, the path's first and last point
    "offset-every-step": FilterConfig(collision="offset", path_segments=None),
    "swept-five-segments": FilterConfig(path_segments=5),
}


def _states(model_name: str, world: World, n: int, seed: int):  # type: ignore[no-untyped-def]
    """Random states near the lab's walls and obstacles (some inside the clearance), inputs
    and headings."""
    model = make_model(model_name)
    rng = np.random.default_rng(seed)
    for _ in range(n):
        x = np.zeros(model.n_x)
        x[0:3] = rng.uniform([-2.95, -1.95, 0.1], [2.95, 1.95, 2.4])
        x[3:6] = rng.uniform(-2.0, 2.0, 3) * [1, 1, 0.4]
        if model.n_x == 12:
            x[6:8] = rng.uniform(-0.2, 0.2, 2)
        u = rng.uniform(1.2 * model.u_min, 1.2 * model.u_max)
        psi = float(rng.choice([0.0, rng.uniform(-np.pi, np.pi)]))
        yield x, u, psi


@pytest.mark.parametrize("config_name", sorted(CONFIGS))
@pytest.mark.parametrize("model_name", ["ardrone", "velocity"])
def test_compiled_loop_takes_the_python_loops_steps(model_name: str, config_name: str) -> None:
    world = lab()
    cfg = CONFIGS[config_name]
    fast = SafetyFilter(make_model(model_name), world, cfg)
    ref = SafetyFilter(make_model(model_name), world, cfg, compiled=False)
    assert fast.compiled and not ref.compiled
    changed = 0
    for x, u, psi in _states(model_name, world, 120, seed=7):
        # the same warm start and last correction (smooth_step) for both: the reference's
        fast._warm = None if ref._warm is None else ref._warm.copy()
        fast._last_delta = None if ref._last_delta is None else ref._last_delta.copy()
        fast._last_u0 = None if ref._last_u0 is None else ref._last_u0.copy()
        a, b = fast(x, u, psi), ref(x, u, psi)
        assert a.status is b.status
        assert a.iterations == b.iterations
        assert a.searched == b.searched
        assert [c.kind for c in a.constraints] == [c.kind for c in b.constraints]
        # a FREE or CONSTRAINED answer is the same to rounding (measured: 3e-9 at most); an
        # INFEASIBLE one is a least violation (certified to 1e-10) scaled by the inverse of a
        # gradient that may all but vanish, and an UNRESOLVED one the tenth iterate of such
        # problems: they differ by more, and the halfspaces found at their iterates too; and
        # where several planes overlap the vehicle at once, the least-violation set is thin
        # and its min-norm point moves by up to 3e-3 between the loops (measured), though its
        # violation agrees to 1e-12
        exact = a.status in (FilterStatus.FREE, FilterStatus.CONSTRAINED)
        tol = 1e-7 if exact else 1e-3
        u_tol = 1e-2 if a.status is FilterStatus.INFEASIBLE else tol
        for ca, cb in zip(a.constraints, b.constraints, strict=True):
            assert ca.eval_time_s == cb.eval_time_s
            np.testing.assert_allclose(ca.normal, cb.normal, atol=10 * tol)
            np.testing.assert_allclose(ca.a, cb.a, atol=1e-6 if exact else 1e-4)
        np.testing.assert_allclose(a.u_safe, b.u_safe, atol=u_tol)
        np.testing.assert_allclose(a.nominal_path, b.nominal_path, atol=1e-12)
        np.testing.assert_allclose(a.safe_path, b.safe_path, atol=10 * u_tol)
        assert a.max_violation_m == pytest.approx(b.max_violation_m, abs=tol)
        changed += a.changed and not a.clipped
    assert changed > 20  # the states do reach the walls: the comparison is not of free flight


def test_the_compiled_loop_is_used_for_every_rk4_model() -> None:
    world = lab()
    assert SafetyFilter(make_model("ardrone"), world).compiled
    assert SafetyFilter(make_model("velocity"), world).compiled
    assert SafetyFilter(make_model("ardrone"), world, FilterConfig.thesis()).compiled
    # the linear model has only the Python loop
    assert not SafetyFilter(linear_ardrone_model(), world).compiled
    with pytest.raises(InvalidInputError, match="compiled iteration"):
        SafetyFilter(linear_ardrone_model(), world, compiled=True)


def test_compiled_loop_in_an_empty_world_leaves_the_input_alone() -> None:
    flt = SafetyFilter(make_model("ardrone"), World(np.zeros((0, 3, 3))))
    x = np.zeros(12)
    x[3] = 3.0
    d = flt(x, np.array([0.0, 0.3, 0.3]))
    assert flt.compiled and not d.changed and d.iterations == 0


@pytest.mark.parametrize("model_name", ["ardrone", "velocity"])
def test_a_box_for_bounds_is_kept_by_both_loops(model_name: str) -> None:
    # the easing's nearest input within a step (SafetyFilter._nearest_within) runs the
    # iteration with a box inside the input limits as its bounds: both loops keep it, and
    # agree on what they find in it
    world = lab()
    fast = SafetyFilter(make_model(model_name), world)
    ref = SafetyFilter(make_model(model_name), world, compiled=False)
    model = fast.model
    span = model.u_max - model.u_min
    rng = np.random.default_rng(3)
    solved = 0
    for x, u, psi in _states(model_name, world, 80, seed=11):
        xa = model.check_state(x)
        xh, p0, rot = fast._heading_state(xa, psi)
        center = rng.uniform(model.u_min, model.u_max)
        lo = np.maximum(center - 0.1 * span, model.u_min)
        hi = np.minimum(center + 0.1 * span, model.u_max)
        start = np.clip(u, lo, hi)
        level = psi == 0.0
        a = fast._iterate_compiled(xh, p0, rot, level, start, [], None, fast._hover, (lo, hi))
        b = ref._iterate(xh, p0, rot, level, start, [], None, ref._hover, (lo, hi))
        assert a.iterations == b.iterations and a.feasible == b.feasible
        for r in (a, b):
            v = start + r.du
            assert np.all(v >= lo - 1e-9) and np.all(v <= hi + 1e-9)
        if a.feasible and a.iterations:
            np.testing.assert_allclose(a.du, b.du, atol=1e-7)
            solved += 1
    assert solved > 5  # some boxes did need a solve: the comparison is not of free paths
