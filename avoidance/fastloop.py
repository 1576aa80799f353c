"""The filter's iteration compiled (numba): predict, first contact, halfspaces, solve, repeat.

SafetyFilter.__call__ runs this loop in one compiled call for every RK4 model (the AR.Drone
and the velocity vehicle, and any RK4Model a user defines), with any FilterConfig: the
project's swept test at every step, and the thesis's offset faces and sampled paths too. The
fallback grid search is compiled here as well. The Python loop in filter.py stays as the
reference, and as the only loop for the linear model. The two are the same algorithm step
for step: tests/test_fastloop.py flies both on the same inputs and compares the answers.

The only intended difference is the work done: the input sensitivities of a path are computed
up to the latest step a halfspace needs (they are integrated forward, so the steps before it
come out the same), and no Python objects are made until the loop has finished.
Sums of three products are written out left to right; numpy's BLAS may order or fuse them
differently, so the two loops can differ in the last bits of a float.

Every closure here is compiled through avoidance.jit.compile_tagged, named for its model's
dynamics kernel: two models never share a cache entry or a compiled symbol.
"""

from __future__ import annotations

import hashlib
import math
from typing import Any

import numpy as np
from numba import njit

from avoidance import geometry
from avoidance.jit import compile_tagged, kernel_stamp, stable_uuids
from avoidance.qp import solve_du

KIND_POSITION = 0
KIND_VELOCITY = 1
# the scaled start's galloping search builds the bisection's grid, 2^bisections + 1 points:
# more halvings than this bisect as before
GALLOP_MAX_BISECTIONS = 12


@njit(cache=True)
def _dot3(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True)
def _to_world(pos_h, vel_h, p0, rot, level, pos_w, vel_w):
    """p0 + Rz p and Rz v for every step (exactly p + p0 and v when level)."""
    for k in range(pos_h.shape[0]):
        if level:
            for i in range(3):
                pos_w[k, i] = pos_h[k, i] + p0[i]
                vel_w[k, i] = vel_h[k, i]
        else:
            for i in range(3):
                pos_w[k, i] = p0[i] + (
                    pos_h[k, 0] * rot[i, 0] + pos_h[k, 1] * rot[i, 1] + pos_h[k, 2] * rot[i, 2]
                )
                vel_w[k, i] = (
                    vel_h[k, 0] * rot[i, 0] + vel_h[k, 1] * rot[i, 1] + vel_h[k, 2] * rot[i, 2]
                )


@njit(cache=True)
def _row(g, k, rot, normal, out):
    """out = (Rz G(t_k))^T n for G = g[k] (3, m) in the heading frame: a of eq. 3.10."""
    m = out.shape[0]
    for j in range(m):
        acc = 0.0
        for i in range(3):
            w = rot[i, 0] * g[k, 0, j] + rot[i, 1] * g[k, 1, j] + rot[i, 2] * g[k, 2, j]
            acc += normal[i] * w
        out[j] = acc


@njit(cache=True)
def _put(rows, r, a, b, kind, q, n, c, t_contact, t_eval):
    """Row r of the halfspace record rows = (A, b, kind, point, normal, offset, contact time,
    eval time)."""
    az, bz, kinds, cq, cn, cc, ctc, cte = rows
    az[r] = a
    bz[r] = b
    kinds[r] = kind
    cq[r] = q
    cn[r] = n
    cc[r] = c
    ctc[r] = t_contact
    cte[r] = t_eval


@njit(cache=True)
def exit_target(c, depth0, exit_k, step, kk, exit_speed):
    """Where a plane the vehicle already overlaps at t = 0 is to be left, and by how much
    (section 4.4.2, eq. 4.15, made reachable): (k, c'), the path's position at step k must
    satisfy n^T p >= c'. c: the plane's offset; depth0: how far the vehicle is behind it now.
    The vehicle is out by exit_k or, deeper than exit_speed allows by then, by the time that
    speed takes (a gentle push, not a full reverse); a depth the horizon cannot undo at that
    speed is reduced by as much as it can by the horizon's end (kk)."""
    need = 0.0 if exit_speed == np.inf else depth0 / exit_speed
    k = max(exit_k, int(math.ceil(need / step - 1e-9)))  # noqa: RUF046 (numba: an int)
    if k <= kk:
        return k, c
    return kk, c - (depth0 - exit_speed * kk * step)


@njit(cache=True)
def exit_gap(pos, k, c, normal):
    """The worst shortfall max over steps k.. of c - n^T p: how far the path falls short of an
    overlapped plane's exit requirement (exit_target) from its exit step on."""
    worst = -np.inf
    for j in range(k, pos.shape[0]):
        worst = max(worst, c - _dot3(pos[j], normal))
    return worst


# the closures below pickle the kernels they call into their cache keys (jit.stable_uuids)
stable_uuids("fastloop", _dot3, _to_world, _row, _put, exit_target, exit_gap)


_LOOPS: dict[str, Any] = {}


def filter_loop_for(integrators: Any) -> Any:
    """The compiled iteration, fallback search and family bisection for one model's
    integrators (dynamics.Integrators), made once per dynamics kernel: (loop, search,
    bisect)."""
    if integrators.tag not in _LOOPS:
        _LOOPS[integrators.tag] = _make_filter_loop(integrators)
    return _LOOPS[integrators.tag]


def _make_filter_loop(integrators: Any) -> Any:
    """The iteration compiled around one model's integrators: its closures are named with the
    kernel's tag (dynamics.kernel_tag), so two models never share a cache entry or a symbol."""
    rk4_into = integrators.rk4_into
    gradients_into = integrators.gradients_into
    tag = integrators.tag
    # numba invalidates a cached function when its own file changes, not when a function it
    # calls from another file does: the loop calls geometry's and qp's kernels, so their files'
    # stamps go into the UUID of `predict`, which the loop's cache key pickles
    stamp = hashlib.sha256(
        ":".join(
            [integrators.stamp, *(kernel_stamp(k) for k in (geometry.first_contact, solve_du))]
        ).encode()
    ).hexdigest()[:12]

    def predict(xh, u, prm, step, n, p0, rot, level, pos_h, vel_h, pos_w, vel_w):
        rk4_into(xh, u, prm, step, n, pos_h, vel_h)
        _to_world(pos_h, vel_h, p0, rot, level, pos_w, vel_w)

    predict = compile_tagged(predict, tag, stamp)

    def loop(
        xh,
        p0,
        rot,
        level,
        u0,
        u_lo,
        u_hi,
        prm,
        step,
        n,
        hdiff,
        world,
        offset,
        sample,
        rho,
        tol,
        slack_c,
        progress_tol,
        same_tol,
        viol_tol,
        max_it,
        bounds_in_solve,
        deepest,
        vel_con,
        tv,
        exit_k,
        exit_speed,
        warm,
        use_warm,
        lin,
        init_q,
        init_n,
        tz,
        box_rows,
    ):
        """One call of SafetyFilter's iteration; see filter.py's Python loop for the steps.

        world: the first-contact arrays of World (tris, normals, has_face, two_sided,
        centres, radii, grid origin, cell size, dims, cell_start, cell_tris, cell_spheres,
        marks, stamp); offset: the thesis's offset faces instead of the swept sphere;
        sample: the steps of the path the collision test uses (empty: every step).
        Returns (du, iterations, feasible, violation, contact_left, nonfinite (a path or
        a sensitivity held a NaN or an inf: nothing is cleared), (n_box, n_rows),
        (a, b, kind, point, normal, offset, contact_time, eval_time), safe_path,
        nominal_path): rows n_box..n_rows of the record are the halfspaces.
        """
        (tris, nrm, has_face, two_sided, centers, radii, origin, cell_h, dims, cell_start,
         cell_tris, cell_spheres, marks, stamp) = world  # fmt: skip
        m = u0.shape[0]
        kk = n
        pos_h = np.empty((kk + 1, 3))
        vel_h = np.empty((kk + 1, 3))
        pos_w = np.empty((kk + 1, 3))
        vel_w = np.empty((kk + 1, 3))
        gp = np.empty((kk + 1, 3, m))
        gv = np.empty((kk + 1, 3, m))
        u_cur = u0.copy()
        predict(xh, u_cur, prm, step, n, p0, rot, level, pos_h, vel_h, pos_w, vel_w)
        nominal = pos_w.copy()
        g_upto = -1
        n_init = init_q.shape[0]
        # at most n_init planes in the first pass; then per solve the overlapped planes again,
        # the new contact and every plane seen before it, position and velocity rows each
        cap = 2 * m + 2 * (n_init + max_it * (n_init + max_it + 2))
        az = np.empty((cap, m))
        bz = np.empty(cap)
        soft = np.ones(cap)
        kind = np.zeros(cap, dtype=np.int64)
        cq = np.empty((cap, 3))
        cn = np.empty((cap, 3))
        cc = np.empty(cap)
        ctc = np.empty(cap)
        cte = np.empty(cap)
        record = (az, bz, kind, cq, cn, cc, ctc, cte)
        n_rows = 0
        if bounds_in_solve:
            n_rows = 2 * m
            for r in range(n_rows):
                for j in range(m):
                    az[r, j] = box_rows[r, j]
            for j in range(m):
                bz[j] = u_lo[j] - u0[j]
                bz[m + j] = -(u_hi[j] - u0[j])
            for r in range(n_rows):
                soft[r] = 0.0
        n_box = n_rows
        du = np.zeros(m)
        n_pmax = n_init + max_it + 2
        pq = np.empty((n_pmax, 3))
        pn = np.empty((n_pmax, 3))
        pt = np.empty(n_pmax)
        pc = np.empty(n_pmax)
        pk = np.empty(n_pmax, dtype=np.int64)
        # the planes overlapped at t = 0: each one's exit requirement (exit_target); those the
        # operator's own path does not meet are constrained first, linearized at lin (the last
        # answer, or hover: never where a saturating model's input has no effect left)
        ek = np.empty(n_init, dtype=np.int64)
        ec = np.empty(n_init)
        force = False
        n_pend = 0
        for i in range(n_init):
            c0 = _dot3(init_n[i], init_q[i]) + rho + slack_c
            ek[i], ec[i] = exit_target(c0, c0 - _dot3(init_n[i], p0), exit_k, step, kk, exit_speed)
            if exit_gap(pos_w, ek[i], ec[i], init_n[i]) > progress_tol:
                pq[n_pend] = init_q[i]
                pn[n_pend] = init_n[i]
                pt[n_pend] = 0.0
                n_pend += 1
        if n_pend > 0:
            for j in range(m):
                du[j] = lin[j] - u0[j]
                u_cur[j] = lin[j]
            predict(xh, u_cur, prm, step, n, p0, rot, level, pos_h, vel_h, pos_w, vel_w)
            force = True
        sq = np.empty((max_it + 2, 3))
        sn = np.empty((max_it + 2, 3))
        st = np.empty(max_it + 2)
        sc = np.empty(max_it + 2)
        sk = np.empty(max_it + 2, dtype=np.int64)
        n_seen = 0
        iterations = 0
        feasible = True
        violation = 0.0
        contact_left = False
        unmet = False  # the last path still misses an overlapped plane's exit requirement
        nonfinite = False
        q = np.zeros(3)
        normal = np.zeros(3)
        a_row = np.empty(m)
        v_row = np.empty(m)
        n_sample = sample.shape[0]
        pts = np.empty((max(n_sample, 1), 3))
        while True:
            if n_pend == 0:
                slack = violation if (not feasible and violation < rho) else 0.0
                ks = -1
                s = 0.0
                if n_sample > 0:  # the path's points the collision test uses
                    for j in range(n_sample):
                        for i in range(3):
                            pts[j, i] = pos_w[sample[j], i]
                else:
                    pts = pos_w
                radius = rho - tol - slack
                if tris.shape[0] > 0 and offset:
                    ks, s, _, qc, nc = geometry.first_contact_offset(
                        pts, tris, nrm, has_face, two_sided, origin, cell_h, dims, cell_start,
                        cell_tris, marks, stamp, radius,
                    )  # fmt: skip
                    for i in range(3):
                        q[i] = qc[i]
                        normal[i] = nc[i]
                elif tris.shape[0] > 0:
                    ks, s, _, qc = geometry.first_contact(
                        pts, tris, nrm, has_face, centers, radii, origin, cell_h, dims,
                        cell_start, cell_tris, cell_spheres, marks, stamp, radius,
                    )  # fmt: skip
                    for i in range(3):
                        q[i] = qc[i]
                if ks == geometry.NONFINITE:  # a path not finite is never clear
                    nonfinite = True
                    break
                contact_left = ks >= 0
                # the overlapped planes that the current path leaves too late, or re-enters
                # (by more than the violation accepted): solved for again, linearized at
                # this iterate
                for i in range(n_init):
                    if exit_gap(pos_w, ek[i], ec[i], init_n[i]) > slack_c + slack:
                        pq[n_pend] = init_q[i]
                        pn[n_pend] = init_n[i]
                        pt[n_pend] = 0.0
                        n_pend += 1
                unmet = n_pend > 0
                if (not contact_left and not unmet) or iterations >= max_it:
                    break
                if contact_left:
                    if not offset:
                        # the unit normal from the touched point to the centre at contact
                        nn = 0.0
                        for i in range(3):
                            normal[i] = (pts[ks, i] + s * (pts[ks + 1, i] - pts[ks, i])) - q[i]
                            nn += normal[i] * normal[i]
                        nn = math.sqrt(nn)
                        if nn > 1e-12:
                            for i in range(3):
                                normal[i] = normal[i] / nn
                        else:
                            normal[0] = 0.0
                            normal[1] = 0.0
                            normal[2] = 1.0
                    k_a, k_b = ks, ks + 1
                    if n_sample > 0:
                        k_a, k_b = sample[ks], sample[ks + 1]
                    t0 = k_a * step
                    t1 = k_b * step
                    t_c = t0 + s * (t1 - t0)
                    pq[n_pend] = q
                    pn[n_pend] = normal
                    pt[n_pend] = t_c
                    n_pend += 1
                    if iterations == 0 and use_warm:
                        for j in range(m):
                            du[j] = warm[j] - u0[j]
                            u_cur[j] = warm[j]
                        predict(xh, u_cur, prm, step, n, p0, rot, level, pos_h, vel_h, pos_w, vel_w)
                        g_upto = -1
                        force = True
                    if deepest:
                        for i in range(n_seen):
                            if _dot3(sn[i], normal) > 0.9999:
                                dq = (
                                    sn[i, 0] * (sq[i, 0] - q[0])
                                    + sn[i, 1] * (sq[i, 1] - q[1])
                                    + sn[i, 2] * (sq[i, 2] - q[2])
                                )
                                if abs(dq) < 1e-9:
                                    continue
                            worst = -np.inf
                            for k in range(sk[i], kk + 1):
                                worst = max(worst, sc[i] - _dot3(pos_w[k], sn[i]))
                            if worst > slack_c:
                                pq[n_pend] = sq[i]
                                pn[n_pend] = sn[i]
                                pt[n_pend] = st[i]
                                n_pend += 1
                        sq[n_seen] = q
                        sn[n_seen] = normal
                        st[n_seen] = t_c
                        sc[n_seen] = _dot3(normal, q) + rho + slack_c
                        sk[n_seen] = max(1, int(t_c / step))
                        n_seen += 1
            # where each pending plane is constrained: the deepest point from its contact on
            # (an overlapped plane: from its exit step on, against its exit requirement)
            k_need = kk if vel_con else 0
            for i in range(n_pend):
                c = _dot3(pn[i], pq[i]) + rho + slack_c
                k = kk
                k0 = -1
                if pt[i] == 0.0:
                    k, c = exit_target(c, c - _dot3(pn[i], p0), exit_k, step, kk, exit_speed)
                    k0 = k
                elif deepest:
                    k0 = max(1, min(kk, int(pt[i] / step)))
                if deepest and k0 >= 0:
                    kd = -1
                    best = -np.inf
                    for k1 in range(k0, kk + 1):
                        depth = c - _dot3(pos_w[k1], pn[i])
                        if kd < 0 or depth > best:
                            best = depth
                            kd = k1
                    if best > 0:
                        k = kd
                pc[i] = c
                pk[i] = k
                k_need = max(k_need, k)
            if n_pend > 0 and k_need > g_upto:
                gradients_into(xh, u_cur, prm, step, k_need, hdiff, pos_h, vel_h, gp, gv)
                g_upto = k_need
            progress = False
            first_row = n_rows
            for i in range(n_pend):
                k = pk[i]
                c = pc[i]
                _row(gp, k, rot, pn[i], a_row)
                ad = 0.0
                for j in range(m):
                    ad += a_row[j] * du[j]
                b = c - _dot3(pn[i], pos_w[k]) + ad
                _put(record, n_rows, a_row, b, KIND_POSITION, pq[i], pn[i], c, pt[i], k * step)
                n_rows += 1
                if b - ad > violation + progress_tol:
                    progress = True
                if vel_con:
                    # n^T (p(tau) + T_v v(tau)) >= c, linearized like the position row
                    for j in range(m):
                        acc = 0.0
                        for r in range(3):
                            w = (
                                rot[r, 0] * gp[kk, 0, j]
                                + rot[r, 1] * gp[kk, 1, j]
                                + rot[r, 2] * gp[kk, 2, j]
                            )
                            wv = (
                                rot[r, 0] * gv[kk, 0, j]
                                + rot[r, 1] * gv[kk, 1, j]
                                + rot[r, 2] * gv[kk, 2, j]
                            )
                            acc += (w + tv * wv) * pn[i, r]
                        v_row[j] = acc
                    adv = 0.0
                    for j in range(m):
                        adv += v_row[j] * du[j]
                    reach = (
                        pn[i, 0] * (pos_w[kk, 0] + tv * vel_w[kk, 0])
                        + pn[i, 1] * (pos_w[kk, 1] + tv * vel_w[kk, 1])
                        + pn[i, 2] * (pos_w[kk, 2] + tv * vel_w[kk, 2])
                    )
                    bv = c - reach + adv
                    _put(
                        record, n_rows, v_row, bv, KIND_VELOCITY, pq[i], pn[i], c, pt[i], kk * step
                    )
                    n_rows += 1
                    if bv - adv > violation + progress_tol:
                        progress = True
            n_pend = 0
            # sensitivities that are not finite give no halfspace to trust
            for r in range(first_row, n_rows):
                ok = math.isfinite(bz[r])
                for j in range(m):
                    ok = ok and math.isfinite(az[r, j])
                if not ok:
                    nonfinite = True
            if nonfinite:
                break
            if force:
                progress = True
                force = False
            if not progress:
                break
            du_before = du.copy()
            du, feasible, violation = solve_du(
                az[:n_rows].copy(), bz[:n_rows].copy(), soft[:n_rows].copy(), tz, viol_tol
            )
            if not bounds_in_solve:
                for j in range(m):
                    du[j] = min(max(u0[j] + du[j], u_lo[j]), u_hi[j]) - u0[j]
            iterations += 1
            same = True
            for j in range(m):
                if not math.isfinite(du[j]):
                    nonfinite = True
                same = same and abs(du[j] - du_before[j]) <= same_tol
            if nonfinite or same:  # the same iterate: its path, contacts and rows again
                break
            for j in range(m):
                u_cur[j] = u0[j] + du[j]
            predict(xh, u_cur, prm, step, n, p0, rot, level, pos_h, vel_h, pos_w, vel_w)
            g_upto = -1
        rows = (n_box, n_rows)
        return (
            du,
            iterations,
            feasible,
            violation,
            contact_left or unmet,
            nonfinite,
            rows,
            record,
            pos_w,
            nominal,
        )

    loop = compile_tagged(loop, tag, stamp)

    def clear_one(xh, p0, rot, level, u, prm, step, n, world, offset, sample, radius, work):
        """Whether input u's predicted path is clear (a path that is not finite is not), and
        the RK4 steps spent on it: (clear, steps). work: scratch arrays from workspace(n).

        With the swept test at every step, the path is integrated and checked a chunk of
        geometry.CHUNK steps at a time, and dropped at its first contact: a path that collides
        is never finished. (The same contacts as checking the whole path: the swept test of a
        segment does not depend on the others.)"""
        (tris, nrm, has_face, two_sided, centers, radii, origin, cell_h, dims, cell_start,
         cell_tris, cell_spheres, marks, stamp_) = world  # fmt: skip
        pos_h, vel_h, pos_w, vel_w, ph, vh, pw, vw, pts = work
        n_sample = sample.shape[0]
        if n_sample == 0 and not offset and tris.shape[0] > 0:
            x = xh
            k = 0
            spent = 0
            while k < n:
                steps = min(geometry.CHUNK, n - k)
                x = rk4_into(x, u, prm, step, steps, ph, vh)
                spent += steps
                _to_world(ph[: steps + 1], vh[: steps + 1], p0, rot, level, pw, vw)
                ks = geometry.first_contact(
                    pw[: steps + 1], tris, nrm, has_face, centers, radii, origin, cell_h,
                    dims, cell_start, cell_tris, cell_spheres, marks, stamp_, radius,
                )[0]  # fmt: skip
                if ks != -1:
                    return False, spent
                k += steps
            return True, spent
        predict(xh, u, prm, step, n, p0, rot, level, pos_h, vel_h, pos_w, vel_w)
        if n_sample > 0:
            for j in range(n_sample):
                for i in range(3):
                    pts[j, i] = pos_w[sample[j], i]
        else:
            pts = pos_w
        if tris.shape[0] == 0:
            ks = -1 if geometry.finite_prefix(pts) == pts.shape[0] else geometry.NONFINITE
        elif offset:
            ks = geometry.first_contact_offset(
                pts, tris, nrm, has_face, two_sided, origin, cell_h, dims, cell_start,
                cell_tris, marks, stamp_, radius,
            )[0]  # fmt: skip
        else:
            ks = geometry.first_contact(
                pts, tris, nrm, has_face, centers, radii, origin, cell_h, dims,
                cell_start, cell_tris, cell_spheres, marks, stamp_, radius,
            )[0]  # fmt: skip
        return ks == -1, n

    clear_one = compile_tagged(clear_one, tag, stamp)

    def workspace(n, n_sample):
        """clear_one's scratch: the whole path (n + 1 steps) and one chunk, in the heading
        frame and the world's, and the sampled points."""
        ch = geometry.CHUNK
        return (
            np.empty((n + 1, 3)),
            np.empty((n + 1, 3)),
            np.empty((n + 1, 3)),
            np.empty((n + 1, 3)),
            np.empty((ch + 1, 3)),
            np.empty((ch + 1, 3)),
            np.empty((ch + 1, 3)),
            np.empty((ch + 1, 3)),
            np.empty((max(n_sample, 1), 3)),
        )

    workspace = compile_tagged(workspace, tag, stamp)

    def search(xh, p0, rot, level, cand, prm, step, n, world, offset, sample, radius, budget):
        """The fallback search (SafetyFilter._search) in one call: the index into cand (G, m)
        of the first candidate, in order, whose predicted path is clear (clear_one), or -1
        when none is. When the search runs, most candidates collide early (clear_one drops a
        path at its first contact). budget: the most RK4 steps the search may integrate in
        all; it gives up (-1) when they are spent, which bounds its worst case.
        Returns (index, steps integrated)."""
        work = workspace(n, sample.shape[0])
        spent = 0
        for g in range(cand.shape[0]):
            if spent >= budget:
                return -1, spent
            ok, used = clear_one(
                xh, p0, rot, level, cand[g], prm, step, n, world, offset, sample, radius, work
            )
            spent += used
            if ok:
                return g, spent
        return -1, spent

    search = compile_tagged(search, tag, stamp)

    def member_clear(xh, p0, rot, level, base, span, s, u, prm, step, n, world, offset, sample,
                     radius, work):  # fmt: skip
        """Whether the family's input base + s span (written into u) has a clear path."""
        for j in range(base.shape[0]):
            u[j] = base[j] + s * span[j]
        ok = clear_one(xh, p0, rot, level, u, prm, step, n, world, offset, sample, radius, work)
        return ok[0]

    member_clear = compile_tagged(member_clear, tag, stamp)

    def grid_last_clear(xh, p0, rot, level, base, span, lo, end, bisections, guess, u, prm,
                        step, n, world, offset, sample, radius, work):  # fmt: skip
        """search._grid_last_clear compiled: the last clear s of the family's grid on [lo,
        end] (lo clear, end never tried) and the grid's next point above it."""
        if guess < 0.0 or bisections > GALLOP_MAX_BISECTIONS:
            hi = end
            for _ in range(bisections):
                mid = 0.5 * (lo + hi)
                if member_clear(xh, p0, rot, level, base, span, mid, u, prm, step, n, world,
                                offset, sample, radius, work):  # fmt: skip
                    lo = mid
                else:
                    hi = mid
            return lo, hi
        top = 1 << bisections
        grid = np.empty(top + 1)  # the bisection's midpoints, each from its own two ends
        grid[0], grid[top] = lo, end
        half = top // 2
        while half >= 1:
            for k in range(half, top, 2 * half):
                grid[k] = 0.5 * (grid[k - half] + grid[k + half])
            half //= 2
        k0 = 0
        if end - lo > 0.0:
            k0 = math.floor((guess - lo) / (end - lo) * top + 0.5)
        k0 = min(max(k0, 0), top - 1)
        good, bad = 0, top  # grid[good] is clear; grid[bad] is not (or is end: never tried)
        up = True
        if k0 > 0:
            if member_clear(xh, p0, rot, level, base, span, grid[k0], u, prm, step, n, world,
                            offset, sample, radius, work):  # fmt: skip
                good = k0
            else:
                bad = k0
                up = False
        reach = 1
        if up:  # the answer moved out, if at all: double the steps out until one is not clear
            while good + reach < bad:
                k = good + reach
                if member_clear(xh, p0, rot, level, base, span, grid[k], u, prm, step, n, world,
                                offset, sample, radius, work):  # fmt: skip
                    good = k
                    reach *= 2
                else:
                    bad = k
                    break
        else:  # it moved in: double the steps in until one is clear (or the base)
            while bad - reach > good:
                k = bad - reach
                if member_clear(xh, p0, rot, level, base, span, grid[k], u, prm, step, n, world,
                                offset, sample, radius, work):  # fmt: skip
                    good = k
                    break
                bad = k
                reach *= 2
        while bad - good > 1:  # then halve what is left between them
            k = (good + bad) // 2
            if member_clear(xh, p0, rot, level, base, span, grid[k], u, prm, step, n, world,
                            offset, sample, radius, work):  # fmt: skip
                good = k
            else:
                bad = k
        return grid[good], grid[bad]

    grid_last_clear = compile_tagged(grid_last_clear, tag, stamp)

    def bisect(xh, p0, rot, level, base, span, lo, known_clear, bisections, guess, fine_radius,
               prm, step, n, world, offset, sample, radius):  # fmt: skip
        """The last clear input of the family base + s span, s in [lo, 1], in one call
        (SafetyFilter._scaled_start): (whether base + lo span is clear, s). When it is not, s
        is lo and nothing more is tried; otherwise s is the largest s found clear on the grid
        that `bisections` halvings of [lo, 1] reach (1 itself is never tried), or where no
        point of it above lo is clear and fine_radius > 0, on the grid of as many halvings of
        its first interval, each point checked with the sphere's radius fine_radius.
        known_clear: base + lo span is already known to be clear (it is not checked again).
        guess: where the last call's answer was (s), or negative for none: the search then
        starts there and gallops (search.family_last_clear, of which this is the compiled
        copy): the same s as the bisection's wherever the family's clear inputs are one
        interval from its base, in 2 checks instead of `bisections` when the answer did not
        move."""
        work = workspace(n, sample.shape[0])
        u = np.empty(base.shape[0])
        if not known_clear and not member_clear(
            xh, p0, rot, level, base, span, lo, u, prm, step, n, world, offset, sample, radius, work
        ):
            return False, lo
        s, above = grid_last_clear(xh, p0, rot, level, base, span, lo, 1.0, bisections,
                                   guess, u, prm, step, n, world, offset, sample, radius,
                                   work)  # fmt: skip
        if fine_radius > 0.0 and s == lo and above < 1.0:
            s, above = grid_last_clear(xh, p0, rot, level, base, span, lo, above, bisections,
                                       guess, u, prm, step, n, world, offset, sample,
                                       fine_radius, work)  # fmt: skip
        return True, s

    bisect = compile_tagged(bisect, tag, stamp)

    return loop, search, bisect
