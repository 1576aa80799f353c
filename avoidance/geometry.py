"""Compiled geometry kernels (numba): distances, swept sphere against triangles, the grid query.

Triangles are an array tris (N, 3, 3) of vertices k0, k1, k2 (eq. 4.12), with unit normals
nrm (N, 3) (zero for a degenerate triangle, which keeps its edges and vertices as obstacles).
The grid is a uniform index: cell (i, j, k) of size h from origin holds the triangles whose
bounding box overlaps it, as CSR arrays cell_start (n_cells + 1,) and cell_tris (M,).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

NO_HIT = 2.0  # a sweep parameter above 1 means no contact on the segment
# first_contact's segment index for a path that is clear up to a point that is not finite:
# what lies beyond is unknown, so it is not clear either
NONFINITE = -2


@njit(cache=True)
def finite_prefix(path):
    """How many of the points of path (K+1, 3) before the first one with a NaN or an inf."""
    for k in range(path.shape[0]):
        for i in range(3):
            if not math.isfinite(path[k, i]):
                return k
    return path.shape[0]


@njit(cache=True, inline="always")
def _dot(ax: float, ay: float, az: float, bx: float, by: float, bz: float) -> float:
    return ax * bx + ay * by + az * bz


@njit(cache=True)
def closest_point_into(p, a, b, c, out):
    """Write the point of triangle abc closest to p into out (Ericson, Real-Time Collision
    Detection 5.1.5)."""
    abx, aby, abz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    acx, acy, acz = c[0] - a[0], c[1] - a[1], c[2] - a[2]
    apx, apy, apz = p[0] - a[0], p[1] - a[1], p[2] - a[2]
    d1 = _dot(abx, aby, abz, apx, apy, apz)
    d2 = _dot(acx, acy, acz, apx, apy, apz)
    if d1 <= 0.0 and d2 <= 0.0:
        out[:] = a
        return
    bpx, bpy, bpz = p[0] - b[0], p[1] - b[1], p[2] - b[2]
    d3 = _dot(abx, aby, abz, bpx, bpy, bpz)
    d4 = _dot(acx, acy, acz, bpx, bpy, bpz)
    if d3 >= 0.0 and d4 <= d3:
        out[:] = b
        return
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        den = d1 - d3
        v = d1 / den if den != 0.0 else 0.0
        out[0] = a[0] + v * abx
        out[1] = a[1] + v * aby
        out[2] = a[2] + v * abz
        return
    cpx, cpy, cpz = p[0] - c[0], p[1] - c[1], p[2] - c[2]
    d5 = _dot(abx, aby, abz, cpx, cpy, cpz)
    d6 = _dot(acx, acy, acz, cpx, cpy, cpz)
    if d6 >= 0.0 and d5 <= d6:
        out[:] = c
        return
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        den = d2 - d6
        w = d2 / den if den != 0.0 else 0.0
        out[0] = a[0] + w * acx
        out[1] = a[1] + w * acy
        out[2] = a[2] + w * acz
        return
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        den = (d4 - d3) + (d5 - d6)
        w = (d4 - d3) / den if den != 0.0 else 0.0
        out[0] = b[0] + w * (c[0] - b[0])
        out[1] = b[1] + w * (c[1] - b[1])
        out[2] = b[2] + w * (c[2] - b[2])
        return
    den = va + vb + vc
    if den == 0.0:  # degenerate triangle: fall back to the nearest vertex
        out[:] = a
        return
    inv = 1.0 / den
    v = vb * inv
    w = vc * inv
    out[0] = a[0] + abx * v + acx * w
    out[1] = a[1] + aby * v + acy * w
    out[2] = a[2] + abz * v + acz * w


@njit(cache=True)
def closest_point_triangle(p, a, b, c):
    """The point of triangle abc closest to p, as a new array (3,)."""
    out = np.empty(3)
    closest_point_into(p, a, b, c, out)
    return out


@njit(cache=True)
def _inside_triangle(qx, qy, qz, a, b, c, n):
    """Whether the point q on the plane of abc (unit normal n) lies in the triangle."""
    # sign of each edge's cross product along n (barycentric conditions of eq. 4.14)
    ex, ey, ez = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    px, py, pz = qx - a[0], qy - a[1], qz - a[2]
    if _dot(n[0], n[1], n[2], ey * pz - ez * py, ez * px - ex * pz, ex * py - ey * px) < -1e-12:
        return False
    ex, ey, ez = c[0] - b[0], c[1] - b[1], c[2] - b[2]
    px, py, pz = qx - b[0], qy - b[1], qz - b[2]
    if _dot(n[0], n[1], n[2], ey * pz - ez * py, ez * px - ex * pz, ex * py - ey * px) < -1e-12:
        return False
    ex, ey, ez = a[0] - c[0], a[1] - c[1], a[2] - c[2]
    px, py, pz = qx - c[0], qy - c[1], qz - c[2]
    return _dot(n[0], n[1], n[2], ey * pz - ez * py, ez * px - ex * pz, ex * py - ey * px) >= -1e-12


@njit(cache=True)
def _sphere_entry(p0, d, v, rho):
    """First s in [0, 1] at which |p0 + s d - v| = rho, coming from outside; NO_HIT if none."""
    mx, my, mz = p0[0] - v[0], p0[1] - v[1], p0[2] - v[2]
    aa = _dot(d[0], d[1], d[2], d[0], d[1], d[2])
    if aa < 1e-24:
        return NO_HIT
    bb = 2.0 * _dot(mx, my, mz, d[0], d[1], d[2])
    cc = _dot(mx, my, mz, mx, my, mz) - rho * rho
    if cc < 0.0:
        return NO_HIT
    disc = bb * bb - 4.0 * aa * cc
    if disc < 0.0:
        return NO_HIT
    s = (-bb - math.sqrt(disc)) / (2.0 * aa)
    if s < 0.0 or s > 1.0:
        return NO_HIT
    return s


@njit(cache=True)
def _capsule_entry(p0, d, e0, e1, rho):
    """First (s, lambda) at which p0 + s d is rho from the edge's interior point e0 + lambda e."""
    ex, ey, ez = e1[0] - e0[0], e1[1] - e0[1], e1[2] - e0[2]
    ee = _dot(ex, ey, ez, ex, ey, ez)
    if ee < 1e-24:
        return NO_HIT, 0.0
    mx, my, mz = p0[0] - e0[0], p0[1] - e0[1], p0[2] - e0[2]
    md = _dot(mx, my, mz, ex, ey, ez) / ee
    dd = _dot(d[0], d[1], d[2], ex, ey, ez) / ee
    mpx, mpy, mpz = mx - md * ex, my - md * ey, mz - md * ez
    dpx, dpy, dpz = d[0] - dd * ex, d[1] - dd * ey, d[2] - dd * ez
    aa = _dot(dpx, dpy, dpz, dpx, dpy, dpz)
    if aa < 1e-24:
        return NO_HIT, 0.0
    bb = 2.0 * _dot(mpx, mpy, mpz, dpx, dpy, dpz)
    cc = _dot(mpx, mpy, mpz, mpx, mpy, mpz) - rho * rho
    if cc < 0.0:
        return NO_HIT, 0.0
    disc = bb * bb - 4.0 * aa * cc
    if disc < 0.0:
        return NO_HIT, 0.0
    s = (-bb - math.sqrt(disc)) / (2.0 * aa)
    if s < 0.0 or s > 1.0:
        return NO_HIT, 0.0
    lam = md + s * dd
    if lam < 0.0 or lam > 1.0:
        return NO_HIT, 0.0
    return s, lam


@njit(cache=True)
def sweep_triangle(p0, d, a, b, c, n, has_face, rho, q_out):
    """First s in [0, 1] at which the sphere of radius rho at p0 + s d touches triangle abc.

    The triangle is two-sided. Faces, the three edges and the three vertices are tested, so
    the offset surface is exact (rounded at edges and vertices, no seams). Writes the contact
    point on the triangle into q_out. Returns NO_HIT when the segment stays clear.
    """
    best = NO_HIT
    if has_face:
        h0 = _dot(n[0], n[1], n[2], p0[0] - a[0], p0[1] - a[1], p0[2] - a[2])
        hd = _dot(n[0], n[1], n[2], d[0], d[1], d[2])
        h1 = h0 + hd
        if (h0 > rho and h1 > rho) or (h0 < -rho and h1 < -rho):
            return NO_HIT  # the segment stays farther than rho from the triangle's plane
        sig = 1.0 if h0 >= 0.0 else -1.0
        sh0 = sig * h0
        shd = sig * hd
        if sh0 >= rho and shd < 0.0:
            s = (sh0 - rho) / (-shd)
            if s <= 1.0:
                cx = p0[0] + s * d[0] - sig * rho * n[0]
                cy = p0[1] + s * d[1] - sig * rho * n[1]
                cz = p0[2] + s * d[2] - sig * rho * n[2]
                if _inside_triangle(cx, cy, cz, a, b, c, n):
                    best = s
                    q_out[0] = cx
                    q_out[1] = cy
                    q_out[2] = cz
    for e in range(3):
        if e == 0:
            e0, e1 = a, b
        elif e == 1:
            e0, e1 = b, c
        else:
            e0, e1 = c, a
        s, lam = _capsule_entry(p0, d, e0, e1, rho)
        if s < best:
            best = s
            for i in range(3):
                q_out[i] = e0[i] + lam * (e1[i] - e0[i])
    for e in range(3):
        v = a if e == 0 else (b if e == 1 else c)
        s = _sphere_entry(p0, d, v, rho)
        if s < best:
            best = s
            for i in range(3):
                q_out[i] = v[i]
    return best


@njit(cache=True)
def _cell_range(lo, hi, origin, h, dims, out):
    """Cell index ranges [out[2i], out[2i+1]] overlapping the box lo..hi; False if none."""
    for i in range(3):
        a = math.floor((lo[i] - origin[i]) / h)
        b = math.floor((hi[i] - origin[i]) / h)
        if b < 0 or a >= dims[i]:
            return False
        out[2 * i] = max(a, 0)
        out[2 * i + 1] = min(b, dims[i] - 1)
    return True


@njit(cache=True, inline="always")
def _far_from_segment(p0, d, dd, c, reach):
    """Whether point c is farther than reach from the segment p0 + s d, s in [0, 1]."""
    mx, my, mz = c[0] - p0[0], c[1] - p0[1], c[2] - p0[2]
    s = 0.0
    if dd > 0.0:
        s = min(1.0, max(0.0, (mx * d[0] + my * d[1] + mz * d[2]) / dd))
    ex, ey, ez = mx - s * d[0], my - s * d[1], mz - s * d[2]
    return ex * ex + ey * ey + ez * ez > reach * reach


CHUNK = 8  # segments per chunk of the path in first_contact


@njit(cache=True)
def first_contact(
    path,
    tris,
    nrm,
    has_face,
    centers,
    radii,
    origin,
    h,
    dims,
    cell_start,
    cell_tris,
    cell_spheres,
    marks,
    stamp,
    rho,
):
    """The first contact of a sphere of radius rho moving along the polyline path (K+1, 3).

    Returns (segment k, parameter s in [0, 1], triangle index, contact point q (3,)), with k =
    -1 when the path is clear, and k = NONFINITE when it is clear only up to a point that is not
    finite (a contact before that point is reported as usual). centers (N, 3) and radii (N,)
    bound each triangle by a sphere. The path is taken in chunks of CHUNK segments: the
    triangles of the grid cells a chunk overlaps are kept if their bounding sphere comes within
    rho of the chunk's own bounding sphere, and only those are tested against each segment of
    the chunk, first by bounding sphere, then exactly. cell_spheres (M, 4) holds the bounding
    sphere (centre, radius) of each entry of cell_tris. marks (N,) and stamp (1,) int64 are
    scratch.
    """
    q = np.empty(3)
    qb = np.zeros(3)
    cp = np.empty(3)
    lo = np.empty(3)
    hi = np.empty(3)
    d = np.empty(3)
    cc = np.empty(3)
    rng = np.empty(6, dtype=np.int64)
    cand = np.empty(64, dtype=np.int64)
    ny = dims[1]
    nz = dims[2]
    n_tris = tris.shape[0]
    n_ok = finite_prefix(path)
    n_seg = n_ok - 1
    for k0 in range(0, n_seg, CHUNK):
        k1 = min(k0 + CHUNK, n_seg)
        for i in range(3):
            lo[i] = np.inf
            hi[i] = -np.inf
        for k in range(k0, k1 + 1):
            for i in range(3):
                lo[i] = min(lo[i], path[k, i])
                hi[i] = max(hi[i], path[k, i])
        rc2 = 0.0
        for i in range(3):
            cc[i] = 0.5 * (lo[i] + hi[i])
        for k in range(k0, k1 + 1):
            r2 = (path[k, 0] - cc[0]) ** 2 + (path[k, 1] - cc[1]) ** 2 + (path[k, 2] - cc[2]) ** 2
            rc2 = max(rc2, r2)
        rc = math.sqrt(rc2)
        for i in range(3):
            lo[i] -= rho
            hi[i] += rho
        if not _cell_range(lo, hi, origin, h, dims, rng):
            continue
        n_cand = 0
        n_cells = (rng[1] - rng[0] + 1) * (rng[3] - rng[2] + 1) * (rng[5] - rng[4] + 1)
        if n_cells > n_tris:
            # fewer triangles than cells to visit (a few large walls, a slow chunk with a
            # wide clearance: 512 cells of 0.25 m for a 2 m box): every triangle's bounding
            # sphere instead, the same test; the candidates then come in index order, which
            # the tie rule below makes irrelevant
            for t in range(n_tris):
                reach = rc + rho + radii[t]
                ct = centers[t]
                if (ct[0] - cc[0]) ** 2 + (ct[1] - cc[1]) ** 2 + (
                    ct[2] - cc[2]
                ) ** 2 > reach * reach:
                    continue
                if n_cand == cand.shape[0]:
                    grown = np.empty(2 * n_cand, dtype=np.int64)
                    grown[:n_cand] = cand
                    cand = grown
                cand[n_cand] = t
                n_cand += 1
        else:
            stamp[0] += 1
            st = stamp[0]
            for ci in range(rng[0], rng[1] + 1):
                for cj in range(rng[2], rng[3] + 1):
                    for ck in range(rng[4], rng[5] + 1):
                        cell = (ci * ny + cj) * nz + ck
                        for idx in range(cell_start[cell], cell_start[cell + 1]):
                            # the bounding sphere, stored in cell order: read in sequence
                            sph = cell_spheres[idx]
                            reach = rc + rho + sph[3]
                            if (sph[0] - cc[0]) ** 2 + (sph[1] - cc[1]) ** 2 + (
                                sph[2] - cc[2]
                            ) ** 2 > reach * reach:
                                continue
                            t = cell_tris[idx]
                            if marks[t] == st:
                                continue
                            marks[t] = st
                            if n_cand == cand.shape[0]:
                                grown = np.empty(2 * n_cand, dtype=np.int64)
                                grown[:n_cand] = cand
                                cand = grown
                            cand[n_cand] = t
                            n_cand += 1
        if n_cand == 0:
            continue
        # the chunk's chord and how far its points stray from it: a triangle farther than
        # rho + dev from the chord cannot touch any of the chunk's segments
        a0 = path[k0]
        for i in range(3):
            d[i] = path[k1, i] - a0[i]
        dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
        dev = 0.0
        for k in range(k0 + 1, k1):
            sk = 0.0
            mx, my, mz = path[k, 0] - a0[0], path[k, 1] - a0[1], path[k, 2] - a0[2]
            if dd > 0.0:
                sk = min(1.0, max(0.0, (mx * d[0] + my * d[1] + mz * d[2]) / dd))
            ex, ey, ez = mx - sk * d[0], my - sk * d[1], mz - sk * d[2]
            dev = max(dev, math.sqrt(ex * ex + ey * ey + ez * ez))
        wide = rho + dev
        n_near = 0
        for j in range(n_cand):
            t = cand[j]
            if _far_from_segment(a0, d, dd, centers[t], wide + radii[t]):
                continue
            tri = tris[t]
            if has_face[t]:
                nt = nrm[t]
                g0 = (
                    (a0[0] - tri[0, 0]) * nt[0]
                    + (a0[1] - tri[0, 1]) * nt[1]
                    + (a0[2] - tri[0, 2]) * nt[2]
                )
                g1 = g0 + d[0] * nt[0] + d[1] * nt[1] + d[2] * nt[2]
                if (g0 > wide and g1 > wide) or (g0 < -wide and g1 < -wide):
                    continue  # the chord stays farther than wide from the triangle's plane
            closest_point_into(a0, tri[0], tri[1], tri[2], cp)
            near = (a0[0] - cp[0]) ** 2 + (a0[1] - cp[1]) ** 2 + (a0[2] - cp[2]) ** 2 < wide * wide
            if not near:
                near = (
                    sweep_triangle(a0, d, tri[0], tri[1], tri[2], nrm[t], has_face[t], wide, q)
                    <= 1.0
                )
            if near:
                cand[n_near] = t
                n_near += 1
        for k in range(k0, k1):
            p0 = path[k]
            for i in range(3):
                d[i] = path[k + 1, i] - p0[i]
            dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
            best = NO_HIT
            best_t = -1
            for j in range(n_near):
                t = cand[j]
                if _far_from_segment(p0, d, dd, centers[t], rho + radii[t]):
                    continue
                tri = tris[t]
                s = sweep_triangle(p0, d, tri[0], tri[1], tri[2], nrm[t], has_face[t], rho, q)
                # the earliest contact; of two at the same instant (an edge two triangles
                # share) the lower index, whatever order the candidates came in
                if s < best or (s == best and t < best_t):
                    best = s
                    best_t = t
                    qb[:] = q
            if best_t >= 0:
                return k, best, best_t, qb
    if n_ok < path.shape[0]:
        return NONFINITE, NO_HIT, -1, qb
    return -1, NO_HIT, -1, qb


@njit(cache=True)
def near_triangles(
    p, radius, tris, origin, h, dims, cell_start, cell_tris, cell_spheres, marks, stamp, max_out
):
    """Triangles closer to p than radius, nearest first, at most max_out.

    Returns (indices (n,), distances (n,), closest points (n, 3)). cell_spheres (M, 4) bounds
    each entry of cell_tris, for a rejection before the exact distance.
    """
    q = np.empty(3)
    lo = np.empty(3)
    hi = np.empty(3)
    rng = np.empty(6, dtype=np.int64)
    for i in range(3):
        lo[i] = p[i] - radius
        hi[i] = p[i] + radius
    idx_out = np.empty(max_out, dtype=np.int64)
    dist_out = np.empty(max_out)
    q_out = np.empty((max_out, 3))
    n = 0
    if not _cell_range(lo, hi, origin, h, dims, rng):
        return idx_out[:0], dist_out[:0], q_out[:0]
    stamp[0] += 1
    st = stamp[0]
    ny = dims[1]
    nz = dims[2]
    for ci in range(rng[0], rng[1] + 1):
        for cj in range(rng[2], rng[3] + 1):
            for ck in range(rng[4], rng[5] + 1):
                cell = (ci * ny + cj) * nz + ck
                for idx in range(cell_start[cell], cell_start[cell + 1]):
                    sph = cell_spheres[idx]
                    reach = radius + sph[3]
                    if (sph[0] - p[0]) ** 2 + (sph[1] - p[1]) ** 2 + (
                        sph[2] - p[2]
                    ) ** 2 >= reach * reach:
                        continue
                    t = cell_tris[idx]
                    if marks[t] == st:
                        continue
                    marks[t] = st
                    tri = tris[t]
                    closest_point_into(p, tri[0], tri[1], tri[2], q)
                    dd = math.sqrt((p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2 + (p[2] - q[2]) ** 2)
                    if dd >= radius:
                        continue
                    # insertion into the sorted list, keeping the nearest max_out
                    j = n if n < max_out else max_out - 1
                    if n == max_out and dd >= dist_out[j]:
                        continue
                    while j > 0 and dist_out[j - 1] > dd:
                        idx_out[j] = idx_out[j - 1]
                        dist_out[j] = dist_out[j - 1]
                        q_out[j] = q_out[j - 1]
                        j -= 1
                    idx_out[j] = t
                    dist_out[j] = dd
                    q_out[j] = q
                    if n < max_out:
                        n += 1
    return idx_out[:n], dist_out[:n], q_out[:n]


@njit(cache=True)
def nearest_distance(
    points, upto, radius, tris, origin, h, dims, cell_start, cell_tris, cell_spheres, marks, stamp
):
    """The nearest any of points[0..upto] (N, 3) comes to a triangle, measured out to radius
    (radius when none is nearer): World.distance's minimum over a path's first points in one
    call. Each query reaches only as far as the nearest found so far (the same minimum).
    Where a query's box spans more grid cells than the world has triangles (a few long walls
    in fine cells: 4,913 cells of 0.25 m for a 2 m reach, against apex-30's 6 triangles),
    every triangle is measured instead of the cells visited: the same minimum, since a
    triangle the grid leaves out is farther than the reach."""
    best = radius
    q = np.empty(3)
    lo = np.empty(3)
    hi = np.empty(3)
    rng = np.empty(6, dtype=np.int64)
    n_tris = tris.shape[0]
    for j in range(min(upto + 1, points.shape[0])):
        p = points[j]
        for i in range(3):
            lo[i] = p[i] - best
            hi[i] = p[i] + best
        if not _cell_range(lo, hi, origin, h, dims, rng):
            continue  # the box misses the grid, which holds every triangle: none within reach
        n_cells = (rng[1] - rng[0] + 1) * (rng[3] - rng[2] + 1) * (rng[5] - rng[4] + 1)
        if n_cells > n_tris:
            for t in range(n_tris):
                tri = tris[t]
                closest_point_into(p, tri[0], tri[1], tri[2], q)
                dd = math.sqrt((p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2 + (p[2] - q[2]) ** 2)
                if dd < best:
                    best = dd
            continue
        _, dist, _ = near_triangles(
            p, best, tris, origin, h, dims, cell_start, cell_tris, cell_spheres, marks,
            stamp, 1,
        )  # fmt: skip
        if dist.shape[0] > 0 and dist[0] < best:
            best = dist[0]
    return best


@njit(cache=True)
def one_sided_part(
    p,
    v,
    d,
    reach,
    horizon_s,
    ahead_max,
    tris,
    origin,
    h,
    dims,
    cell_start,
    cell_tris,
    cell_spheres,
    marks,
    stamp,
    max_out,
):
    """The part of the acceleration d (3,) that does not push a vehicle at p, moving at v,
    away from an obstacle it can reach (avoidance.SafetyFilter._tightening, whose reference
    this is): the triangles within reach of p, or farther by what the vehicle closes on them
    over horizon_s (the query reaching at most ahead_max beyond reach), nearest first (at most
    max_out); the component of d along each one's outward direction (from its nearest point
    to p) is removed where it is positive. A new array (3,)."""
    out = d.copy()
    speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    ahead = min(speed * horizon_s, ahead_max)
    _, dist, pts = near_triangles(
        p,
        reach + ahead,
        tris,
        origin,
        h,
        dims,
        cell_start,
        cell_tris,
        cell_spheres,
        marks,
        stamp,
        max_out,
    )
    for j in range(dist.shape[0]):
        dd = dist[j]
        if not dd > 1e-9:  # (at the surface: no direction)
            continue
        nx = (p[0] - pts[j, 0]) / dd
        ny = (p[1] - pts[j, 1]) / dd
        nz = (p[2] - pts[j, 2]) / dd
        closing = max(0.0, -(nx * v[0] + ny * v[1] + nz * v[2]))
        if not dd <= reach + closing * horizon_s:  # farther than it can fly in time
            continue
        away = out[0] * nx + out[1] * ny + out[2] * nz
        if away > 0.0:
            out[0] -= away * nx
            out[1] -= away * ny
            out[2] -= away * nz
    return out


@njit(cache=True)
def segment_parameter(p0, dx, dy, dz, tri):
    """Moller-Trumbore: the parameter s at which p0 + s (dx, dy, dz) meets triangle tri, or
    -1.0 when the line misses it or runs parallel to it."""
    a = tri[0]
    e1x, e1y, e1z = tri[1, 0] - a[0], tri[1, 1] - a[1], tri[1, 2] - a[2]
    e2x, e2y, e2z = tri[2, 0] - a[0], tri[2, 1] - a[1], tri[2, 2] - a[2]
    px, py, pz = dy * e2z - dz * e2y, dz * e2x - dx * e2z, dx * e2y - dy * e2x
    det = _dot(e1x, e1y, e1z, px, py, pz)
    if abs(det) < 1e-15:
        return -1.0
    inv = 1.0 / det
    tx, ty, tz = p0[0] - a[0], p0[1] - a[1], p0[2] - a[2]
    uu = _dot(tx, ty, tz, px, py, pz) * inv
    if uu < 0.0 or uu > 1.0:
        return -1.0
    qx, qy, qz = ty * e1z - tz * e1y, tz * e1x - tx * e1z, tx * e1y - ty * e1x
    vv = _dot(dx, dy, dz, qx, qy, qz) * inv
    if vv < 0.0 or uu + vv > 1.0:
        return -1.0
    return _dot(e2x, e2y, e2z, qx, qy, qz) * inv


@njit(cache=True)
def segment_crosses(p0, p1, tris, skip, origin, h, dims, cell_start, cell_tris, marks, stamp):
    """Whether the open segment p0-p1 passes through any triangle but `skip` (Moller-Trumbore)."""
    lo = np.empty(3)
    hi = np.empty(3)
    rng = np.empty(6, dtype=np.int64)
    for i in range(3):
        lo[i] = min(p0[i], p1[i])
        hi[i] = max(p0[i], p1[i])
    if not _cell_range(lo, hi, origin, h, dims, rng):
        return False
    stamp[0] += 1
    st = stamp[0]
    dx, dy, dz = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
    ny = dims[1]
    nz = dims[2]
    for ci in range(rng[0], rng[1] + 1):
        for cj in range(rng[2], rng[3] + 1):
            for ck in range(rng[4], rng[5] + 1):
                cell = (ci * ny + cj) * nz + ck
                for idx in range(cell_start[cell], cell_start[cell + 1]):
                    t = cell_tris[idx]
                    if t == skip or marks[t] == st:
                        continue
                    marks[t] = st
                    s = segment_parameter(p0, dx, dy, dz, tris[t])
                    if 1e-9 < s < 1.0 - 1e-9:
                        return True
    return False


@njit(cache=True)
def min_distance_brute(p, tris):
    """Distance from p to the nearest triangle, by scanning all of them (inf when none)."""
    best = np.inf
    for t in range(tris.shape[0]):
        q = closest_point_triangle(p, tris[t, 0], tris[t, 1], tris[t, 2])
        dd = math.sqrt((p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2 + (p[2] - q[2]) ** 2)
        if dd < best:
            best = dd
    return best


@njit(cache=True)
def first_contact_offset(
    path, tris, nrm, has_face, two_sided, origin, h, dims, cell_start, cell_tris, marks, stamp, rho
):
    """The thesis's collision test (sections 4.2 and 4.4): each triangle visible from the
    current position path[0] (eq. 4.5) is offset by rho along its normal and intersected with
    the path's segments as a point (eq. 4.11-4.14); a position already behind an offset face,
    over the face and less than rho behind the face itself, collides at once (eq. 4.15).

    Edges and vertices get no rounding, so there are gaps and wrong normals at seams: this is
    the faithful baseline, not the default. Returns (k, s, triangle, point on the triangle,
    normal) with k = -1 when clear, k = NONFINITE when clear only up to a non-finite point.
    """
    n_ok = finite_prefix(path)
    p0 = path[0]
    q = np.zeros(3)
    nb = np.zeros(3)
    lo = np.empty(3)
    hi = np.empty(3)
    rng = np.empty(6, dtype=np.int64)
    ny = dims[1]
    nz = dims[2]
    for k in range(n_ok - 1):
        a0 = path[k]
        a1 = path[k + 1]
        for i in range(3):
            lo[i] = min(a0[i], a1[i]) - rho
            hi[i] = max(a0[i], a1[i]) + rho
        if not _cell_range(lo, hi, origin, h, dims, rng):
            continue
        stamp[0] += 1
        st = stamp[0]
        best = NO_HIT
        best_t = -1
        for ci in range(rng[0], rng[1] + 1):
            for cj in range(rng[2], rng[3] + 1):
                for ck in range(rng[4], rng[5] + 1):
                    cell = (ci * ny + cj) * nz + ck
                    for idx in range(cell_start[cell], cell_start[cell + 1]):
                        t = cell_tris[idx]
                        if marks[t] == st or not has_face[t]:
                            continue
                        marks[t] = st
                        kk = tris[t, 0]
                        n0, n1, n2 = nrm[t, 0], nrm[t, 1], nrm[t, 2]
                        side = _dot(p0[0] - kk[0], p0[1] - kk[1], p0[2] - kk[2], n0, n1, n2)
                        if two_sided and side < 0.0:
                            n0, n1, n2 = -n0, -n1, -n2
                            side = -side
                        # the point's height above the offset plane at both segment ends
                        h0 = _dot(a0[0] - kk[0], a0[1] - kk[1], a0[2] - kk[2], n0, n1, n2) - rho
                        h1 = _dot(a1[0] - kk[0], a1[1] - kk[1], a1[2] - kk[2], n0, n1, n2) - rho
                        if k == 0 and -2.0 * rho <= h0 <= 0.0:
                            s = 0.0  # eq. 4.15: already behind the offset face
                        elif side > 0.0 and h0 > 0.0 and h1 <= 0.0:
                            s = h0 / (h0 - h1)  # eq. 4.13, visible faces only (eq. 4.5)
                        else:
                            continue
                        if s >= best:
                            continue
                        # foot of the crossing point on the triangle's own plane
                        hs = h0 + s * (h1 - h0) + rho
                        fx = a0[0] + s * (a1[0] - a0[0]) - hs * n0
                        fy = a0[1] + s * (a1[1] - a0[1]) - hs * n1
                        fz = a0[2] + s * (a1[2] - a0[2]) - hs * n2
                        if not _inside_triangle(
                            fx, fy, fz, tris[t, 0], tris[t, 1], tris[t, 2], nrm[t]
                        ):
                            continue
                        best = s
                        best_t = t
                        q[0], q[1], q[2] = fx, fy, fz
                        nb[0], nb[1], nb[2] = n0, n1, n2
        if best_t >= 0:
            return k, best, best_t, q, nb
    if n_ok < path.shape[0]:
        return NONFINITE, NO_HIT, -1, q, nb
    return -1, NO_HIT, -1, q, nb


@njit(cache=True)
def count_crossings(p0, p1, tris):
    """How many triangles the open segment p0-p1 passes through (all triangles scanned)."""
    dx, dy, dz = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
    count = 0
    for t in range(tris.shape[0]):
        s = segment_parameter(p0, dx, dy, dz, tris[t])
        if 0.0 < s < 1.0:
            count += 1
    return count


@njit(cache=True)
def grid_entries(tris, normals, has_face, tmin, tmax, origin, h, dims, cells):
    """The grid's (triangle, cell) pairs: each triangle in the cells of its bounding box that
    its plane passes through (a cell whose centre is within the cell's half-extent along the
    normal; all of the box for a triangle with no face). cells: an int64 buffer, or an empty
    one to count only; returns the count, and with a buffer of that size fills it with
    t * n_cells + cell, triangle by triangle. A diagonal wall then fills a band of cells, not
    its whole bounding box."""
    n_cells = dims[0] * dims[1] * dims[2]
    fill = cells.shape[0] > 0
    count = 0
    for t in range(tris.shape[0]):
        nx, ny, nz = normals[t, 0], normals[t, 1], normals[t, 2]
        reach = 0.5 * h * (abs(nx) + abs(ny) + abs(nz)) * (1.0 + 1e-9) + 1e-12
        d0 = nx * tris[t, 0, 0] + ny * tris[t, 0, 1] + nz * tris[t, 0, 2]
        flat = has_face[t]
        for i in range(tmin[t, 0], tmax[t, 0] + 1):
            cx = origin[0] + (i + 0.5) * h
            for j in range(tmin[t, 1], tmax[t, 1] + 1):
                cy = origin[1] + (j + 0.5) * h
                for k in range(tmin[t, 2], tmax[t, 2] + 1):
                    if flat:
                        cz = origin[2] + (k + 0.5) * h
                        if abs(nx * cx + ny * cy + nz * cz - d0) > reach:
                            continue
                    if fill:
                        cells[count] = t * n_cells + (i * dims[1] + j) * dims[2] + k
                    count += 1
    return count
