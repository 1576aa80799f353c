"""The filter's iteration in Python: predict, find the first contact, add its halfspaces
(eq. 3.9-3.10), solve, repeat (sections 3.3 and 4.8).

This is the reference of the compiled loop (avoidance.fastloop, which SafetyFilter runs for
every RK4 model) and the only loop for the linear model; SafetyFilter(..., compiled=False)
forces it. tests/test_fastloop.py flies both on the same inputs and compares them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from avoidance.config import (
    CONSTRAINT_SLACK_M,
    PROGRESS_TOLERANCE_M,
    SAME_ITERATE_TOLERANCE,
    TOUCH_TOLERANCE_M,
)
from avoidance.decision import Constraint
from avoidance.errors import NonFinitePathError
from avoidance.fastloop import exit_gap, exit_target
from avoidance.qp import solve_du
from avoidance.world import Contact

if TYPE_CHECKING:
    from avoidance.filter import SafetyFilter as SafetyFilterLike
    from avoidance.prediction import WorldPrediction

FloatArray = np.ndarray


class IterationResult(NamedTuple):
    """What one call's iteration returns, compiled or not."""

    du: FloatArray  # the change of input (m,)
    iterations: int  # solves made
    feasible: bool  # the last solve met every halfspace
    violation_m: float  # the worst violation it left (0 when feasible)
    contact_left: bool  # the last iterate's path still touches an obstacle
    nonfinite: bool  # a path or a sensitivity held a NaN or an inf: nothing is cleared
    constraints: list[Constraint]  # the halfspaces, in the order they were added
    safe_path: FloatArray  # the last iterate's positions (K+1, 3), world frame
    nominal_path: FloatArray  # the operator input's positions (K+1, 3)


def iterate(
    self: SafetyFilterLike,
    xh: FloatArray,
    p0: FloatArray,
    rot: FloatArray,
    level: bool,
    u0: FloatArray,
    initial: list[tuple[FloatArray, FloatArray, float]],
    warm: FloatArray | None,
    lin: FloatArray,
    bounds: tuple[FloatArray, FloatArray] | None = None,
) -> IterationResult:
    """The iteration in Python (the reference for avoidance.fastloop, and the only one for
    the linear model): predict, find the first contact, add its halfspaces, solve,
    repeat. initial: the planes the vehicle overlaps at t = 0; warm: the last answer (the
    first contact's halfspaces are linearized there); lin: where the overlapped planes'
    first halfspaces are linearized (the last answer, or hover); bounds: (lo, hi) in place of
    the model's input limits (a box within them: the smoothing's rate bound)."""
    model, cfg = self.model, self.config
    u_lo, u_hi = (model.u_min, model.u_max) if bounds is None else bounds
    rho = cfg.clearance_m
    nominal = self._predict_h(xh, p0, rot, u0, level)
    m = model.n_u
    cap = 2 * m + 2 * (cfg.max_iterations + 6)
    az = np.empty((cap, m))  # constraint rows a^T du >= b
    bz = np.empty(cap)
    soft = np.ones(cap)
    n_rows = 0
    tz = self.solver.transform
    if cfg.bounds_in_solve:
        # u_min <= u0 + du <= u_max as rows (qp.box_constraints), the identity rows made once
        n_rows = 2 * m
        az[:n_rows] = self._box_rows
        bz[:m] = u_lo - u0
        bz[m:n_rows] = -(u_hi - u0)
        soft[:n_rows] = 0.0
    constraints: list[Constraint] = []
    du = np.zeros(m)
    pred = nominal
    sample = self._sample
    pending: list[tuple[FloatArray, FloatArray, float]] = []
    force = False
    # the overlapped planes' exit requirements (fastloop.exit_target): those the operator's
    # own path misses are constrained first, linearized at lin (never where a saturating
    # model's input has no effect left); after each solve they are checked again
    exits = []
    for q, n, _ in initial:
        c0 = float(n @ q) + rho + CONSTRAINT_SLACK_M
        k_e, c_e = exit_target(
            c0, c0 - float(n @ p0), self._exit_k, self._step, self._n_steps, cfg.exit_speed_m_s
        )
        exits.append((q, n, k_e, c_e))
        if exit_gap(nominal.positions, k_e, c_e, n) > PROGRESS_TOLERANCE_M:
            pending.append((q, n, 0.0))
    if pending:
        du = lin - u0
        pred = self._predict_h(xh, p0, rot, lin.copy(), level)
        force = True
    iterations = 0
    feasible = True
    violation = 0.0
    contact: Contact | None = None
    unmet = False  # the last path still misses an overlapped plane's exit requirement
    nonfinite = False
    # planes met so far: point, normal, contact time, offset c, first step after contact
    seen: list[tuple[FloatArray, FloatArray, float, float, int]] = []
    while True:
        if not pending:
            path = pred.positions if sample is None else pred.positions[sample]
            # when the constraints cannot all be met, the path is checked with the
            # clearance less the violation accepted: the obstacle that cannot be cleared in
            # time no longer hides the others farther along the path, which get their
            # halfspaces too (in a corner the least-violating input must respect all walls)
            # (only a violation smaller than the clearance: a larger one comes from a
            # halfspace whose gradient vanished, and would hide every obstacle)
            slack = violation if not feasible and violation < rho else 0.0
            try:
                contact = self.world.first_contact(
                    path, rho - TOUCH_TOLERANCE_M - slack, cfg.collision
                )
            except NonFinitePathError:
                nonfinite = True  # a path not finite is never clear
                break
            # the overlapped planes that the current path leaves too late, or re-enters
            # (by more than the violation accepted): solved for again, linearized at this
            # iterate
            pending = [
                (q, n, 0.0)
                for q, n, k_e, c_e in exits
                if exit_gap(pred.positions, k_e, c_e, n) > CONSTRAINT_SLACK_M + slack
            ]
            unmet = bool(pending)
            if (contact is None and not unmet) or iterations >= cfg.max_iterations:
                break
            if contact is not None:
                k = contact.segment
                t0, t1 = (k, k + 1) if sample is None else (sample[k], sample[k + 1])
                t_c = float(pred.times[t0] + contact.fraction * (pred.times[t1] - pred.times[t0]))
                pending.append((contact.point, contact.normal, t_c))
                if iterations == 0 and warm is not None:
                    # linearize at the last tick's answer: near the boundary already, where
                    # the operator's own input may be far inside a saturated region
                    du = warm - u0
                    pred = self._predict_h(xh, p0, rot, warm, level)
                    force = True
                if cfg.deepest_point:
                    # planes met before that the current path crosses again are constrained
                    # anew at this iterate: in corners the iteration then converges in a few
                    # steps instead of alternating between the walls
                    for q, n, tq, c, kq in seen:
                        if (
                            float(n @ contact.normal) > 0.9999
                            and abs(float(n @ (q - contact.point))) < 1e-9
                        ):
                            continue
                        if float((c - pred.positions[kq:] @ n).max()) > CONSTRAINT_SLACK_M:
                            pending.append((q, n, tq))
                    q, n = contact.point, contact.normal
                    c = float(n @ q) + rho + CONSTRAINT_SLACK_M
                    seen.append((q, n, t_c, c, max(1, int(t_c / self._step))))
        progress = False
        first_row = n_rows
        for point, normal, t_c in pending:
            for con in self._constraints_for(point, normal, t_c, rho, pred, du):
                if n_rows == len(bz):
                    az = np.vstack([az, np.empty_like(az)])
                    bz = np.concatenate([bz, np.empty_like(bz)])
                    soft = np.concatenate([soft, np.ones_like(soft)])
                constraints.append(con)
                az[n_rows] = con.a
                bz[n_rows] = con.b
                n_rows += 1
                # a constraint that the current input already meets as well as the last
                # solve could meet any (its violation within the worst one left) adds
                # nothing: solving again would return the same input
                if con.b - float(con.a @ du) > violation + PROGRESS_TOLERANCE_M:
                    progress = True
        pending = []
        # sensitivities that are not finite give no halfspace to trust
        if not (
            np.isfinite(az[first_row:n_rows]).all() and np.isfinite(bz[first_row:n_rows]).all()
        ):
            nonfinite = True
            break
        if force:
            progress, force = True, False
        if not progress:
            break
        du_before = du
        du, feasible, violation = solve_du(
            az[:n_rows], bz[:n_rows], soft[:n_rows], tz, cfg.violation_tolerance_m
        )
        if not cfg.bounds_in_solve:
            du = np.minimum(np.maximum(u0 + du, u_lo), u_hi) - u0
        iterations += 1
        if not np.isfinite(du).all():
            nonfinite = True
            break
        if float(np.abs(du - du_before).max()) <= SAME_ITERATE_TOLERANCE:
            break  # the same iterate: its path, its contacts and so its rows again
        pred = self._predict_h(xh, p0, rot, u0 + du, level)

    return IterationResult(
        du,
        iterations,
        feasible,
        violation,
        contact is not None or unmet,
        nonfinite,
        constraints,
        pred.positions,
        nominal.positions,
    )


def constraints_for(
    self: SafetyFilterLike,
    point: FloatArray,
    normal: FloatArray,
    t_contact: float,
    rho: float,
    pred: WorldPrediction,
    du: FloatArray,
) -> list[Constraint]:
    """The halfspaces of eq. 3.9-3.10 for the plane through point + rho normal, linearized
    about the current iterate du (so that the iteration converges for nonlinear models)."""
    cfg = self.config
    c = float(normal @ point) + rho + CONSTRAINT_SLACK_M
    k = len(pred.times) - 1
    k0 = -1
    if t_contact == 0.0:
        # an obstacle already inside the clearance at t = 0 is left by exit_time_s, or
        # more slowly from deeper in (eq. 4.15 with eq. 3.9, fastloop.exit_target): by tau
        # alone, the push back is too gentle to beat a gust
        depth0 = c - float(normal @ pred.positions[0])
        k, c = exit_target(c, depth0, self._exit_k, self._step, k, cfg.exit_speed_m_s)
        k0 = k
    elif cfg.deepest_point:
        # one the path runs into is kept out of at the path's deepest point, only from the
        # contact on: the plane is tangent to the obstacle there, and the path before it,
        # clear of the obstacle, may lie behind the plane far from it
        k0 = max(1, min(k, int(t_contact / pred.times[1])))
    if cfg.deepest_point and k0 >= 0:
        depth = c - pred.positions[k0:] @ normal
        kd = int(depth.argmax())
        if depth[kd] > 0:
            k = k0 + kd
    a = pred.gp(k).T @ normal
    b = c - float(normal @ pred.positions[k]) + float(a @ du)
    out = [Constraint("position", point, normal, c, t_contact, float(pred.times[k]), a, b)]
    if cfg.velocity_constraints:
        # n^T (p(tau) + T_v v(tau)) >= c: at tau the vehicle may still approach the plane,
        # but no faster than the gap left divided by T_v, so it arrives with zero speed
        tv = cfg.velocity_horizon_s
        kt = len(pred.times) - 1
        av = (pred.gp(kt) + tv * pred.gv(kt)).T @ normal
        bv = c - float(normal @ (pred.positions[-1] + tv * pred.velocities[-1]))
        bv += float(av @ du)
        out.append(
            Constraint("velocity", point, normal, c, t_contact, float(pred.times[-1]), av, bv)
        )
    return out
