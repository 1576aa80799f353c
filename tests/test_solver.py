"""The small QP (eq. 3.11-3.12) against its closed form and two independent solvers."""

from __future__ import annotations

import daqp
import numpy as np
import pytest
import quadprog
from hypothesis import given
from hypothesis import strategies as st
from scipy.optimize import linprog

from avoidance.errors import InvalidInputError
from avoidance.qp import MinNormSolver, _bisect, _least, _relaxed, box_constraints, least_relaxation


def _spd(rng: np.random.Generator, m: int) -> np.ndarray:
    q = rng.normal(size=(m, m))
    return q @ q.T + 0.3 * np.eye(m)


@pytest.mark.parametrize("seed", range(20))
def test_one_constraint_matches_closed_form_eq_3_11(seed: int) -> None:
    rng = np.random.default_rng(seed)
    r = _spd(rng, 3)
    a = rng.normal(size=3)
    b = abs(rng.normal()) + 0.1  # a collision: the constraint is violated at du = 0
    res = MinNormSolver(r).solve(a[None, :], np.array([b]))
    r_inv = np.linalg.inv(r)
    expected = b * r_inv @ a / (a @ r_inv @ a)
    assert res.feasible
    np.testing.assert_allclose(res.du, expected, atol=1e-10)


def test_satisfied_constraint_leaves_input_unchanged() -> None:
    res = MinNormSolver(np.eye(3)).solve(np.array([[1.0, 0.0, 0.0]]), np.array([-0.5]))
    assert res.feasible
    assert np.all(res.du == 0.0)


def _quadprog(r: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    try:
        return np.asarray(quadprog.solve_qp(r, np.zeros(len(r)), a.T.copy(), b, 0)[0])
    except ValueError:  # "constraints are inconsistent, no solution"
        return None


def _daqp(r: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    m = len(r)
    big = 1e30
    x, _, exitflag, _ = daqp.solve(
        np.ascontiguousarray(r),
        np.zeros(m),
        np.ascontiguousarray(a),
        np.full(len(b), big),
        np.ascontiguousarray(b, dtype=float),
        np.zeros(len(b), dtype=np.intc),
    )
    return None if exitflag < 0 else np.asarray(x)


def _least_violation(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """min t s.t. a du + t >= b, lo <= du <= hi (an LP, independent of our bisection)."""
    m = a.shape[1]
    c = np.zeros(m + 1)
    c[-1] = 1.0
    a_ub = -np.hstack([a, np.ones((len(b), 1))])
    bounds = [(lo[i], hi[i]) for i in range(m)] + [(0.0, None)]
    res = linprog(c, A_ub=a_ub, b_ub=-b, bounds=bounds, method="highs")
    assert res.status == 0
    return float(res.x[-1])


instances = st.tuples(
    st.integers(min_value=0, max_value=2**31 - 1),
    st.integers(min_value=1, max_value=4),  # dimension of the input
    st.integers(min_value=1, max_value=14),  # number of collision constraints
    st.floats(min_value=0.05, max_value=2.0),  # size of the input box
)


@given(instances)
def test_random_instances_agree_with_quadprog_and_daqp(inst: tuple[int, int, int, float]) -> None:
    seed, m, k, box = inst
    rng = np.random.default_rng(seed)
    r = _spd(rng, m)
    a = rng.normal(size=(k, m))
    b = rng.normal(size=k) * 0.5
    lo = -box * rng.uniform(0.2, 1.0, m)
    hi = box * rng.uniform(0.2, 1.0, m)
    ab, bb = box_constraints(lo, hi)
    a_all = np.vstack([ab, a])
    b_all = np.concatenate([bb, b])
    soft = np.concatenate([np.zeros(len(bb)), np.ones(k)])
    ours = MinNormSolver(r).solve(a_all, b_all, soft)
    qp = _quadprog(r, a_all, b_all)
    dq = _daqp(r, a_all, b_all)
    assert np.all(np.isfinite(ours.du))
    # the bounds always hold, feasible or not
    assert np.all(ours.du >= lo - 1e-9) and np.all(ours.du <= hi + 1e-9)
    if qp is not None:
        assert ours.feasible
        np.testing.assert_allclose(ours.du, qp, atol=1e-6)
        if dq is not None:
            np.testing.assert_allclose(ours.du, dq, atol=1e-6)
    else:
        assert not ours.feasible
        best = _least_violation(a, b, lo, hi)
        assert best > 0
        achieved = float(np.max(b - a @ ours.du))
        assert ours.max_violation == pytest.approx(best, rel=1e-5, abs=1e-7)
        assert achieved == pytest.approx(best, rel=1e-5, abs=1e-7)


def test_parallel_and_duplicate_constraints() -> None:
    a = np.array([[1.0, 0.0], [1.0, 0.0], [2.0, 0.0], [0.0, 1.0]])
    b = np.array([0.5, 0.5, 1.0, -1.0])
    res = MinNormSolver(np.eye(2)).solve(a, b)
    assert res.feasible
    np.testing.assert_allclose(res.du, [0.5, 0.0], atol=1e-12)


def test_opposite_constraints_are_infeasible_with_least_violation() -> None:
    # du_0 >= 1 and du_0 <= -1: the best is du_0 = 0, both violated by 1
    a = np.array([[1.0, 0.0], [-1.0, 0.0]])
    b = np.array([1.0, 1.0])
    res = MinNormSolver(np.eye(2)).solve(a, b, np.ones(2))
    assert not res.feasible
    assert res.max_violation == pytest.approx(1.0, abs=1e-6)
    np.testing.assert_allclose(res.du, [0.0, 0.0], atol=1e-6)


def test_zero_row_never_gives_nan() -> None:
    res = MinNormSolver(np.eye(3)).solve(np.zeros((1, 3)), np.array([1.0]), np.ones(1))
    assert not res.feasible
    assert np.all(np.isfinite(res.du))
    ok = MinNormSolver(np.eye(3)).solve(np.zeros((1, 3)), np.array([-1.0]))
    assert ok.feasible and np.all(ok.du == 0)


def test_bad_weight_and_constraints_are_named_errors() -> None:
    with pytest.raises(InvalidInputError, match="positive definite"):
        MinNormSolver(-np.eye(3))
    with pytest.raises(InvalidInputError, match="square"):
        MinNormSolver(np.ones((2, 3)))
    with pytest.raises(InvalidInputError, match="not finite"):
        MinNormSolver(np.eye(2)).solve(np.array([[np.nan, 1.0]]), np.array([1.0]))


def _weighted_least(
    a: np.ndarray, b: np.ndarray, w: np.ndarray, crit: np.ndarray, t_crit: float
) -> float:
    """min t s.t. a z + t w >= b (t_crit w where crit, w = 0 hard), by scipy's HiGHS."""
    d = a.shape[1]
    wt = np.where(crit, 0.0, w)
    bt = np.where(crit, b - t_crit * w, b)
    c = np.zeros(d + 1)
    c[-1] = 1.0
    res = linprog(
        c,
        A_ub=-np.hstack([a, wt[:, None]]),
        b_ub=-bt,
        bounds=[(None, None)] * d + [(0.0, None)],
        method="highs",
    )
    assert res.status == 0
    return float(res.x[-1])


@given(
    st.integers(min_value=0, max_value=2**31 - 1),
    st.integers(min_value=1, max_value=4),
    st.integers(min_value=1, max_value=30),
    st.booleans(),
)
def test_least_relaxation_lp_is_the_linear_programs_optimum(
    seed: int, d: int, k: int, with_crit: bool
) -> None:
    """The exact LP of the least violation (weighted rows, hard box rows, rows held at an
    earlier stage's level) against HiGHS, and the certified answer against bisection."""
    rng = np.random.default_rng(seed)
    box = rng.uniform(0.1, 3.0, d)
    hard_a = np.vstack([np.eye(d), -np.eye(d)])
    hard_b = -np.concatenate([box, box])
    soft_a = rng.normal(size=(k, d))
    soft_a /= np.linalg.norm(soft_a, axis=1, keepdims=True)
    soft_b = rng.normal(size=k) + 0.5
    an = np.vstack([hard_a, soft_a])
    bn = np.concatenate([hard_b, soft_b])
    wn = np.concatenate([np.zeros(2 * d), rng.uniform(0.2, 5.0, k)])
    crit = np.zeros(len(bn), dtype=np.bool_)
    t_hi = float(max(0.0, (soft_b / wn[2 * d :]).max()))
    t_crit = 0.0
    if with_crit:
        # an earlier stage's level: its least violation, with one row held at it
        t_crit = _weighted_least(an, bn, wn, crit, 0.0)
        crit[2 * d + int(rng.integers(k))] = True
        t_crit = t_crit + 0.1
    best = _weighted_least(an, bn, wn, crit, t_crit)
    big = 1.0 + t_hi + np.abs(bn).max()
    got = least_relaxation(an, bn, wn, crit, t_crit, max(t_hi, t_crit), 1e3 * big)
    assert got == pytest.approx(best, rel=1e-7, abs=1e-9)
    # certified by the min-norm solves: the same answer as bisection, to its tolerance
    z, t = _least(an, bn, wn, crit, t_crit, max(t_hi, t_crit))
    z0, _ = _relaxed(an, bn, wn, crit, t_crit, max(t_hi, t_crit))
    zb, tb = _bisect(an, bn, wn, crit, t_crit, max(t_hi, t_crit), z0)
    assert t == pytest.approx(tb, rel=1e-7, abs=1e-8)
    np.testing.assert_allclose(z, zb, atol=1e-5)
    # every row holds at the level returned
    slack = an @ z + np.where(crit, t_crit, t) * wn - bn
    assert slack.min() >= -1e-8


def test_least_relaxation_refuses_a_ball_too_small() -> None:
    """The LP's bounding ball must hold the answer: where it does not, the LP says so (NaN)
    and the caller bisects; it never returns the ball's own optimum as the answer."""
    an = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    bn = np.array([5.0, 5.0, -10.0])  # z >= (5, 5): far outside a ball of radius 2
    wn = np.array([0.0, 1.0, 0.0])
    crit = np.zeros(3, dtype=np.bool_)
    assert np.isnan(least_relaxation(an, bn, wn, crit, 0.0, 5.0, 2.0))
    assert least_relaxation(an, bn, wn, crit, 0.0, 5.0, 1e3) == pytest.approx(0.0, abs=1e-12)


def test_a_tolerance_takes_the_nearest_input_near_the_least_violation() -> None:
    # a row the input can hardly move (1 mm per unit: where the path touches in the next tenth
    # of a second) and the bounds |du| <= 1: no input meets it
    a = np.vstack([[0.001, 0.0], box_constraints(-np.ones(2), np.ones(2))[0]])
    b = np.concatenate([[0.01], box_constraints(-np.ones(2), np.ones(2))[1]])
    soft = np.array([1.0, 0, 0, 0, 0])
    solver = MinNormSolver(np.eye(2))
    exact = solver.solve(a, b, soft)
    # the exact least violation buys its last 1 mm with the whole bound
    assert not exact.feasible
    assert exact.max_violation == pytest.approx(0.009, abs=1e-9)
    np.testing.assert_allclose(exact.du, [1.0, 0.0], atol=1e-9)
    # within 5 mm of it, the nearest input: none at all
    loose = solver.solve(a, b, soft, tolerance=0.005)
    assert not loose.feasible
    np.testing.assert_allclose(loose.du, [0.0, 0.0], atol=1e-12)
    assert loose.max_violation == pytest.approx(0.01, abs=1e-12)
    # a 0.5 mm tolerance: half the bound
    half = solver.solve(a, b, soft, tolerance=0.0005)
    np.testing.assert_allclose(half.du, [0.5, 0.0], atol=1e-6)  # (t certified to 1e-10)


@given(st.integers(0, 2**32 - 1), st.floats(1e-4, 0.05))
def test_a_tolerant_answer_is_nearer_and_within_its_tolerance(seed: int, tol: float) -> None:
    rng = np.random.default_rng(seed)
    m = int(rng.integers(1, 5))
    k = int(rng.integers(2, 8))
    r = _spd(rng, m)
    a = rng.normal(size=(k, m)) * rng.choice([1e-3, 1.0], size=(k, 1))
    b = rng.uniform(0.0, 1.0, k)
    box_a, box_b = box_constraints(-0.5 * np.ones(m), 0.5 * np.ones(m))
    a_all, b_all = np.vstack([a, box_a]), np.concatenate([b, box_b])
    soft = np.concatenate([np.ones(k), np.zeros(2 * m)])
    solver = MinNormSolver(r)
    exact = solver.solve(a_all, b_all, soft)
    loose = solver.solve(a_all, b_all, soft, tolerance=tol)
    assert exact.feasible == loose.feasible
    if exact.feasible:
        np.testing.assert_allclose(loose.du, exact.du, atol=1e-9)
        return
    # its violation is within the tolerance of the least, it keeps the bounds, and it is no
    # farther from the operator's input (in the R-metric) than the exact answer
    worst = float(np.max(b - a @ loose.du))
    assert worst <= exact.max_violation + tol + 1e-7
    assert loose.max_violation == pytest.approx(worst, abs=1e-7)
    assert np.all(np.abs(loose.du) <= 0.5 + 1e-9)
    assert loose.du @ r @ loose.du <= exact.du @ r @ exact.du + 1e-9
