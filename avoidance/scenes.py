"""Procedural indoor scenes: a furnished room as a triangle mesh, made from a seed.

Walls, floor and ceiling are tessellated finely, as scanned or modelled rooms are; furniture is
boxes, cylinders and spheres. Used for the 100,000-triangle benchmark and as a shipped world.
"""

from __future__ import annotations

import numpy as np

from avoidance.world import World, box, rectangle

FloatArray = np.ndarray


def tessellated_rectangle(
    corner: object, edge1: object, edge2: object, n1: int, n2: int
) -> FloatArray:
    """rectangle() split into n1 x n2 cells of two triangles each, same facing."""
    c = np.asarray(corner, dtype=float)
    e1 = np.asarray(edge1, dtype=float) / n1
    e2 = np.asarray(edge2, dtype=float) / n2
    i, j = np.meshgrid(np.arange(n1), np.arange(n2), indexing="ij")
    origins = c + i.reshape(-1, 1) * e1 + j.reshape(-1, 1) * e2
    return (
        np.concatenate([rectangle(o, e1, e2) for o in origins])
        if len(origins)
        else np.zeros((0, 3, 3))
    )


def cylinder(
    center_xy: tuple[float, float], radius: float, z0: float, z1: float, segments: int = 32
) -> FloatArray:
    """A vertical solid cylinder, normals outward: 4 segments triangles."""
    a = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    ring = np.column_stack([np.cos(a), np.sin(a)]) * radius + np.asarray(center_xy)
    tris = []
    cb = np.array([center_xy[0], center_xy[1], z0])
    ct = np.array([center_xy[0], center_xy[1], z1])
    for k in range(segments):
        p0b = np.array([ring[k, 0], ring[k, 1], z0])
        p1b = np.array([ring[k + 1, 0], ring[k + 1, 1], z0])
        p0t = np.array([ring[k, 0], ring[k, 1], z1])
        p1t = np.array([ring[k + 1, 0], ring[k + 1, 1], z1])
        tris += [[p0b, p1b, p1t], [p0b, p1t, p0t], [cb, p1b, p0b], [ct, p0t, p1t]]
    return np.array(tris)


def icosphere(center: object, radius: float, subdivisions: int = 2) -> FloatArray:
    """A sphere of 20 * 4**subdivisions triangles, normals outward."""
    t = (1.0 + 5**0.5) / 2.0
    v = np.array(
        [
            [-1, t, 0],
            [1, t, 0],
            [-1, -t, 0],
            [1, -t, 0],
            [0, -1, t],
            [0, 1, t],
            [0, -1, -t],
            [0, 1, -t],
            [t, 0, -1],
            [t, 0, 1],
            [-t, 0, -1],
            [-t, 0, 1],
        ],
        dtype=float,
    )
    f = [
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ]
    tris = v[np.array(f)]
    tris /= np.linalg.norm(tris, axis=2, keepdims=True)
    for _ in range(subdivisions):
        a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
        ab, bc, ca = (a + b), (b + c), (c + a)
        ab /= np.linalg.norm(ab, axis=1, keepdims=True)
        bc /= np.linalg.norm(bc, axis=1, keepdims=True)
        ca /= np.linalg.norm(ca, axis=1, keepdims=True)
        tris = np.concatenate(
            [np.stack(s, axis=1) for s in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))]
        )
    return np.asarray(center, dtype=float) + radius * tris


def indoor_scene(
    seed: int = 0, min_triangles: int = 100_000, size: tuple[float, float, float] = (12.0, 8.0, 3.0)
) -> World:
    """A furnished room of at least min_triangles triangles, marked two-sided like a loaded
    mesh. The room spans [0, size] with the furniture placed at random from the seed."""
    rng = np.random.default_rng(seed)
    sx, sy, sz = size
    cell = 0.1
    nx, ny, nz = round(sx / cell), round(sy / cell), round(sz / cell)
    parts = [
        tessellated_rectangle([0, 0, 0], [0, sy, 0], [sx, 0, 0], ny, nx),  # floor, up
        tessellated_rectangle([0, 0, sz], [sx, 0, 0], [0, sy, 0], nx, ny),  # ceiling, down
        tessellated_rectangle([0, 0, 0], [sx, 0, 0], [0, 0, sz], nx, nz),  # y = 0, +y
        tessellated_rectangle([0, sy, 0], [0, 0, sz], [sx, 0, 0], nz, nx),  # y = sy, -y
        tessellated_rectangle([0, 0, 0], [0, 0, sz], [0, sy, 0], nz, ny),  # x = 0, +x
        tessellated_rectangle([sx, 0, 0], [0, sy, 0], [0, 0, sz], ny, nz),  # x = sx, -x
    ]
    for _ in range(6):  # tables: a top on four legs
        cx, cy = rng.uniform([1.5, 1.5], [sx - 1.5, sy - 1.5])
        w, d, h = rng.uniform(0.8, 1.6), rng.uniform(0.6, 1.0), rng.uniform(0.7, 0.8)
        parts.append(box([cx - w / 2, cy - d / 2, h - 0.04], [cx + w / 2, cy + d / 2, h]))
        for ex in (-1, 1):
            for ey in (-1, 1):
                parts.append(
                    cylinder(
                        (cx + ex * (w / 2 - 0.06), cy + ey * (d / 2 - 0.06)),
                        0.03,
                        0.0,
                        h - 0.04,
                        24,
                    )
                )
    for _ in range(4):  # pillars
        parts.append(
            cylinder(
                tuple(rng.uniform([1.0, 1.0], [sx - 1, sy - 1])),
                rng.uniform(0.15, 0.3),
                0.0,
                sz,
                64,
            )
        )
    for _ in range(8):  # shelves and cabinets along the walls
        along_x = rng.random() < 0.5
        length, depth, height = rng.uniform(0.8, 2.0), 0.4, rng.uniform(0.8, 2.2)
        if along_x:
            x0 = rng.uniform(0, sx - length)
            y0 = 0.0 if rng.random() < 0.5 else sy - depth
            parts.append(box([x0, y0, 0], [x0 + length, y0 + depth, height]))
        else:
            y0 = rng.uniform(0, sy - length)
            x0 = 0.0 if rng.random() < 0.5 else sx - depth
            parts.append(box([x0, y0, 0], [x0 + depth, y0 + length, height]))
    count = sum(len(p) for p in parts)
    while count < min_triangles:  # potted plants and lamps until the budget is reached
        c = rng.uniform([0.5, 0.5, 0.3], [sx - 0.5, sy - 0.5, sz - 0.3])
        s = icosphere(c, rng.uniform(0.15, 0.35), 3)
        parts.append(s)
        count += len(s)
    return World(np.concatenate(parts), two_sided=True, name="indoor")
