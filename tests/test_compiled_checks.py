"""The compiled shortcuts of a filter call against the Python they replace, to the bit.

Three parts of a call were moved into compiled code for speed (large geometry, long horizons:
issue 12 point 5): the RK4 integration compiled for the model's state size with its dynamics
kernel inlined, the collision check of one input (SafetyFilter._clear, with the fallback
search's kernel), and the scaled start's bisection of a family of inputs (and its galloping
search from the last answer, against `search.family_last_clear`). Each must answer
exactly what the Python form answers; these tests compare them on states where both answers
occur, in the large world where the speed matters and in the lab. And one piece of work is
not repeated: the scaled start's own iteration, where it would start from where the call's
first one did (its result is reused: the same decisions as running it again).
"""

from __future__ import annotations

import numpy as np
import pytest

from avoidance import FilterConfig, SafetyFilter, VelocityModel, lab, make_model, search
from avoidance.dynamics import ardrone_f, integrators_for, velocity_f
from avoidance.filter import FIRST_INTERVAL_SLACK_M
from avoidance.models import VelocityParams
from groundstation.worlds import load_world


def _python_clear(
    flt: SafetyFilter, x: np.ndarray, u: np.ndarray, psi: float, slack: float = 0.0
) -> bool:
    """The check as the Python code makes it: the whole path predicted, then first_contact
    (slack: that much more clearance)."""
    return flt._path_clear(flt.predict(x, u, psi).positions, flt.config.clearance_m + slack)


def _apex_filter(config: FilterConfig | None = None) -> SafetyFilter:
    model = VelocityModel(VelocityParams(max_speed_xy_m_s=7.0))
    return SafetyFilter(model, load_world("apex-30"), config or FilterConfig(tau_s=3.5))


def _apex_states(n: int, seed: int):  # type: ignore[no-untyped-def]
    """States inside the apex-30 fence heading north at up to 7 m/s, inputs and headings."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        x = np.zeros(6)
        x[0:3] = [rng.uniform(-3.0, 3.0), rng.uniform(5.0, 27.0), rng.uniform(1.0, 4.0)]
        x[3:5] = rng.uniform(-2.0, 7.0, 2)
        u = rng.uniform(-7.0, 7.0, 3) * [1, 1, 1 / 7]
        yield x, u, float(rng.choice([0.0, np.pi / 2, rng.uniform(-np.pi, np.pi)]))


@pytest.mark.parametrize(
    "config",
    [
        FilterConfig(tau_s=3.5),
        FilterConfig(tau_s=3.5, path_segments=5),
        FilterConfig(tau_s=3.5, collision="offset", path_segments=None),
    ],
    ids=["swept", "swept-five-segments", "offset"],
)
def test_the_compiled_clear_check_answers_as_the_python_one(config: FilterConfig) -> None:
    flt = _apex_filter(config)
    assert flt._search_kernel is not None
    answers = []
    for x, u, psi in _apex_states(300, seed=3):
        flt._horizon_for(x)
        fast = flt._clear(x, u, psi, flt.config.clearance_m)
        assert fast == _python_clear(flt, x, u, psi), (x, u, psi)
        answers.append(fast)
    assert 30 < sum(answers) < 270  # both answers occur often


def test_a_path_that_is_not_finite_is_never_clear_to_the_compiled_check() -> None:
    flt = _apex_filter()
    x = np.array([0.0, 10.0, 2.0, np.nan, 1.0, 0.0])
    u = np.array([1.0, 0.0, 0.0])
    assert not _python_clear(flt, x, u, 0.0)
    assert not flt._clear(x, u, 0.0, flt.config.clearance_m)


def _python_bisect(
    flt: SafetyFilter, x: np.ndarray, psi: float, base: np.ndarray, span: np.ndarray, lo: float
) -> tuple[bool, float]:
    """The scaled start's bisection as the filter's docs state it: halvings of [lo, 1]; where
    none above lo is clear, as many halvings again of [lo, the last one tried], each with
    FIRST_INTERVAL_SLACK_M more clearance."""
    if not _python_clear(flt, x, base + lo * span, psi):
        return False, lo
    start, hi = lo, 1.0
    for slack in (0.0, FIRST_INTERVAL_SLACK_M):
        for _ in range(flt.config.scaled_start_steps):
            mid = 0.5 * (lo + hi)
            if _python_clear(flt, x, base + mid * span, psi, slack):
                lo = mid
            else:
                hi = mid
        if lo != start:
            break
    return True, lo


def test_the_compiled_bisection_finds_the_python_ones_input() -> None:
    flt = _apex_filter()
    assert flt.config.scaled_start_steps > 0
    found, refused, fine = 0, 0, 0
    first_interval = 0.5**flt.config.scaled_start_steps
    for x, u, psi in _apex_states(120, seed=5):
        flt._horizon_for(x)
        rng = np.random.default_rng(int(abs(x[1]) * 1000))
        base = flt._hover if rng.random() < 0.7 else rng.uniform(-1.0, 1.0, 3) * [1, 1, 0.2]
        lo = 0.0 if rng.random() < 0.5 else float(rng.uniform(0.0, 0.9))
        span = np.clip(u, flt.model.u_min, flt.model.u_max) - base
        want = _python_bisect(flt, x, psi, base, span, lo)
        got = flt._bisect_compiled(x, psi, base, span, lo, False, flt.config.clearance_m)
        assert got == want, (x, u, psi, base, lo)
        if want[0]:
            found += want[1] > lo
            fine += lo < want[1] < lo + first_interval * (1.0 - lo)  # from the first interval's
            # told that the base is clear, it skips that check and finds the same input
            assert (
                flt._bisect_compiled(x, psi, base, span, lo, True, flt.config.clearance_m) == want
            )
        else:
            refused += 1
    assert found > 10 and refused > 5 and fine > 0, (found, refused, fine)


def _count_checks(threshold: float) -> tuple[list[int], object]:
    calls: list[int] = []

    def clear(s: float) -> bool:
        calls.append(1)
        return s < threshold

    return calls, clear


@pytest.mark.parametrize("lo", [0.0, 0.3])
def test_the_galloping_search_finds_the_bisections_s_from_any_guess(lo: float) -> None:
    """search.family_last_clear on a family whose clear inputs are one interval [lo, t):
    from every guess, the bisection's s to the bit, and in 2 checks (not 5) where the guess
    is the answer; a guess far off costs no more than about twice the bisection's checks.
    Where t is within the first of the grid's 32 intervals, that interval's own grid (told
    a check for it: the filter's keeps FIRST_INTERVAL_SLACK_M more clearance; here the same):
    an s above lo wherever one of its points is clear, in 3 checks where the guess is the
    answer; not told one, lo."""
    steps = 5
    width = (1.0 - lo) / 32
    thresholds = [*np.linspace(lo + 1e-6, 1.2, 97), *np.linspace(lo + 1e-6, lo + width, 41)]
    for threshold in thresholds:
        calls, clear = _count_checks(float(threshold))
        want = search.family_last_clear(clear, lo, steps, -1.0, clear)  # the bisection
        fine = threshold <= lo + width
        assert len(calls) == (2 * steps if fine else steps)
        # the answer is the largest grid point below the threshold, on the fine grid near lo
        cell = width / 32 if fine else width
        assert want < threshold and want + cell * (1 + 1e-9) >= min(threshold, lo + 32 * width)
        coarse = [lo + k * width for k in range(33)]
        grid = sorted({want} | set(coarse) | {lo + k * width / 32 for k in range(33)})
        for guess in [*grid, -0.5, 2.0]:
            calls, clear = _count_checks(float(threshold))
            got = search.family_last_clear(clear, lo, steps, guess, clear)
            assert got == want, (threshold, guess)
            assert len(calls) <= 2 * (2 * steps + 1)
            if not fine:
                assert len(calls) <= 2 * steps + 1
            if guess == want and want < lo + 31 * width:
                assert len(calls) <= (3 if fine else 2), (threshold, guess, len(calls))
        calls, clear = _count_checks(float(threshold))
        alone = search.family_last_clear(clear, lo, steps, -1.0)  # no check for the interval
        assert alone == (lo if fine else want) and len(calls) == steps


def test_the_compiled_galloping_search_answers_as_the_python_one() -> None:
    """The compiled search from a guess (fastloop's bisect) against search.family_last_clear
    with the Python check on the apex's states: the same s to the bit; and the bisection's s
    wherever the family's clear inputs are one interval (most of them)."""
    flt = _apex_filter()
    rho = flt.config.clearance_m
    same_as_bisection = tried = 0
    for x, u, psi in _apex_states(80, seed=11):
        flt._horizon_for(x)
        rng = np.random.default_rng(int(abs(x[1]) * 1000))
        base = flt._hover
        span = np.clip(u, flt.model.u_min, flt.model.u_max) - base
        lo = 0.0 if rng.random() < 0.6 else float(rng.uniform(0.0, 0.5))
        if not _python_clear(flt, x, base + lo * span, psi):
            assert flt._bisect_compiled(x, psi, base, span, lo, False, rho, 0.5) == (False, lo)
            continue
        bisected = flt._bisect_compiled(x, psi, base, span, lo, True, rho)
        for guess in (float(rng.uniform(lo, 1.0)), bisected[1]):
            want = search.family_last_clear(
                lambda s, b=base, d=span, x=x, psi=psi: _python_clear(flt, x, b + s * d, psi),
                lo,
                flt.config.scaled_start_steps,
                guess,
                lambda s, b=base, d=span, x=x, psi=psi: _python_clear(
                    flt, x, b + s * d, psi, FIRST_INTERVAL_SLACK_M
                ),
            )
            got = flt._bisect_compiled(x, psi, base, span, lo, True, rho, guess)
            assert got == (True, want), (x, u, psi, lo, guess)
            assert _python_clear(flt, x, base + got[1] * span, psi)
            tried += 1
            same_as_bisection += got[1] == bisected[1]
    assert tried > 60 and same_as_bisection > 0.9 * tried


@pytest.mark.parametrize(("kernel", "n_x"), [(velocity_f, 6), (ardrone_f, 12)])
def test_rk4_compiled_for_the_state_size_is_the_generic_integration_to_the_bit(
    kernel: object, n_x: int
) -> None:
    model = make_model("velocity" if n_x == 6 else "ardrone")
    sized, generic = integrators_for(kernel, n_x), integrators_for(kernel)
    assert sized is not generic and sized.tag != generic.tag
    rng = np.random.default_rng(11)
    for _ in range(20):
        x = rng.uniform(-1.0, 1.0, n_x) * (3.0 if n_x == 6 else 0.3)
        u = rng.uniform(model.u_min, model.u_max)
        for name in ("path", "sensitivity", "advance"):
            args = (x, u, model._params, 0.025, 60)
            if name == "sensitivity":
                args = (*args, model._difference_steps())
            a, b = getattr(sized, name)(*args), getattr(generic, name)(*args)
            if name == "advance":  # one state, not a tuple of arrays
                a, b = (a,), (b,)
            for got, want in zip(a, b, strict=True):
                np.testing.assert_array_equal(got, want)


def test_a_state_of_the_wrong_size_is_refused_by_the_sized_integration() -> None:
    sized = integrators_for(velocity_f, 6)
    model = make_model("velocity")
    with pytest.raises(ValueError, match="number of states"):
        sized.path(np.zeros(5), np.zeros(3), model._params, 0.025, 10)


def test_the_lab_filter_uses_the_sized_integration() -> None:
    flt = SafetyFilter(make_model("ardrone"), lab())
    assert type(flt.model).integrators.tag.endswith("_n12")


class _NoReuse(SafetyFilter):
    """The filter that always runs the scaled start's own iteration (the reference of the
    reuse): the call's first iteration is forgotten before each scaled start."""

    def _scaled_start(self, *args):  # type: ignore[no-untyped-def]
        self._iterated = None
        return super()._scaled_start(*args)


def test_the_scaled_starts_reused_iteration_answers_as_running_it_again() -> None:
    """Where the families' answer is the input the call's iteration started from (the last
    tick's answer: parked at the apex), the scaled start's own iteration is that iteration
    again, and its result is reused. Over a real ArduCopter flight's states every decision
    (input, status, iterations, path) is the same as with the iteration run again, and the
    reuse saved most of the second iterations."""
    from groundstation.bench import ARDUCOPTER_TICKS_FIRST_INTERVAL, arducopter_ticks

    model = VelocityModel(VelocityParams(max_speed_xy_m_s=7.0))
    config = FilterConfig(tau_s=3.5)
    world = load_world("apex-30")
    fast, ref = SafetyFilter(model, world, config), _NoReuse(model, world, config)
    runs = {"fast": 0, "ref": 0}

    def counted(flt: SafetyFilter, key: str) -> None:
        inner = flt._iterate_compiled

        def run(*a, **k):  # type: ignore[no-untyped-def]
            runs[key] += 1
            return inner(*a, **k)

        flt._iterate_compiled = run  # type: ignore[method-assign]

    counted(fast, "fast")
    counted(ref, "ref")
    for x, u, psi in arducopter_ticks(ARDUCOPTER_TICKS_FIRST_INTERVAL)[::2]:
        a, b = fast(x, u, psi), ref(x, u, psi)
        assert a.u_safe.tolist() == b.u_safe.tolist()
        assert (a.status, a.iterations, a.searched, a.smoothed) == (
            b.status,
            b.iterations,
            b.searched,
            b.smoothed,
        )
        assert a.safe_path.tobytes() == b.safe_path.tobytes()
    assert runs["ref"] - runs["fast"] > 0.2 * 625, runs
