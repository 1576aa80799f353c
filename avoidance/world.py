"""The world: obstacles as triangles (N, 3, 3) with unit normals, and a uniform grid index.

A triangle (k0, k1, k2) has the normal (k1 - k0) x (k2 - k0), normalized; builders wind their
triangles so that it points into free space. A world built from a mesh whose winding cannot be
trusted is marked two_sided: its normals are then not used to decide which side is free.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from avoidance import geometry
from avoidance.errors import NonFinitePathError, WorldError

FloatArray = np.ndarray


# what geometry.near_triangles takes after the point and the radius: the triangles, the grid
# (origin, cell size, dims, cell starts, cell triangles), the cells' spheres, the query's marks
NearArgs = tuple[
    FloatArray,
    FloatArray,
    float,
    FloatArray,
    FloatArray,
    FloatArray,
    FloatArray,
    FloatArray,
    FloatArray,
]


@dataclass(frozen=True)
class Contact:
    """Where a sphere moving along a path first touches an obstacle.

    segment: index k of the path segment p_k -> p_k+1; fraction: s in [0, 1] along it;
    triangle: index into World.triangles; center: sphere centre at contact (3,) m;
    point: the touched point on the triangle (3,) m; normal: unit (3,), from point to center.
    """

    segment: int
    fraction: float
    triangle: int
    center: FloatArray
    point: FloatArray
    normal: FloatArray


def _unit_normals(tris: FloatArray) -> tuple[FloatArray, FloatArray]:
    n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    length = np.linalg.norm(n, axis=1)
    scale = np.max(np.abs(tris), axis=(1, 2)) if len(tris) else np.zeros(0)
    has_face = length > 1e-12 * np.maximum(1.0, scale) ** 2
    out = np.zeros_like(n)
    out[has_face] = n[has_face] / length[has_face, None]
    return out, has_face


class World:
    """Triangles with normals, and a grid for queries near a point or a path."""

    def __init__(
        self,
        triangles: object,
        *,
        two_sided: bool = False,
        cell_size: float | None = None,
        name: str = "world",
    ) -> None:
        tris = np.asarray(triangles, dtype=float)
        if tris.size == 0:
            tris = np.zeros((0, 3, 3))
        if tris.ndim != 3 or tris.shape[1:] != (3, 3):
            raise WorldError(f"{name}: triangles must have shape (N, 3, 3), got {tris.shape}")
        if not np.all(np.isfinite(tris)):
            bad = int(np.flatnonzero(~np.all(np.isfinite(tris), axis=(1, 2)))[0])
            raise WorldError(f"{name}: triangle {bad} has non-finite coordinates")
        self.name = name
        self.triangles = np.ascontiguousarray(tris)
        self.normals, self.has_face = _unit_normals(self.triangles)
        self.two_sided = two_sided
        self.degenerate_count = int(np.count_nonzero(~self.has_face))
        self.centers = self.triangles.mean(axis=1)
        self.radii = (
            np.linalg.norm(self.triangles - self.centers[:, None, :], axis=2).max(axis=1)
            if len(tris)
            else np.zeros(0)
        )
        self._marks = np.zeros(len(tris), dtype=np.int64)
        self._stamp = np.zeros(1, dtype=np.int64)
        self._build_grid(cell_size)
        self._cell_spheres = np.ascontiguousarray(
            np.column_stack([self.centers[self.cell_tris], self.radii[self.cell_tris]])
        ).reshape(-1, 4)
        for a in (self.triangles, self.normals, self.has_face, self.centers, self.radii):
            a.setflags(write=False)
        self._near = (self.triangles, *self._grid(), self._cell_spheres, self._marks, self._stamp)

    def __len__(self) -> int:
        return len(self.triangles)

    def __repr__(self) -> str:
        return f"World({self.name!r}, {len(self)} triangles, cell {self.cell_size:.2f} m)"

    @classmethod
    def union(cls, *parts: FloatArray, name: str = "world", two_sided: bool = False) -> World:
        arrays = [np.asarray(p, dtype=float).reshape(-1, 3, 3) for p in parts]
        return cls(
            np.concatenate(arrays) if arrays else np.zeros((0, 3, 3)),
            name=name,
            two_sided=two_sided,
        )

    def _build_grid(self, cell_size: float | None) -> None:
        tris = self.triangles
        if len(tris) == 0:
            self.origin = np.zeros(3)
            self.cell_size = 1.0
            self.dims = np.ones(3, dtype=np.int64)
            self.cell_start = np.zeros(2, dtype=np.int64)
            self.cell_tris = np.zeros(0, dtype=np.int64)
            return
        lo = tris.min(axis=(0, 1))
        hi = tris.max(axis=(0, 1))
        extent = np.maximum(hi - lo, 1e-6)
        h = float(cell_size) if cell_size else 0.25
        if not h > 0:
            raise WorldError(f"{self.name}: cell size must be positive, got {cell_size}")
        # keep the grid under about four million cells whatever the extent
        while np.prod(np.floor(extent / h) + 1) > 4_000_000:
            h *= 1.5
        dims = (np.floor(extent / h) + 1).astype(np.int64)
        tmin = np.clip(np.floor((tris.min(axis=1) - lo) / h).astype(np.int64), 0, dims - 1)
        tmax = np.clip(np.floor((tris.max(axis=1) - lo) / h).astype(np.int64), 0, dims - 1)
        empty = np.zeros(0, dtype=np.int64)
        args = (self.normals, self.has_face, tmin, tmax, lo, h, dims)
        entries = np.zeros(geometry.grid_entries(tris, *args, empty), dtype=np.int64)
        geometry.grid_entries(tris, *args, entries)
        n_cells = int(dims.prod())
        owner, cell = np.divmod(entries, n_cells)
        order = np.argsort(cell, kind="stable")
        self.origin = lo
        self.cell_size = h
        self.dims = dims
        self.cell_tris = np.ascontiguousarray(owner[order].astype(np.int64))
        self.cell_start = np.zeros(n_cells + 1, dtype=np.int64)
        np.cumsum(np.bincount(cell, minlength=n_cells), out=self.cell_start[1:])

    # ---- queries -------------------------------------------------------------------------

    def _grid(self) -> tuple[FloatArray, float, FloatArray, FloatArray, FloatArray]:
        return self.origin, self.cell_size, self.dims, self.cell_start, self.cell_tris

    def first_contact(
        self, path: FloatArray, radius: float, method: str = "swept"
    ) -> Contact | None:
        """The first contact of a sphere of `radius` moving along path (K+1, 3), or None.

        method "swept": the exact swept sphere against faces, edges and vertices (two-sided);
        "offset": the thesis's faces offset along their normals, visible faces only.
        A triangle the sphere already overlaps at path[0] is not reported by "swept": ask
        near() for those (the filter does, section 4.4.2). A path with a NaN or an inf is never
        clear: the first contact before its first non-finite point, or NonFinitePathError.
        """
        pts = np.ascontiguousarray(path, dtype=float)
        if not np.isfinite(pts).all() and (len(self) == 0 or len(pts) < 2):
            raise NonFinitePathError(int(geometry.finite_prefix(pts)) if len(pts) else 0)
        if len(self) == 0 or len(pts) < 2:
            return None
        if method == "offset":
            k, s, t, q, n = geometry.first_contact_offset(
                pts,
                self.triangles,
                self.normals,
                self.has_face,
                self.two_sided,
                *self._grid(),
                self._marks,
                self._stamp,
                float(radius),
            )
            if k == geometry.NONFINITE:
                raise NonFinitePathError(int(geometry.finite_prefix(pts)))
            if k < 0:
                return None
            center = pts[k] + s * (pts[k + 1] - pts[k])
            return Contact(int(k), float(s), int(t), center, q.copy(), n.copy())
        if method != "swept":
            raise ValueError(f"unknown collision method {method!r}; known: swept, offset")
        k, s, t, q = geometry.first_contact(
            pts,
            self.triangles,
            self.normals,
            self.has_face,
            self.centers,
            self.radii,
            *self._grid(),
            self._cell_spheres,
            self._marks,
            self._stamp,
            float(radius),
        )
        if k == geometry.NONFINITE:
            raise NonFinitePathError(int(geometry.finite_prefix(pts)))
        if k < 0:
            return None
        center = pts[k] + s * (pts[k + 1] - pts[k])
        return Contact(int(k), float(s), int(t), center, q.copy(), _unit(center - q))

    def near_args(self) -> NearArgs:
        """The world's arrays as geometry.near_triangles takes them after the point and the
        radius (and a compiled caller of it, geometry.one_sided_part): the triangles, the
        grid, its cells' spheres and the query's marks. The arrays themselves, not copies: the
        marks change with every query."""
        return self._near

    def near(
        self, p: FloatArray, radius: float, max_count: int = 32
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Triangles closer than radius to p, nearest first: (indices, distances, points)."""
        if len(self) == 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros((0, 3))
        return geometry.near_triangles(
            np.ascontiguousarray(p, dtype=float),
            float(radius),
            *self._near,
            int(max_count),
        )

    def distance(self, p: FloatArray, max_distance: float = 5.0) -> float:
        """Distance from p to the nearest obstacle, or max_distance if none is nearer."""
        _, dist, _ = self.near(p, max_distance, 1)
        return float(dist[0]) if len(dist) else float(max_distance)

    def nearest_on(self, path: FloatArray, upto: int, max_distance: float = 5.0) -> float:
        """The nearest path's points 0..upto (K+1, 3) come to an obstacle, or max_distance
        if none comes nearer (the least of distance() over them, in one compiled call)."""
        if len(self) == 0:
            return float(max_distance)
        pts = np.ascontiguousarray(path, dtype=float)
        return float(geometry.nearest_distance(pts, int(upto), float(max_distance), *self._near))

    def segment_crosses(self, p0: FloatArray, p1: FloatArray, skip: int = -1) -> bool:
        """Whether the segment p0-p1 passes through a triangle other than `skip`."""
        if len(self) == 0:
            return False
        return bool(
            geometry.segment_crosses(
                np.ascontiguousarray(p0, dtype=float),
                np.ascontiguousarray(p1, dtype=float),
                self.triangles,
                int(skip),
                *self._grid(),
                self._marks,
                self._stamp,
            )
        )

    def visible(self, p0: FloatArray) -> FloatArray:
        """Eq. 4.5: (p0 - k) . n > 0 for each triangle, as a bool mask (N,)."""
        k = self.triangles[:, 0]
        return np.asarray(((np.asarray(p0, dtype=float) - k) * self.normals).sum(axis=1) > 0)

    def bounds(self) -> tuple[FloatArray, FloatArray]:
        """Lower and upper corners of all triangles' bounding box (zeros when empty)."""
        if len(self) == 0:
            return np.zeros(3), np.zeros(3)
        return self.triangles.min(axis=(0, 1)), self.triangles.max(axis=(0, 1))


def _unit(v: FloatArray) -> FloatArray:
    n = math.sqrt(float(v[0]) ** 2 + float(v[1]) ** 2 + float(v[2]) ** 2)
    if n > 1e-12:
        return v / n
    return np.array([0.0, 0.0, 1.0])


# ---- builders ------------------------------------------------------------------------------

# The 12 triangles of the unit cube [0,1]^3, wound so that normals point outward.
_CUBE_V = np.array(
    [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]],
    dtype=float,
)
_CUBE_F = np.array(
    [
        [0, 2, 1],
        [0, 3, 2],  # z = 0, normal -z
        [4, 5, 6],
        [4, 6, 7],  # z = 1, normal +z
        [0, 1, 5],
        [0, 5, 4],  # y = 0, normal -y
        [3, 7, 6],
        [3, 6, 2],  # y = 1, normal +y
        [0, 4, 7],
        [0, 7, 3],  # x = 0, normal -x
        [1, 2, 6],
        [1, 6, 5],  # x = 1, normal +x
    ]
)


def box(lo: object, hi: object) -> FloatArray:
    """A solid box between corners lo and hi: 12 triangles (12, 3, 3), normals outward."""
    lo_a = np.asarray(lo, dtype=float)
    hi_a = np.asarray(hi, dtype=float)
    if lo_a.shape != (3,) or hi_a.shape != (3,) or np.any(hi_a <= lo_a):
        raise WorldError(f"box needs lo < hi in every axis, got lo={lo_a}, hi={hi_a}")
    return lo_a + _CUBE_V[_CUBE_F] * (hi_a - lo_a)


def room(lo: object, hi: object) -> FloatArray:
    """The inside of a box (floor, ceiling, four walls): 12 triangles, normals inward."""
    return box(lo, hi)[:, ::-1, :].copy()


def rectangle(corner: object, edge1: object, edge2: object) -> FloatArray:
    """A planar rectangle corner + a edge1 + b edge2, a, b in [0, 1]: 2 triangles (2, 3, 3).

    Its normal is edge1 x edge2 (normalized): the side it faces is free space.
    """
    c = np.asarray(corner, dtype=float)
    e1 = np.asarray(edge1, dtype=float)
    e2 = np.asarray(edge2, dtype=float)
    return np.array([[c, c + e1, c + e1 + e2], [c, c + e1 + e2, c + e2]])


def plane(point: object, normal: object, half_size: float = 50.0) -> FloatArray:
    """A square of side 2 half_size centred at point, facing normal: 2 triangles."""
    p = np.asarray(point, dtype=float)
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    t = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    t /= np.linalg.norm(t)
    b = np.cross(n, t)
    return rectangle(p - half_size * (t + b), 2 * half_size * t, 2 * half_size * b)


def convex_hull(points: object) -> FloatArray:
    """The convex hull of points (P, 3) as triangles (T, 3, 3), normals outward."""
    from scipy.spatial import ConvexHull, QhullError

    pts = np.asarray(points, dtype=float)
    try:
        hull = ConvexHull(pts)
    except (QhullError, ValueError) as exc:
        raise WorldError(f"convex hull of {len(pts)} points failed: {exc}") from exc
    tris = pts[hull.simplices].copy()
    centre = pts[hull.vertices].mean(axis=0)
    n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    inward = ((tris[:, 0] - centre) * n).sum(axis=1) < 0
    tris[inward] = tris[inward][:, ::-1]
    return tris


def _segments_cross(a: FloatArray, b: FloatArray, c: FloatArray, d: FloatArray) -> bool:
    """Whether the closed segments ab and cd (2-D) share a point."""

    def orient(p: FloatArray, q: FloatArray, r: FloatArray) -> float:
        return float((q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]))

    def on(p: FloatArray, q: FloatArray, r: FloatArray) -> bool:  # r on segment pq, collinear
        return bool(np.all(np.minimum(p, q) <= r) and np.all(r <= np.maximum(p, q)))

    o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
    if o1 * o2 < 0 and o3 * o4 < 0:
        return True
    return (
        (o1 == 0 and on(a, b, c))
        or (o2 == 0 and on(a, b, d))
        or (o3 == 0 and on(c, d, a))
        or (o4 == 0 and on(c, d, b))
    )


def polygon_outline(vertices: object, what: str = "polygon") -> FloatArray:
    """The vertices (V, 2) of a simple polygon, counter-clockwise seen from above; WorldError
    for fewer than 3 vertices, a non-finite one, a zero area or edges that cross."""
    v = np.asarray(vertices, dtype=float)
    if v.ndim != 2 or v.shape[1] != 2 or len(v) < 3:
        raise WorldError(f"{what}: needs at least 3 vertices (x, y), got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise WorldError(
            f"{what}: vertex {int(np.flatnonzero(~np.isfinite(v).all(1))[0])} is not finite"
        )
    n = len(v)
    for i in range(n):
        if np.array_equal(v[i], v[(i + 1) % n]):
            raise WorldError(f"{what}: vertices {i} and {(i + 1) % n} are the same point")
    for i in range(n):
        for j in range(i + 1, n):
            if j == i + 1 or (i == 0 and j == n - 1):
                continue  # neighbours share a vertex
            if _segments_cross(v[i], v[(i + 1) % n], v[j], v[(j + 1) % n]):
                raise WorldError(f"{what}: edges {i} and {j} cross (the polygon must be simple)")
    x, y = v[:, 0], v[:, 1]
    area = 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    if not abs(area) > 1e-9:
        raise WorldError(f"{what}: the polygon has no area")
    return v if area > 0 else v[::-1].copy()


def triangulate_polygon(outline: FloatArray) -> list[tuple[int, int, int]]:
    """Ear clipping of a simple counter-clockwise polygon (V, 2): V - 2 triangles of vertex
    indices, each counter-clockwise."""
    idx = list(range(len(outline)))
    out: list[tuple[int, int, int]] = []

    def cross(o: FloatArray, a: FloatArray, b: FloatArray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    while len(idx) > 3:
        m = len(idx)
        for k in range(m):
            i0, i1, i2 = idx[k - 1], idx[k], idx[(k + 1) % m]
            a, b, c = outline[i0], outline[i1], outline[i2]
            if cross(a, b, c) <= 0:
                continue  # a reflex (or flat) corner is not an ear
            inside = False
            for j in idx:
                if j in (i0, i1, i2):
                    continue
                p = outline[j]
                if cross(a, b, p) >= 0 and cross(b, c, p) >= 0 and cross(c, a, p) >= 0:
                    inside = True
                    break
            if not inside:
                out.append((i0, i1, i2))
                del idx[k]
                break
        else:  # only flat corners left: drop one (it adds no area)
            del idx[0]
    out.append((idx[0], idx[1], idx[2]))
    return out


def prism(
    vertices: object, floor: float, ceiling: float, *, inside: bool = True, caps: bool = True
) -> FloatArray:
    """A vertical prism over a simple polygon (V, 2) from floor to ceiling (m).

    inside True: an inclusion fence, as ArduPilot users draw one: the free space is the inside
    (walls, floor and ceiling facing inward, like room()). inside False: a solid obstacle of
    that footprint (a pillar, a thin wall, a wedge), facing outward like box(). caps False
    leaves the floor and the ceiling out (walls only). Either winding of the vertices is
    accepted."""
    if not (math.isfinite(floor) and math.isfinite(ceiling) and ceiling > floor):
        raise WorldError(f"prism needs a finite floor below the ceiling, got {floor}, {ceiling}")
    v = polygon_outline(vertices, "prism")
    up = np.array([0.0, 0.0, ceiling - floor])
    parts = []
    for i in range(len(v)):
        a = np.array([v[i, 0], v[i, 1], floor])
        b = np.array([v[(i + 1) % len(v), 0], v[(i + 1) % len(v), 1], floor])
        # counter-clockwise outline: the inside is on the left of a -> b
        parts.append(rectangle(a, up, b - a) if inside else rectangle(a, b - a, up))
    lids = []
    for tri in triangulate_polygon(v) if caps else []:
        pts = v[list(tri)]
        low = np.column_stack([pts, np.full(3, floor)])
        high = np.column_stack([pts, np.full(3, ceiling)])
        # counter-clockwise from above: the normal points up
        lids += [low, high[::-1]] if inside else [low[::-1], high]
    return np.concatenate([*parts, np.array(lids).reshape(-1, 3, 3)])


def ramp_prism(
    x_base: tuple[float, float],
    x_top: tuple[float, float],
    height: float,
    y_range: tuple[float, float],
    z_floor: float = 0.0,
    sink: float = 0.5,
) -> FloatArray:
    """A speed bump: a trapezoid in x-z (base x_base on the floor, top x_top at height)
    extruded over y_range, reaching sink below the floor so that no face lies on it."""
    pts = []
    for y in y_range:
        pts += [
            (x_base[0], y, z_floor - sink),
            (x_base[1], y, z_floor - sink),
            (x_base[0], y, z_floor),
            (x_base[1], y, z_floor),
            (x_top[0], y, z_floor + height),
            (x_top[1], y, z_floor + height),
        ]
    return convex_hull(pts)


@dataclass(frozen=True)
class LabLayout:
    """The thesis arena (section 4.8.2), metres: a room, a speed bump, a protruding obstacle.

    The obstacles reach into the walls and below the floor, so that no hidden face lies on a
    wall's plane.
    """

    room_lo: tuple[float, float, float] = (-3.0, -2.0, 0.0)
    room_hi: tuple[float, float, float] = (3.0, 2.0, 2.5)
    # the "speed bump" of Fig. 4.11: a ramped bump across the floor, wall to wall, 0.25 m high
    bump_x_base: tuple[float, float] = (0.6, 1.8)
    bump_x_top: tuple[float, float] = (1.1, 1.3)
    bump_height: float = 0.25
    # the protruding obstacle of Fig. 4.13: a post standing 0.3 m out of the +y wall
    protrusion_lo: tuple[float, float, float] = (-0.6, 1.7, -0.5)
    protrusion_hi: tuple[float, float, float] = (-0.2, 2.5, 3.0)


def lab(layout: LabLayout | None = None, *, bump: bool = True, protrusion: bool = True) -> World:
    """The thesis lab: four walls, floor and ceiling, the speed bump and the protrusion."""
    lay = layout or LabLayout()
    parts = [room(lay.room_lo, lay.room_hi)]
    if bump:
        y_range = (lay.room_lo[1] - 0.5, lay.room_hi[1] + 0.5)
        parts.append(
            ramp_prism(lay.bump_x_base, lay.bump_x_top, lay.bump_height, y_range, lay.room_lo[2])
        )
    if protrusion:
        parts.append(box(lay.protrusion_lo, lay.protrusion_hi))
    return World.union(*parts, name="lab")
