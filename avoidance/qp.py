"""The small exact QP of eq. 3.12: minimize du^T R du subject to A du >= b.

An incremental LP-type algorithm (section 3.3.2; the shape of RVO2-3D's linearProgram3, here for
the minimum-norm point): constraints are taken one at a time; while the current optimum
satisfies the next one it stays, otherwise the new optimum lies on that constraint's plane, and
the same problem one dimension lower is solved there over the earlier constraints. In the
R-metric (z = L^T du with R = L L^T) the objective is |z|^2, so the recursion is exact.

When no input satisfies every constraint, the solver returns the input that minimizes the largest
violation of the soft constraints (those with a positive weight) while the hard ones (the input
bounds, weight 0) still hold exactly; then, keeping the rows that cannot do better at that
violation, it minimizes the largest violation of the others (so one obstacle that cannot be
cleared does not leave the rest of the input slack). Each least violation is an exact linear
program in (z, t), solved by the same incremental scheme (Seidel's LP in a bounding ball, as
RVO2-3D's linearProgram3), and certified by two min-norm solves just above and below it, which
also give the min-norm input at that violation; bisection on the violation (27 solves) is the
fallback where the certificate fails. The LP made an infeasible solve 6x faster than bisection
alone (median 6 us against 36 us on the bench's infeasible AR.Drone calls).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
from numba import njit

from avoidance.errors import InvalidInputError
from avoidance.jit import compile_tagged, stable_uuids

FloatArray = np.ndarray
EPS = 1e-10


@njit(cache=True)
def _solve1(a, b, n):
    """min y^2 subject to a[j] y >= b[j], j < n; a is (k, 1)."""
    lo = -np.inf
    hi = np.inf
    for j in range(n):
        aj = a[j, 0]
        bj = b[j]
        if abs(aj) < 1e-13:
            if bj > EPS:
                return np.zeros(1), False
        elif aj > 0.0:
            v = bj / aj
            if v > lo:
                lo = v
        else:
            v = bj / aj
            if v < hi:
                hi = v
    if lo > hi:
        if lo - hi > 1e-9:
            return np.zeros(1), False
        y = 0.5 * (lo + hi)
    elif lo > 0.0:
        y = lo
    elif hi < 0.0:
        y = hi
    else:
        y = 0.0
    out = np.empty(1)
    out[0] = y
    return out, True


@njit(cache=True)
def _in_plane(a, b, i, nn, e, ap, bp):
    """Plane i of a z >= b (|a_i|^2 = nn): fills e (d, d-1) with an orthonormal basis of the
    plane, from the Householder reflection that maps its normal onto an axis, and ap, bp with
    rows j < i in the plane's coordinates (z = z0 + e y); returns z0, the plane's point nearest
    the origin. Shared by the QP's and the LP's levels."""
    d = a.shape[1]
    ai = a[i]
    inv_norm = 1.0 / math.sqrt(nn)
    jmax = 0
    for c in range(d):
        if abs(ai[c]) > abs(ai[jmax]):
            jmax = c
    sg = 1.0 if ai[jmax] >= 0.0 else -1.0
    w = ai * inv_norm
    w[jmax] += sg
    ww = 0.0
    for c in range(d):
        ww += w[c] * w[c]
    col = 0
    for c in range(d):
        if c == jmax:
            continue
        for r in range(d):
            e[r, col] = (1.0 if r == c else 0.0) - 2.0 * w[r] * w[c] / ww
        col += 1
    z0 = ai * (b[i] / nn)
    for j in range(i):
        for c in range(d - 1):
            acc = 0.0
            for r in range(d):
                acc += a[j, r] * e[r, c]
            ap[j, c] = acc
        acc = 0.0
        for r in range(d):
            acc += a[j, r] * z0[r]
        bp[j] = b[j] - acc
    return z0


@njit(cache=True)
def _lift(z0, e, y, z):
    """z = z0 + e y: a lower level's answer back in the plane's space."""
    d = z.shape[0]
    for r in range(d):
        acc = z0[r]
        for c in range(d - 1):
            acc += e[r, c] * y[c]
        z[r] = acc


def _make_level(lower: Any, dim: int) -> Any:
    """The solver of dimension dim, one above `lower` (its closure named for dim: see
    avoidance.jit)."""

    def solve(a, b, n):
        d = a.shape[1]
        z = np.zeros(d)
        e = np.empty((d, d - 1))
        ap = np.empty((n, d - 1))
        bp = np.empty(n)
        for i in range(n):
            ai = a[i]
            s = 0.0
            for c in range(d):
                s += ai[c] * z[c]
            if s >= b[i] - EPS:
                continue
            nn = 0.0
            for c in range(d):
                nn += ai[c] * ai[c]
            if nn < 1e-26:
                return z, False
            z0 = _in_plane(a, b, i, nn, e, ap, bp)
            y, ok = lower(ap, bp, i)
            if not ok:
                return z, False
            _lift(z0, e, y, z)
        return z, True

    return compile_tagged(solve, f"dim{dim}", "qp")


stable_uuids("qp", _solve1, _in_plane, _lift)
_solve2 = _make_level(_solve1, 2)
_solve3 = _make_level(_solve2, 3)
_solve4 = _make_level(_solve3, 4)
MAX_DIM = 4


@njit(cache=True)
def _solve_any(a, b, n):
    d = a.shape[1]
    if d == 1:
        return _solve1(a, b, n)
    if d == 2:
        return _solve2(a, b, n)
    if d == 3:
        return _solve3(a, b, n)
    return _solve4(a, b, n)


@njit(cache=True)
def solve_z(a, b, soft, tolerance):
    """min |z|^2 s.t. a z >= b (rows normalized here). Returns (z, feasible, max_violation).

    soft[i] > 0 marks a constraint that may be relaxed by t soft[i] (violation t in the units of
    b) when the problem is infeasible; soft[i] = 0 marks a hard one. When it is, the answer is
    the min-norm z whose violations are within `tolerance` of the least ones (0: the least
    exactly): a row that no input can do much for (the path's next tenth of a second) then
    no longer drives the answer to a corner of the bounds for the last fraction of a
    millimetre.
    """
    k, d = a.shape
    an = np.empty((k, d))
    bn = np.empty(k)
    wn = np.empty(k)
    key = np.empty(k)
    for i in range(k):
        nn = 0.0
        for c in range(d):
            nn += a[i, c] * a[i, c]
        nn = math.sqrt(nn)
        key[i] = -b[i] / nn if nn >= 1e-13 else -np.inf
    # the most violated constraints first: the optimum usually lies on them, and the later
    # ones then hold without a lower-dimensional solve (2 to 4 times faster than given order)
    order = np.argsort(key, kind="mergesort")
    for j in range(k):
        i = order[j]
        nn = 0.0
        for c in range(d):
            nn += a[i, c] * a[i, c]
        nn = math.sqrt(nn)
        if nn < 1e-13:
            an[j] = 0.0
            bn[j] = b[i]
            wn[j] = soft[i]
        else:
            an[j] = a[i] / nn
            bn[j] = b[i] / nn
            wn[j] = soft[i] / nn
    z, ok = _solve_any(an, bn, k)
    if ok:
        return z, True, 0.0
    # the least largest violation t: the hard constraints alone are assumed feasible with
    # z = 0 inside them, so t_hi = max soft violation at z = 0 is always feasible
    t_hi = 0.0
    for i in range(k):
        if soft[i] > 0.0 and b[i] / soft[i] > t_hi:
            t_hi = b[i] / soft[i]
    if not _relaxed(an, bn, wn, np.zeros(k, dtype=np.bool_), 0.0, t_hi)[1]:
        return np.zeros(d), False, np.inf  # the hard constraints themselves exclude z = 0
    crit = np.zeros(k, dtype=np.bool_)
    z, t_hi = _least(an, bn, wn, crit, 0.0, t_hi)
    # Second stage: the rows that cannot do better than t_hi keep that relaxation; the others
    # are relaxed by the smallest t2 that is still feasible, so that everything that can be
    # improved is (a lexicographic least violation: brake as hard as possible even when one
    # obstacle cannot be cleared).
    tight = (1.0 - 1e-6) * t_hi - 1e-9
    bt = np.empty(k)
    any_free = False
    for j in range(k):
        if wn[j] <= 0.0:
            continue
        # z meets every row at t_hi; if it meets row j at the tighter level too, it is itself
        # the proof that row j can do better: no solve needed (most rows are slack at z)
        s = 0.0
        for c in range(d):
            s += an[j, c] * z[c]
        if s >= bn[j] - tight * wn[j]:
            any_free = True
            continue
        for i in range(k):
            bt[i] = bn[i] - t_hi * wn[i]
        bt[j] = bn[j] - tight * wn[j]
        _, okj = _solve_any(an, bt, k)
        if okj:
            any_free = True
        else:
            crit[j] = True
    t2 = t_hi
    if any_free:
        z, t2 = _least(an, bn, wn, crit, t_hi, t_hi)
    if tolerance > 0.0:
        zt, okt = _relaxed(an, bn, wn, crit, t_hi + tolerance, t2 + tolerance)
        if okt:  # (a superset of a feasible set: only rounding could say otherwise)
            z = zt
            worst = 0.0
            for j in range(k):
                if wn[j] > 0.0:
                    s = 0.0
                    for c in range(d):
                        s += an[j, c] * z[c]
                    worst = max(worst, (bn[j] - s) / wn[j])
            return z, False, worst
    return z, False, t_hi


BISECTION_TOL = 1e-8


@njit(cache=True)
def _relaxed(an, bn, wn, crit, t_crit, t):
    """The min-norm z with the soft rows relaxed by t (by t_crit where crit)."""
    k = len(bn)
    bt = np.empty(k)
    for i in range(k):
        bt[i] = bn[i] - (t_crit if crit[i] else t) * wn[i]
    return _solve_any(an, bt, k)


@njit(cache=True)
def _least(an, bn, wn, crit, t_crit, t_hi):
    """The least t in [0, t_hi] for which the rows relaxed by t (by t_crit where crit) are
    feasible, and the min-norm z there; t_hi must be feasible.

    The exact LP (least_relaxation) gives t; two solves certify it (feasible just above it,
    infeasible below it) and give the min-norm z. Where they do not (the LP's bounding ball
    too small, or rounding), bisection finds it (27 solves to BISECTION_TOL)."""
    big = 1.0 + t_hi
    for i in range(len(bn)):
        big = max(big, abs(bn[i]))
    t = least_relaxation(an, bn, wn, crit, t_crit, t_hi, 1e3 * big)
    if t == t:  # not NaN: the LP found one
        above = t + 1e-10 * max(1.0, t)
        z, ok = _relaxed(an, bn, wn, crit, t_crit, above)
        if ok:
            below = t - 1e-6 * max(1.0, t)
            if below <= 0.0 or not _relaxed(an, bn, wn, crit, t_crit, below)[1]:
                return z, above
    z, _ = _relaxed(an, bn, wn, crit, t_crit, t_hi)
    return _bisect(an, bn, wn, crit, t_crit, t_hi, z)


@njit(cache=True)
def _bisect(an, bn, wn, crit, t_crit, t_hi, z):
    """The least t in [0, t_hi] for which the rows relaxed by t (by t_crit where crit) are
    feasible, with its solution, by bisection; (z, t_hi) must be feasible already."""
    t_lo = 0.0
    t_top = t_hi
    for _ in range(80):
        if t_top - t_lo <= BISECTION_TOL * max(1.0, t_top):
            break
        t = 0.5 * (t_lo + t_top)
        zt, okt = _relaxed(an, bn, wn, crit, t_crit, t)
        if okt:
            t_top = t
            z = zt
        else:
            t_lo = t
    return z, t_top


# The least relaxation as an exact linear program (Seidel's incremental LP, as RVO2-3D's
# linearProgram3 in its ball, one level per dimension): maximize c^T x subject to
# a x >= b and |x| <= radius. A constraint the current optimum violates is tight at the new
# one, so the same problem one dimension lower is solved in its plane (a ball there too).


@njit(cache=True)
def _lp1(a, b, n, c, radius):
    lo = -radius
    hi = radius
    for j in range(n):
        aj = a[j, 0]
        bj = b[j]
        if abs(aj) < 1e-13:
            if bj > EPS:
                return np.zeros(1), False
        elif aj > 0.0:
            v = bj / aj
            if v > lo:
                lo = v
        else:
            v = bj / aj
            if v < hi:
                hi = v
    out = np.empty(1)
    if lo > hi:
        if lo - hi > 1e-9:
            return np.zeros(1), False
        out[0] = 0.5 * (lo + hi)
    elif c[0] > 0.0:
        out[0] = hi
    elif c[0] < 0.0:
        out[0] = lo
    else:
        out[0] = min(max(0.0, lo), hi)
    return out, True


def _make_lp_level(lower: Any, dim: int) -> Any:
    """The LP of dimension dim, one above `lower` (named for dim: see avoidance.jit)."""

    def lp(a, b, n, c, radius):
        d = a.shape[1]
        cn = 0.0
        for r in range(d):
            cn += c[r] * c[r]
        cn = math.sqrt(cn)
        z = c * (radius / cn) if cn > 1e-13 else np.zeros(d)
        e = np.empty((d, d - 1))
        ap = np.empty((n, d - 1))
        bp = np.empty(n)
        cp = np.empty(d - 1)
        for i in range(n):
            ai = a[i]
            s = 0.0
            for r in range(d):
                s += ai[r] * z[r]
            if s >= b[i] - EPS:
                continue
            nn = 0.0
            for r in range(d):
                nn += ai[r] * ai[r]
            if nn < 1e-26:
                return z, False
            r2 = radius * radius - b[i] * b[i] / nn
            if r2 < 0.0:  # the plane misses the ball
                return z, False
            z0 = _in_plane(a, b, i, nn, e, ap, bp)
            for q in range(d - 1):
                acc = 0.0
                for r in range(d):
                    acc += c[r] * e[r, q]
                cp[q] = acc
            y, ok = lower(ap, bp, i, cp, math.sqrt(r2))
            if not ok:
                return z, False
            _lift(z0, e, y, z)
        return z, True

    return compile_tagged(lp, f"lp{dim}", "qp")


stable_uuids("qp", _lp1)
_lp2 = _make_lp_level(_lp1, 2)
_lp3 = _make_lp_level(_lp2, 3)
_lp4 = _make_lp_level(_lp3, 4)
_lp5 = _make_lp_level(_lp4, 5)


@njit(cache=True)
def least_relaxation(an, bn, wn, crit, t_crit, t_hi, radius):
    """min t s.t. an z + t wn >= bn (t_crit in place of t where crit), as the LP in (z, t)
    with t in [0, t_hi] and (z, t) in the ball |(z, t)| <= radius, which must be far larger
    than the answer. Returns t, or NaN when the LP failed or its ball was the bound (the
    caller then bisects). Rows of weight 0 are hard; the hard rows go first (they bound z),
    the others in the order given."""
    k, d = an.shape
    if d + 1 > 5:
        return np.nan
    rows = np.empty((k + 2, d + 1))
    rhs = np.empty(k + 2)
    n = 0
    for hard_pass in (True, False):
        for i in range(k):
            hard = crit[i] or wn[i] <= 0.0
            if hard != hard_pass:
                continue
            for r in range(d):
                rows[n, r] = an[i, r]
            rows[n, d] = 0.0 if hard else wn[i]
            rhs[n] = bn[i] - t_crit * wn[i] if crit[i] else bn[i]
            n += 1
    # 0 <= t <= t_hi
    rows[n] = 0.0
    rows[n, d] = 1.0
    rhs[n] = 0.0
    rows[n + 1] = 0.0
    rows[n + 1, d] = -1.0
    rhs[n + 1] = -t_hi
    n += 2
    c = np.zeros(d + 1)
    c[d] = -1.0
    if d == 1:
        x, ok = _lp2(rows, rhs, n, c, radius)
    elif d == 2:
        x, ok = _lp3(rows, rhs, n, c, radius)
    elif d == 3:
        x, ok = _lp4(rows, rhs, n, c, radius)
    else:
        x, ok = _lp5(rows, rhs, n, c, radius)
    if not ok:
        return np.nan
    nx = 0.0
    for r in range(d + 1):
        nx += x[r] * x[r]
    if math.sqrt(nx) > 0.999 * radius:
        return np.nan
    return max(0.0, x[d])


@njit(cache=True)
def solve_du(a, b, soft, t, tolerance):
    """solve_z in input space: rows a (k, m) of a du >= b, du = t z. Returns (du, feasible,
    max_violation)."""
    z, feasible, violation = solve_z(np.ascontiguousarray(a @ t), b, soft, tolerance)
    return t @ z, feasible, violation


class QPResult(NamedTuple):
    """du (m,): the solution; feasible: whether it meets every constraint (to 1e-9);
    max_violation: the largest violation of a soft constraint, in the units of b (0 if feasible).
    """

    du: FloatArray
    feasible: bool
    max_violation: float


class MinNormSolver:
    """Solves min du^T R du s.t. A du >= b for one fixed positive-definite R (m, m), m <= 4."""

    def __init__(self, weight: FloatArray) -> None:
        r = np.asarray(weight, dtype=float)
        if r.ndim != 2 or r.shape[0] != r.shape[1] or not 1 <= r.shape[0] <= MAX_DIM:
            raise InvalidInputError(f"weight R must be square, 1..{MAX_DIM} wide, got {r.shape}")
        try:
            chol = np.linalg.cholesky(r)
        except np.linalg.LinAlgError as exc:
            raise InvalidInputError("weight R must be symmetric positive definite") from exc
        self.weight = r
        # du = T z with T = L^-T, so that du^T R du = |z|^2 and a^T du = (T^T a)^T z
        self.transform = np.linalg.inv(chol).T.copy()
        self._zero_cache = np.zeros(64)

    def solve(
        self,
        a: FloatArray,
        b: FloatArray,
        soft: FloatArray | None = None,
        tolerance: float = 0.0,
    ) -> QPResult:
        """min du^T R du s.t. a du >= b; a (k, m), b (k,); soft (k,) marks the rows that may be
        relaxed when infeasible (None: all hard); tolerance: how far past the least violation
        the answer may go to be nearer (solve_z). Raises InvalidInputError on bad shapes or
        non-finite numbers; never returns NaN."""
        m = self.transform.shape[0]
        a_arr = np.asarray(a, dtype=float)
        if a_arr.ndim != 2 or a_arr.shape[1] != m:
            a_arr = a_arr.reshape(-1, m)
        b_arr = np.asarray(b, dtype=float)
        if b_arr.shape != (a_arr.shape[0],):
            raise InvalidInputError(f"A has {a_arr.shape[0]} rows but b has shape {b_arr.shape}")
        # a NaN or inf anywhere makes the sum non-finite (as would sums past 1e308)
        if not math.isfinite(float(a_arr.sum()) + float(b_arr.sum())):
            raise InvalidInputError("constraints are not finite")
        s = self._zeros(len(b_arr)) if soft is None else np.asarray(soft, dtype=float)
        du, feasible, violation = solve_du(a_arr, b_arr, s, self.transform, tolerance)
        return QPResult(du, feasible, violation)

    def _zeros(self, n: int) -> FloatArray:
        if len(self._zero_cache) < n:
            self._zero_cache = np.zeros(2 * n)
        return self._zero_cache[:n]


def box_constraints(lower: FloatArray, upper: FloatArray) -> tuple[FloatArray, FloatArray]:
    """lower <= du <= upper as rows of A du >= b: (2m, m), (2m,)."""
    m = len(lower)
    eye = np.eye(m)
    return np.vstack([eye, -eye]), np.concatenate([lower, -np.asarray(upper)])
