"""The fallback search and the refinement: clear inputs found by trying, not by halfspaces.

When the halfspaces allow no input (their linearization is conservative in non-convex corners)
or the iterations run out, search() tries a grid of bounded inputs nearest the operator's
first and takes the first whose predicted path is clear (compiled in avoidance.fastloop for
the RK4 models, within SafetyFilter.search_budget_steps). refine() bisects toward the
operator's input from a clear answer (FilterConfig.refine_steps, off by default).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from avoidance.config import TOUCH_TOLERANCE_M
from avoidance.decision import Constraint
from avoidance.errors import NonFinitePathError
from avoidance.fastloop import GALLOP_MAX_BISECTIONS, exit_gap, exit_target
from avoidance.geometry import CHUNK

if TYPE_CHECKING:
    from avoidance.filter import SafetyFilter as SafetyFilterLike
    from avoidance.prediction import WorldPrediction

FloatArray = np.ndarray


def clear(
    self: SafetyFilterLike, x: FloatArray, u: FloatArray, heading_rad: float, rho: float
) -> bool:
    """Whether the predicted path of input u is clear (its sensitivities are not computed).

    For an RK4 model, in one compiled call: the fallback search's kernel with u as its only
    candidate, which integrates the path a chunk at a time and stops at the first contact
    (the same test as predict() then first_contact(), at a fraction of the cost: a path that
    collides is never finished, and no Python objects are made)."""
    if self._search_kernel is not None:
        self._horizon_for(x)
        # (a budget of 1 step: it is checked before the only candidate, which always runs)
        return (
            first_clear(self, x, heading_rad, np.array(u, dtype=float).reshape(1, -1), rho, 1) == 0
        )
    return self._path_clear(self.predict(x, u, heading_rad).positions, rho)


def path_check_args(self: SafetyFilterLike, rho: float) -> tuple[object, ...]:
    """What every compiled path check (fastloop's search, clear_one, bisect) takes after the
    inputs: the model's parameters, the step and the horizon set for this call, the world,
    the collision test and the sphere's radius (rho less the touch tolerance)."""
    return (
        self._params,
        self._step,
        self._n_steps,
        self._world_args,
        self.config.collision == "offset",
        self._sample_steps,
        rho - TOUCH_TOLERANCE_M,
    )


def first_clear(
    self: SafetyFilterLike,
    x: FloatArray,
    heading_rad: float,
    cand: FloatArray,
    rho: float,
    budget: int,
) -> int:
    """The index of the first input of cand (G, m), in order, whose path is clear, by the
    compiled search within budget RK4 steps; -1 when none is."""
    assert self._search_kernel is not None
    xh, p0, rot = self._heading_state(x, heading_rad)
    g, _spent = self._search_kernel(
        xh, p0, rot, heading_rad == 0.0, cand, *path_check_args(self, rho), budget
    )
    return int(g)


def family_last_clear(
    clear: Callable[[float], bool],
    lo: float,
    bisections: int,
    guess: float,
    fine: Callable[[float], bool] | None = None,
) -> float:
    """The last clear s of a family of inputs (clear(s): whether the input at s has a clear
    path; s = lo is clear, s = 1 is never tried) on the grid that `bisections` halvings of
    [lo, 1] reach, each point the midpoint of its two ends as the bisection computes it.
    fine: where no point of that grid above lo is clear, the first interval [lo, g1] is
    searched the same way with this check (its own `bisections` halvings, g1 never tried;
    None: not searched): near rest in front of a wall the clear inputs are a sliver of the
    family (at 7 m/s full stick over a 3.5 s horizon, below 0.22 m/s), and without it the
    answer was the base, hover, until the vehicle was 0.97 m short of the wall (issue 12,
    point 3). The filter's fine check keeps FIRST_INTERVAL_SLACK_M more clearance.
    guess: where the last call's answer was (negative: none, plain bisection). From it the
    search gallops: one check at the guess, then steps doubling away from it until the
    answer is bracketed, then halving. Where the clear inputs are one interval from lo it
    answers the bisection's s exactly, in 2 checks instead of `bisections` when the answer
    did not move (3 in the first interval; the compiled copy: fastloop's bisect)."""
    s, above = _grid_last_clear(clear, lo, 1.0, bisections, guess)
    if fine is not None and s == lo and above < 1.0:
        s, _ = _grid_last_clear(fine, lo, above, bisections, guess)
    return s


def _grid_last_clear(
    clear: Callable[[float], bool], lo: float, end: float, bisections: int, guess: float
) -> tuple[float, float]:
    """family_last_clear on [lo, end] (end never tried): (the last clear s of the grid, the
    grid's next point above it, which is not clear or is end)."""
    if guess < 0.0 or bisections > GALLOP_MAX_BISECTIONS:
        hi = end
        for _ in range(bisections):
            mid = 0.5 * (lo + hi)
            if clear(mid):
                lo = mid
            else:
                hi = mid
        return lo, hi
    top = 1 << bisections
    grid = [0.0] * (top + 1)
    grid[0], grid[top] = lo, end
    half = top // 2
    while half >= 1:
        for k in range(half, top, 2 * half):
            grid[k] = 0.5 * (grid[k - half] + grid[k + half])
        half //= 2
    k0 = math.floor((guess - lo) / (end - lo) * top + 0.5) if end - lo > 0.0 else 0
    k0 = min(max(k0, 0), top - 1)
    good, bad = 0, top
    up = True
    if k0 > 0:
        if clear(grid[k0]):
            good = k0
        else:
            bad, up = k0, False
    reach = 1
    if up:
        while good + reach < bad:
            k = good + reach
            if clear(grid[k]):
                good, reach = k, 2 * reach
            else:
                bad = k
                break
    else:
        while bad - reach > good:
            k = bad - reach
            if clear(grid[k]):
                good = k
                break
            bad, reach = k, 2 * reach
    while bad - good > 1:
        k = (good + bad) // 2
        if clear(grid[k]):
            good = k
        else:
            bad = k
    return grid[good], grid[bad]


def refine(
    self: SafetyFilterLike,
    x: FloatArray,
    u0: FloatArray,
    du: FloatArray,
    heading_rad: float,
    rho: float,
) -> tuple[FloatArray, WorldPrediction] | None:
    """The clear input nearest u0 on the segment u0 + s du, s in (0, 1], by bisection (s = 1
    is clear, s = 0 is not); None when no shorter step is clear."""
    # one probe close to the answer first: where the linearization is good (the AR.Drone
    # model) it collides, and the answer stands after a single extra prediction
    probe = 1.0 - 0.5 ** (self.config.refine_steps - 1)
    if not self._clear(x, u0 + probe * du, heading_rad, rho):
        return None
    lo, hi = 0.0, probe
    for _ in range(self.config.refine_steps):
        mid = 0.5 * (lo + hi)
        if self._clear(x, u0 + mid * du, heading_rad, rho):
            hi = mid
        else:
            lo = mid
    return hi * du, self.predict(x, u0 + hi * du, heading_rad)


def candidates(self: SafetyFilterLike) -> FloatArray:
    """The fallback grid over the input bounds (G^m, m), made on first use."""
    if self._grid is None:
        m = self.model
        axes = [
            np.linspace(lo, hi, self.config.fallback_grid)
            for lo, hi in zip(m.u_min, m.u_max, strict=True)
        ]
        self._grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, m.n_u)
    return self._grid


def search(
    self: SafetyFilterLike, x: FloatArray, u0: FloatArray, heading_rad: float, rho: float
) -> tuple[FloatArray, WorldPrediction] | None:
    """The bounded grid input nearest u0 (R-metric) whose predicted path is clear."""
    grid = self._candidates()
    d = grid - u0
    order = np.argsort(np.einsum("ij,jk,ik->i", d, self.solver.weight, d), kind="stable")
    if self._search_kernel is not None:  # the same search in one compiled call
        cand = np.ascontiguousarray(grid[order])
        g = first_clear(self, x, heading_rad, cand, rho, self.search_budget_steps)
        if g < 0:
            return None
        return cand[g].copy(), self.predict(x, cand[g], heading_rad)
    spent = 0
    for i in order:
        if spent >= self.search_budget_steps:
            break
        ok, steps = _checked(self, x, grid[i], heading_rad, rho)
        spent += steps
        if ok:
            return grid[i].copy(), self.predict(x, grid[i], heading_rad)
    return None


def _checked(
    self: SafetyFilterLike, x: FloatArray, u: FloatArray, heading_rad: float, rho: float
) -> tuple[bool, int]:
    """clear(), and the RK4 steps the compiled search spends on u: with the swept test at every
    step it integrates chunk by chunk and stops at the chunk of the first contact (or of the
    first point that is not finite); otherwise the whole path."""
    n = self._n_steps
    chunked = self._sample is None and self.config.collision == "swept" and len(self.world) > 0

    def upto(segment: int) -> int:
        return min(n, (segment // CHUNK + 1) * CHUNK) if chunked else n

    path = self.predict(x, u, heading_rad).positions
    if self._sample is not None:
        path = path[self._sample]
    try:
        contact = self.world.first_contact(path, rho - TOUCH_TOLERANCE_M, self.config.collision)
    except NonFinitePathError as exc:
        return False, upto(max(0, exc.first_index - 1))
    if contact is None:
        return True, n
    return False, upto(contact.segment)


Plane = tuple[FloatArray, float, float]  # normal, offset c, contact time (0: overlapped)


def real_violation(self: SafetyFilterLike, positions: FloatArray, planes: list[Plane]) -> float:
    """The worst violation of a path (K+1, 3) against the planes of a call's halfspaces, on
    the path itself rather than linearized: a plane the path ran into, from its contact on; a
    plane the vehicle overlaps at t = 0, against its exit requirement (fastloop.exit_target)."""
    worst = 0.0
    p0 = positions[0]
    kk = len(positions) - 1
    for normal, offset, t_contact in planes:
        if t_contact == 0.0:
            k, c = exit_target(
                offset,
                offset - float(normal @ p0),
                self._exit_k,
                self._step,
                kk,
                self.config.exit_speed_m_s,
            )
        else:
            k, c = max(1, min(kk, int(t_contact / self._step))), offset
        worst = max(worst, exit_gap(positions, k, c, normal))
    return worst


def least_real_violation(
    self: SafetyFilterLike,
    xh: FloatArray,
    p0: FloatArray,
    rot: FloatArray,
    level: bool,
    u_answer: FloatArray,
    candidates: list[FloatArray],
    constraints: list[Constraint],
) -> tuple[FloatArray, FloatArray, float] | None:
    """For an infeasible call: the input, of the least-violating answer and a few others (the
    operator's, hover, the last answer), whose predicted path violates the call's planes
    least, measured on the paths themselves. The linearized least violation can be far off
    where a model saturates (the velocity vehicle's acceleration limit: an input along the
    saturated acceleration has no gradient, and the answer then turned toward the wall); the
    operator's own input is never beaten by a worse one this way. Returns (input, path,
    violation) when another candidate beats the answer by more than a millimetre, else None.

    The planes are those the call met; a path can run into an obstacle that gave none (the
    other wall of an acute corner, seen only along the operator's path). So each path also
    counts how much nearer than the start (or than the clearance, from outside it) it comes
    to anything in the world (World.nearest_on): in wedge-30's apex, the operator's stick into
    the apex violated the one overlapped plane by 1.0 mm and came within 3 mm of the other
    wall's surface, where a gentle exit violated it by 1.2 mm and came no nearer anything."""
    planes: list[Plane] = []
    for con in constraints:
        if con.kind != "position":
            continue
        key = (con.normal, con.offset_m, con.contact_time_s)
        if not any(
            float(n @ key[0]) > 1 - 1e-12 and abs(c - key[1]) < 1e-12 and t == key[2]
            for n, c, t in planes
        ):
            planes.append(key)
    if not planes:
        return None
    rho = self.config.clearance_m
    world = self.world
    start = min(rho, world.distance(p0, rho))
    last = len(self._times) - 1

    def violation(path: FloatArray) -> float:
        deeper = start - world.nearest_on(path, last, rho)
        return max(real_violation(self, path, planes), deeper)

    answer = self._predict_h(xh, p0, rot, u_answer.copy(), level).positions
    best_v = violation(answer) if np.isfinite(answer).all() else math.inf
    best: tuple[FloatArray, FloatArray, float] | None = None
    for u in candidates:
        path = self._predict_h(xh, p0, rot, u.copy(), level).positions
        if not np.isfinite(path).all():
            continue
        v = violation(path)
        if v < best_v - 1e-3:
            best_v, best = v, (u, path, v)
    return best
