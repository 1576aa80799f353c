"""The safety filter: predict, detect, constrain, solve, repeat (sections 3.3 and 4.8).

Each call takes the vehicle's state, the operator's input and the heading, and returns a
Decision: the input to send, and everything that led to it (constraints, predicted paths).
The operator's input goes out unchanged when its predicted path is clear. Otherwise the nearest
input that the linearized halfspaces allow is taken (the first halfspace linearized at the
last call's answer: the warm start), checked against the real geometry and iterated; if the
halfspaces allow none, a grid of bounded inputs is searched for a clear path; if none is clear
either, the input with the smallest worst violation goes out, marked
INFEASIBLE. The tests check the promise on random lab states against 150 random inputs each.

The iteration runs compiled (avoidance.fastloop) for an RK4 model; SafetyFilter._iterate below
is the same loop in Python, the reference, and the one used for the linear model.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from avoidance.config import CONSTRAINT_SLACK_M, TOUCH_TOLERANCE_M, FilterConfig
from avoidance.decision import Constraint, Decision, FilterStatus
from avoidance.errors import InvalidInputError, NonFinitePathError
from avoidance.models import LinearModel, RK4Model, VehicleModel
from avoidance.qp import MinNormSolver, box_constraints, solve_du
from avoidance.world import Contact, World

FloatArray = np.ndarray
__all__ = [
    "CONSTRAINT_SLACK_M",
    "TOUCH_TOLERANCE_M",
    "Constraint",
    "Decision",
    "FilterConfig",
    "FilterStatus",
    "SafetyFilter",
    "WorldPrediction",
]

_KINDS = ("position", "velocity")  # fastloop's constraint kinds by number


class WorldPrediction:
    """A prediction turned into the world frame.

    times (K+1,); positions, velocities (K+1, 3) world ENU; the input sensitivities are kept in
    the heading frame and turned on demand by gp(k) and gv(k) (3, m), which the filter needs
    at one or two steps only. They are computed on first use: most paths the filter predicts
    are only checked for contact (the operator's clear path, the last iterate).
    """

    __slots__ = ("_gp", "_gv", "_load", "positions", "rotation", "times", "velocities")

    def __init__(
        self,
        times: FloatArray,
        positions: FloatArray,
        velocities: FloatArray,
        rotation: FloatArray,
        load: Callable[[], tuple[FloatArray, FloatArray]],
    ) -> None:
        self.times = times
        self.positions = positions
        self.velocities = velocities
        self.rotation = rotation
        self._gp: FloatArray | None = None
        self._gv: FloatArray | None = None
        self._load = load

    @property
    def heading_gp(self) -> FloatArray:
        """d p(t_k) / d u for every k, heading frame (K+1, 3, m)."""
        if self._gp is None:
            self._gp, self._gv = self._load()
        return self._gp

    @property
    def heading_gv(self) -> FloatArray:
        """d v(t_k) / d u for every k, heading frame (K+1, 3, m)."""
        if self._gv is None:
            self._gp, self._gv = self._load()
        return self._gv

    def gp(self, k: int) -> FloatArray:
        """d p(t_k) / d u in the world frame (G(t_k) of eq. 3.7), (3, m)."""
        return np.asarray(self.rotation @ self.heading_gp[k])

    def gv(self, k: int) -> FloatArray:
        """d v(t_k) / d u in the world frame, (3, m)."""
        return np.asarray(self.rotation @ self.heading_gv[k])


# what one call's iteration returns: du, solves made, feasible, worst violation left, whether a
# contact was left on the path, whether a path or a sensitivity was not finite, the halfspaces,
# the last iterate's path and the nominal path
_Iteration = tuple[
    FloatArray, int, bool, float, bool, bool, list[Constraint], FloatArray, FloatArray
]


def _rot_z(psi: float) -> FloatArray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class SafetyFilter:
    """The collision-avoidance filter for one model, one world and one configuration."""

    def __init__(
        self,
        model: VehicleModel,
        world: World,
        config: FilterConfig | None = None,
        compiled: bool | None = None,
    ):
        """compiled: run the iteration compiled (avoidance.fastloop); None: for every RK4
        model (the AR.Drone and velocity models, any configuration), False: always the Python
        loop (the reference; the linear model has only that). True for a model the compiled
        loop does not cover raises."""
        self.model = model
        self.world = world
        self.config = config or FilterConfig()
        weight = self.config.weight if self.config.weight is not None else model.default_weight()
        self.solver = MinNormSolver(weight)
        n_steps = max(1, round(self.config.tau_s / self.config.dt_s))
        segs = self.config.path_segments
        # the path's points the collision test uses, or None for all of them
        self._rot_heading = 0.0
        self._rot = _rot_z(0.0)
        self._grid: FloatArray | None = None
        self._sample: np.ndarray | None = None
        # a linear model's halfspaces are exact: nothing to refine
        self._linear = isinstance(model, LinearModel)
        self._warm: FloatArray | None = None
        self._box_rows = box_constraints(model.u_min, model.u_max)[0]
        self._times, _, _ = model.predict_path(
            np.zeros(model.n_x), model.hover_input(), self.config.tau_s, self.config.dt_s
        )
        self._n_steps = len(self._times) - 1
        self._step = float(self._times[1])
        # an obstacle inside the clearance at t = 0 is left by this step (_constraints_for)
        self._exit_k = max(1, min(self._n_steps, round(self.config.exit_time_s / self._step)))
        self._path_kernel: Callable[..., tuple[FloatArray, FloatArray]] | None = None
        self._params: FloatArray | None = None
        self._loop: Callable[..., tuple[Any, ...]] | None = None
        self._search_kernel: Callable[..., tuple[int, int]] | None = None
        if segs is not None and segs < n_steps:
            self._sample = np.round(np.linspace(0, n_steps, segs + 1)).astype(np.int64)
        if compiled and not isinstance(model, RK4Model):
            raise InvalidInputError("filter: the compiled iteration needs an RK4 model")
        if isinstance(model, RK4Model):
            self._path_kernel = type(model)._path
            self._params = model._params
        if isinstance(model, RK4Model) and compiled is not False:
            self._loop = type(model)._filter_loop
            self._search_kernel = type(model)._fallback_search
            self._hdiff = model._difference_steps()
            self._world_args = (
                world.triangles,
                world.normals,
                world.has_face,
                world.two_sided,
                world.centers,
                world.radii,
                *world._grid(),
                world._cell_spheres,
                world._marks,
                world._stamp,
            )
            self._no_planes = np.zeros((0, 3))
            self._sample_steps = (
                self._sample if self._sample is not None else np.zeros(0, dtype=np.int64)
            )
            self._no_warm = np.zeros(model.n_u)

    @property
    def compiled(self) -> bool:
        """Whether the iteration runs compiled (avoidance.fastloop)."""
        return self._loop is not None

    def reset(self) -> None:
        """Forget the last answer (the warm start): call it when the flight starts anew."""
        self._warm = None

    # ---- prediction in the world frame ----------------------------------------------------

    def predict(self, x: FloatArray, u: FloatArray, heading_rad: float = 0.0) -> WorldPrediction:
        """The path for constant input u from state x (p, v in world ENU), at yaw heading_rad.

        The model runs in the heading frame (eq. 4.6): p and v are turned by -psi about z, the
        path is predicted, and turned back. The sensitivities follow when first asked for.
        """
        xh, p0, rot = self._heading_state(np.asarray(x, dtype=float), heading_rad)
        return self._predict_h(xh, p0, rot, np.array(u, dtype=float), heading_rad == 0.0)

    def _heading_state(
        self, x: FloatArray, heading_rad: float
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(the state in the heading frame with p = 0, p, Rz(psi)): shared by every iterate."""
        rot = self._rotation(heading_rad)
        xh = np.array(x, dtype=float)
        p0 = xh[0:3].copy()
        xh[0:3] = 0.0
        if heading_rad != 0.0:
            xh[3:6] = rot.T @ xh[3:6]
        return xh, p0, rot

    def _predict_h(
        self, xh: FloatArray, p0: FloatArray, rot: FloatArray, u: FloatArray, level: bool
    ) -> WorldPrediction:
        """predict() from _heading_state()'s parts; u a fresh float array (it is kept)."""
        model = self.model
        tau, dt = self.config.tau_s, self.config.dt_s
        kernel = self._path_kernel
        if kernel is not None:  # the compiled path straight away (the model's own wrapper
            # converts and checks the arguments; here they are the filter's own arrays)
            pos, vel = kernel(xh, u, self._params, self._step, self._n_steps)
            times = self._times
        else:
            times, pos, vel = model.predict_path(xh, u, tau, dt)

        def load() -> tuple[FloatArray, FloatArray]:
            return model.sensitivities(xh, u, tau, dt, pos, vel)

        if level:
            return WorldPrediction(times, pos + p0, vel, rot, load)
        return WorldPrediction(times, p0 + pos @ rot.T, vel @ rot.T, rot, load)

    def _rotation(self, heading_rad: float) -> FloatArray:
        """Rz(psi), remembered for the last heading (every iterate of a call shares it)."""
        if heading_rad != self._rot_heading:
            self._rot = _rot_z(heading_rad)
            self._rot_heading = heading_rad
        return self._rot

    # ---- the filter ------------------------------------------------------------------------

    def __call__(self, x: object, u: object, heading_rad: float = 0.0) -> Decision:
        """Filter the operator's input u at state x; see Decision. Raises InvalidInputError for
        a non-finite or misshapen state, input or heading (the caller must then hover)."""
        model, cfg = self.model, self.config
        xa = model.check_state(x)
        u_op = model.check_input(u)
        if not math.isfinite(heading_rad):
            raise InvalidInputError(f"heading is not finite: {heading_rad}")
        u_lo, u_hi = model.u_min, model.u_max
        u0 = np.minimum(np.maximum(u_op, u_lo), u_hi)
        clipped = bool((u0 != u_op).any())
        rho = cfg.clearance_m

        xh, p0, rot = self._heading_state(xa, heading_rad)
        level = heading_rad == 0.0
        initial = [] if cfg.collision == "offset" else self._initial_planes(xa[0:3], rho)
        warm = self._warm if cfg.warm_start else None
        if warm is not None:
            warm = np.minimum(np.maximum(warm, u_lo), u_hi)
            if not (warm != u0).any():
                warm = None
        iterate = self._iterate_compiled if self._loop is not None else self._iterate
        (
            du,
            iterations,
            feasible,
            violation,
            contact_left,
            nonfinite,
            constraints,
            safe,
            nominal,
        ) = iterate(xh, p0, rot, level, u0, initial, warm)
        if nonfinite:
            return self._not_finite(u_op, clipped, constraints, nominal, safe, iterations)
        if iterations == 0:
            status = FilterStatus.FREE
        elif not feasible:
            status = FilterStatus.INFEASIBLE
        elif contact_left:
            status = FilterStatus.UNRESOLVED
        else:
            status = FilterStatus.CONSTRAINED
        searched = False
        inside = any(t_c == 0.0 for _, _, t_c in initial)
        if (
            status in (FilterStatus.INFEASIBLE, FilterStatus.UNRESOLVED)
            and cfg.fallback_grid
            and not inside  # from inside the clearance no path is clear: keep the least violation
        ):
            found = self._search(xa, u0, heading_rad, rho)
            if found is not None:
                du, safe = found[0] - u0, found[1].positions
                status, violation, searched = FilterStatus.CONSTRAINED, 0.0, True
        # (not from inside the clearance: first_contact sees a path only when it enters the
        # clearance, so a path that starts inside and stays there would count as clear)
        if (
            status == FilterStatus.CONSTRAINED
            and cfg.refine_steps
            and not self._linear
            and not initial
        ):
            refined = self._refine(xa, u0, du, heading_rad, rho)
            if refined is not None:
                du, safe = refined[0], refined[1].positions
        # the solve keeps the bounds to 1e-9; the clip only removes rounding past them
        u_safe = np.minimum(np.maximum(u0 + du, u_lo), u_hi)
        if not (np.isfinite(u_safe).all() and np.isfinite(safe).all()):
            return self._not_finite(u_op, clipped, constraints, nominal, safe, iterations)
        self._warm = u_safe if status == FilterStatus.CONSTRAINED else None
        return Decision(
            u_operator=u_op,
            u_safe=u_safe,
            changed=bool((u_safe != u_op).any()),
            clipped=clipped,
            status=status,
            constraints=tuple(constraints),
            times=self._times,
            nominal_path=nominal,
            safe_path=safe,
            iterations=iterations,
            max_violation_m=violation,
            searched=searched,
        )

    def _not_finite(
        self,
        u_op: FloatArray,
        clipped: bool,
        constraints: list[Constraint],
        nominal: FloatArray,
        safe: FloatArray,
        iterations: int,
    ) -> Decision:
        """The decision when a path or a sensitivity was not finite: NONFINITE, hover input."""
        self._warm = None
        u_hover = self.model.hover_input()
        return Decision(
            u_operator=u_op,
            u_safe=u_hover,
            changed=bool((u_hover != u_op).any()),
            clipped=clipped,
            status=FilterStatus.NONFINITE,
            constraints=tuple(constraints),
            times=self._times,
            nominal_path=nominal,
            safe_path=safe,
            iterations=iterations,
            max_violation_m=math.inf,
        )

    def _iterate_compiled(
        self,
        xh: FloatArray,
        p0: FloatArray,
        rot: FloatArray,
        level: bool,
        u0: FloatArray,
        initial: list[tuple[FloatArray, FloatArray, float]],
        warm: FloatArray | None,
    ) -> _Iteration:
        """_iterate in one compiled call (avoidance.fastloop): the same steps, no Python
        objects until the end."""
        model, cfg = self.model, self.config
        if initial:
            init_q = np.array([q for q, _, _ in initial])
            init_n = np.array([n for _, n, _ in initial])
        else:
            init_q = init_n = self._no_planes
        assert self._loop is not None and self._params is not None
        (
            du,
            iterations,
            feasible,
            violation,
            contact_left,
            nonfinite,
            rows,
            record,
            safe,
            nominal,
        ) = self._loop(
            xh,
            p0,
            rot,
            level,
            u0,
            model.u_min,
            model.u_max,
            self._params,
            self._step,
            self._n_steps,
            self._hdiff,
            self._world_args,
            cfg.collision == "offset",
            self._sample_steps,
            cfg.clearance_m,
            TOUCH_TOLERANCE_M,
            CONSTRAINT_SLACK_M,
            cfg.max_iterations,
            cfg.bounds_in_solve,
            cfg.deepest_point,
            cfg.velocity_constraints,
            cfg.velocity_horizon_s,
            self._exit_k,
            self._no_warm if warm is None else warm,
            warm is not None,
            init_q,
            init_n,
            self.solver.transform,
            self._box_rows,
        )
        az, bz, kind, cq, cn, cc, ctc, cte = record
        constraints = [
            Constraint(
                _KINDS[kind[r]],
                cq[r],
                cn[r],
                float(cc[r]),
                float(ctc[r]),
                float(cte[r]),
                az[r],
                float(bz[r]),
            )
            for r in range(*rows)
        ]
        return (
            du,
            iterations,
            feasible,
            violation,
            contact_left,
            nonfinite,
            constraints,
            safe,
            nominal,
        )

    def _iterate(
        self,
        xh: FloatArray,
        p0: FloatArray,
        rot: FloatArray,
        level: bool,
        u0: FloatArray,
        initial: list[tuple[FloatArray, FloatArray, float]],
        warm: FloatArray | None,
    ) -> _Iteration:
        """The iteration in Python (the reference for avoidance.fastloop, and the only one for
        the linear model): predict, find the first contact, add its halfspaces, solve,
        repeat."""
        model, cfg = self.model, self.config
        u_lo, u_hi = model.u_min, model.u_max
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
        pending = list(initial)
        iterations = 0
        feasible = True
        violation = 0.0
        contact: Contact | None = None
        nonfinite = False
        # planes met so far: point, normal, contact time, offset c, first step after contact
        seen: list[tuple[FloatArray, FloatArray, float, float, int]] = []
        initial_pass = bool(pending)
        force = False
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
                if contact is None or iterations >= cfg.max_iterations:
                    break
                k = contact.segment
                t0, t1 = (k, k + 1) if sample is None else (sample[k], sample[k + 1])
                t_c = float(pred.times[t0] + contact.fraction * (pred.times[t1] - pred.times[t0]))
                pending = [(contact.point, contact.normal, t_c)]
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
                    if con.b - float(con.a @ du) > violation + 1e-9:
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
                if initial_pass:  # the overlaps already heal: now check the path itself
                    initial_pass = False
                    continue
                break
            initial_pass = False
            du, feasible, violation = solve_du(az[:n_rows], bz[:n_rows], soft[:n_rows], tz)
            if not cfg.bounds_in_solve:
                du = np.minimum(np.maximum(u0 + du, u_lo), u_hi) - u0
            iterations += 1
            if not np.isfinite(du).all():
                nonfinite = True
                break
            pred = self._predict_h(xh, p0, rot, u0 + du, level)

        return (
            du,
            iterations,
            feasible,
            violation,
            contact is not None,
            nonfinite,
            constraints,
            pred.positions,
            nominal.positions,
        )

    def _clear(self, x: FloatArray, u: FloatArray, heading_rad: float, rho: float) -> bool:
        """Whether the predicted path of input u is clear (its sensitivities are not computed)."""
        path = self.predict(x, u, heading_rad).positions
        if self._sample is not None:
            path = path[self._sample]
        try:
            contact = self.world.first_contact(path, rho - TOUCH_TOLERANCE_M, self.config.collision)
        except NonFinitePathError:
            return False
        return contact is None

    def _refine(
        self, x: FloatArray, u0: FloatArray, du: FloatArray, heading_rad: float, rho: float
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

    def _candidates(self) -> FloatArray:
        """The fallback grid over the input bounds (G^m, m), made on first use."""
        if self._grid is None:
            m = self.model
            axes = [
                np.linspace(lo, hi, self.config.fallback_grid)
                for lo, hi in zip(m.u_min, m.u_max, strict=True)
            ]
            self._grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, m.n_u)
        return self._grid

    def _search(
        self, x: FloatArray, u0: FloatArray, heading_rad: float, rho: float
    ) -> tuple[FloatArray, WorldPrediction] | None:
        """The bounded grid input nearest u0 (R-metric) whose predicted path is clear."""
        grid = self._candidates()
        d = grid - u0
        order = np.argsort(np.einsum("ij,jk,ik->i", d, self.solver.weight, d), kind="stable")
        if self._search_kernel is not None:  # the same search in one compiled call
            cand = np.ascontiguousarray(grid[order])
            xh, p0, rot = self._heading_state(x, heading_rad)
            g, _spent = self._search_kernel(
                xh,
                p0,
                rot,
                heading_rad == 0.0,
                cand,
                self._params,
                self._step,
                self._n_steps,
                self._world_args,
                self.config.collision == "offset",
                self._sample_steps,
                rho - TOUCH_TOLERANCE_M,
                self.config.fallback_budget_steps,
            )
            if g < 0:
                return None
            return cand[g].copy(), self.predict(x, cand[g], heading_rad)
        spent = 0
        for i in order:
            if spent >= self.config.fallback_budget_steps:
                break
            spent += self._n_steps
            if self._clear(x, grid[i], heading_rad, rho):
                return grid[i].copy(), self.predict(x, grid[i], heading_rad)
        return None

    def _initial_planes(
        self, p0: FloatArray, rho: float
    ) -> list[tuple[FloatArray, FloatArray, float]]:
        """Obstacles already inside the clearance at t = 0 (section 4.4.2, eq. 4.15).

        Each gives the plane to be pushed back behind. The normal points from the touched point
        to the vehicle; for a world with trusted normals, a vehicle that is behind a face (it
        has crossed the surface) is pushed back to the face's free side instead, unless another
        obstacle stands between it and that face.
        """
        world = self.world
        idx, dist, pts = world.near(p0, rho - TOUCH_TOLERANCE_M, 32)
        planes: list[tuple[FloatArray, FloatArray, float]] = []
        for t, d, q in zip(idx, dist, pts, strict=True):
            n = world.normals[t]
            if not world.two_sided and world.has_face[t]:
                signed = float(n @ (p0 - q))
                foot = p0 - float(n @ (p0 - world.triangles[t, 0])) * n
                if signed < 0 and np.linalg.norm(foot - q) < 1e-9:
                    if not world.segment_crosses(p0, q, skip=int(t)):
                        planes.append((q, n.copy(), 0.0))
                        continue
            if d > 1e-12:
                normal = (p0 - q) / d
            elif world.has_face[t]:
                normal = n.copy()
            else:
                continue
            planes.append((q, normal, 0.0))
        # one plane per distinct direction, the most demanding one
        unique: list[tuple[FloatArray, FloatArray, float]] = []
        for q, n, t_c in planes:
            c = float(n @ q)
            for j, (q2, n2, _) in enumerate(unique):
                if float(n @ n2) > 0.9999:
                    if c > float(n2 @ q2):
                        unique[j] = (q, n, t_c)
                    break
            else:
                unique.append((q, n, t_c))
        return unique[:6]

    def _constraints_for(
        self,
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
        if t_contact == 0.0:
            # an obstacle already inside the clearance at t = 0 is left by exit_time_s
            # (eq. 4.15 with eq. 3.9): by tau alone, the push back is too gentle to beat a gust
            k = self._exit_k
        # one the path runs into is kept out of at the path's deepest point
        if cfg.deepest_point and t_contact > 0.0:
            # only from the contact on: the plane is tangent to the obstacle there, and the
            # path before it, clear of the obstacle, may lie behind the plane far from it
            k0 = max(1, min(k, int(t_contact / pred.times[1])))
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
