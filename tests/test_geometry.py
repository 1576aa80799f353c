"""The world and the swept-sphere query: exact first contact against faces, edges, vertices."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from avoidance import World, WorldError, box, lab, rectangle, room
from avoidance.geometry import closest_point_triangle, min_distance_brute

RHO = 0.4


def _dist(p: np.ndarray, tri: np.ndarray) -> float:
    return float(np.linalg.norm(p - closest_point_triangle(p, tri[0], tri[1], tri[2])))


def test_closest_point_matches_dense_sampling(rng: np.random.Generator) -> None:
    for _ in range(50):
        tri = rng.normal(size=(3, 3))
        p = rng.normal(size=3) * 2
        q = closest_point_triangle(p, tri[0], tri[1], tri[2])
        w = rng.dirichlet(np.ones(3), size=20000)
        samples = w @ tri
        assert np.linalg.norm(p - q) <= np.min(np.linalg.norm(samples - p, axis=1)) + 1e-9


def test_face_contact_time_is_exact() -> None:
    w = World(rectangle([2.0, -5.0, -5.0], [0.0, 10.0, 0.0], [0.0, 0.0, 10.0]))
    path = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    c = w.first_contact(path, RHO)
    assert c is not None
    assert c.fraction == pytest.approx((2.0 - RHO) / 3.0, abs=1e-12)
    np.testing.assert_allclose(c.normal, [-1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(c.point, [2.0, 0.0, 0.0], atol=1e-12)


def test_edge_and_vertex_contacts_are_rounded() -> None:
    # a sphere passing above a box's top edge at height 0.3 touches the edge, not the face plane
    w = World(box([0, -1, -1], [1, 1, 0]))
    path = np.array([[-1.0, 0.0, 0.3], [2.0, 0.0, 0.3]])
    c = w.first_contact(path, RHO)
    assert c is not None
    x_contact = -np.sqrt(RHO**2 - 0.3**2)
    np.testing.assert_allclose(c.center, [x_contact, 0.0, 0.3], atol=1e-9)
    np.testing.assert_allclose(c.point, [0.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(c.normal, [x_contact / RHO, 0.0, 0.3 / RHO], atol=1e-9)
    # toward a corner along the diagonal: the vertex is touched first
    path = np.array([[-1.0, -2.0, 1.0], [0.0, -1.0, 0.0]])
    c = w.first_contact(path, RHO)
    assert c is not None
    np.testing.assert_allclose(c.point, [0.0, -1.0, 0.0], atol=1e-9)
    assert np.linalg.norm(c.center - c.point) == pytest.approx(RHO, abs=1e-9)


def test_no_slip_through_a_seam_where_offset_faces_leave_a_gap() -> None:
    # A path that comes round a box's edge from the side, 0.25 m from the -y face (inside the
    # clearance, even inside the vehicle's radius of 0.3): it never crosses an offset face over
    # its own triangle, so the thesis's test misses it; the swept sphere touches the edge.
    w = World(box([0, 0, -1], [1, 1, 1]))
    path = np.array([[1.5, -0.25, 0.0], [-0.5, -0.25, 0.0]])
    c_swept = w.first_contact(path, RHO)
    assert c_swept is not None
    np.testing.assert_allclose(c_swept.point[:2], [1.0, 0.0], atol=1e-9)  # the edge
    expected_x = 1.0 + np.sqrt(RHO**2 - 0.25**2)
    assert c_swept.center[0] == pytest.approx(expected_x, abs=1e-9)
    assert w.first_contact(path, RHO, method="offset") is None


def _sampled_first_touch(path: np.ndarray, tris: np.ndarray, rho: float, n: int) -> float:
    s = np.linspace(0, 1, n)
    for si in s:
        p = path[0] + si * (path[1] - path[0])
        if min(_dist(p, t) for t in tris) <= rho:
            return float(si)
    return 2.0


@given(st.integers(min_value=0, max_value=2**31 - 1))
def test_first_contact_is_the_first_touch(seed: int) -> None:
    rng = np.random.default_rng(seed)
    tris = rng.uniform(-1, 1, size=(3, 3, 3))
    path = rng.uniform(-2, 2, size=(2, 3))
    if min(_dist(path[0], t) for t in tris) <= RHO:
        return  # starts inside: that is the filter's initial-contact case, tested there
    w = World(tris, two_sided=True, cell_size=0.3)
    c = w.first_contact(path, RHO)
    sampled = _sampled_first_touch(path, tris, RHO, 400)
    if c is None:
        assert sampled > 1.0 or sampled >= 1.0 - 1.0 / 400
        return
    at = path[0] + c.fraction * (path[1] - path[0])
    assert min(_dist(at, t) for t in tris) == pytest.approx(RHO, abs=1e-7)
    # nothing touched before it (up to the sampling step)
    assert sampled >= c.fraction - 1.0 / 399 - 1e-9
    assert np.linalg.norm(c.normal) == pytest.approx(1.0)


def test_grid_query_equals_brute_force(rng: np.random.Generator) -> None:
    tris = rng.uniform(-5, 5, size=(400, 1, 3)) + rng.normal(scale=0.3, size=(400, 3, 3))
    w_grid = World(tris, two_sided=True, cell_size=0.5)
    w_one = World(tris, two_sided=True, cell_size=100.0)  # one cell: every triangle tested
    for _ in range(100):
        path = np.cumsum(rng.normal(scale=0.2, size=(20, 3)), axis=0) + rng.uniform(-5, 5, 3)
        a = w_grid.first_contact(path, RHO)
        b = w_one.first_contact(path, RHO)
        assert (a is None) == (b is None)
        if a is not None and b is not None:
            assert (a.segment, a.fraction) == pytest.approx((b.segment, b.fraction), abs=1e-12)
        p = rng.uniform(-5, 5, 3)
        assert w_grid.distance(p, 50.0) == pytest.approx(min_distance_brute(p, w_grid.triangles))


def test_a_paths_nearest_approach_is_the_least_point_distance(rng: np.random.Generator) -> None:
    # World.nearest_on (one compiled call, each query shrinking to the nearest so far) is
    # the least of distance() over the path's first points, the far ones left out
    tris = rng.uniform(-5, 5, size=(400, 1, 3)) + rng.normal(scale=0.3, size=(400, 3, 3))
    world = World(tris, two_sided=True, cell_size=0.5)
    for _ in range(100):
        path = np.cumsum(rng.normal(scale=0.2, size=(20, 3)), axis=0) + rng.uniform(-5, 5, 3)
        upto = int(rng.integers(0, 25))
        for reach in (0.3, 1.0, 50.0):
            expected = min(world.distance(p, reach) for p in path[: upto + 1])
            assert world.nearest_on(path, upto, reach) == expected
    assert World(np.zeros((0, 3, 3))).nearest_on(np.zeros((3, 3)), 2, 0.7) == 0.7


def test_a_paths_nearest_approach_in_a_fence_of_long_walls(rng: np.random.Generator) -> None:
    # apex-30: 6 triangles of walls 37 m long in 0.25 m cells, where a 2 m query's box spans
    # 4,913 cells and nearest_on measures every triangle instead: still the least of
    # distance() over the points, to the bit, near the walls and far from them
    from groundstation.worlds import load_world

    world = load_world("apex-30")
    for _ in range(200):
        start = np.array([rng.uniform(-6, 6), rng.uniform(0, 28), rng.uniform(0.5, 4)])
        path = start + np.cumsum(rng.normal(scale=0.3, size=(30, 3)), axis=0)
        for reach in (0.3, 2.0, 6.0):
            expected = min(world.distance(p, reach) for p in path)
            assert world.nearest_on(path, 29, reach) == expected


def test_visibility_eq_4_5() -> None:
    w = lab(bump=False, protrusion=False)
    vis = w.visible(np.array([0.0, 0.0, 1.0]))
    assert vis.all()  # every wall of the room faces its inside
    outside = w.visible(np.array([5.0, 0.0, 1.0]))
    assert outside.sum() == 10  # only the +x wall's two triangles face away


def test_lab_has_its_obstacles() -> None:
    w = lab()
    assert len(w) == 12 + 20 + 12  # room, ramped bump (a hull of two trapezoids), post
    assert w.distance(np.array([1.2, 0.0, 0.55])) == pytest.approx(0.3)  # over the bump top
    assert w.distance(np.array([-0.4, 1.3, 1.0])) == pytest.approx(0.4)  # beside the post
    # the ramp's slope faces up and back, toward a vehicle coming along the floor
    ramp = w.first_contact(np.array([[0.0, 0.0, 0.45], [1.0, 0.0, 0.45]]), 0.4)
    assert ramp is not None and ramp.normal[0] < 0 < ramp.normal[2]


def test_room_normals_face_inward_box_outward() -> None:
    r = World(room([0, 0, 0], [1, 1, 1]))
    b = World(box([0, 0, 0], [1, 1, 1]))
    centre = np.array([0.5, 0.5, 0.5])
    assert np.all(((centre - r.triangles[:, 0]) * r.normals).sum(1) > 0)
    assert np.all(((centre - b.triangles[:, 0]) * b.normals).sum(1) < 0)


def test_bad_worlds_are_named_errors() -> None:
    tris = np.zeros((2, 3, 3))
    tris[1, 0, 0] = np.nan
    with pytest.raises(WorldError, match="triangle 1 has non-finite"):
        World(tris, name="bad.obj")
    with pytest.raises(WorldError, match=r"shape \(N, 3, 3\)"):
        World(np.zeros((4, 3)))
    with pytest.raises(WorldError, match="lo < hi"):
        box([0, 0, 0], [1, -1, 1])


def test_degenerate_triangles_stay_obstacles_as_segments() -> None:
    # a zero-area triangle (a stick from (1,-1,0) to (1,1,0)) still blocks the way
    stick = np.array([[[1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [1.0, 0.0, 0.0]]])
    w = World(stick)
    assert w.degenerate_count == 1
    c = w.first_contact(np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]]), RHO)
    assert c is not None
    assert c.center[0] == pytest.approx(1.0 - RHO)


def test_empty_world_is_always_clear() -> None:
    w = World(np.zeros((0, 3, 3)))
    assert w.first_contact(np.array([[0.0, 0, 0], [1.0, 0, 0]]), RHO) is None
    assert w.distance(np.zeros(3), 3.0) == 3.0


def test_a_few_large_triangles_are_tested_without_the_grid_and_answer_the_same(
    rng: np.random.Generator,
) -> None:
    """Where a chunk of the path spans more grid cells than the world has triangles (a fence
    of a few long walls, a wide clearance), first_contact tests every triangle's bounding
    sphere instead of visiting the cells; the answer is the grid's own, to the bit, the
    touched triangle and point included."""
    from avoidance import geometry

    # six walls of a few metres, scattered through a 12 m box (their bounding spheres cull)
    tris = rng.uniform(-5, 5, size=(6, 1, 3)) + rng.normal(scale=2.0, size=(6, 3, 3))
    fine = World(tris, two_sided=True)  # 0.25 m cells: a chunk's box spans hundreds of them
    coarse = World(tris, two_sided=True, cell_size=100.0)  # one cell: the grid's own scan
    rho = 1.0
    n_cells = (2 * rho / fine.cell_size + 1) ** 3
    assert n_cells > len(tris)  # (so the fine world takes the new branch)
    hits = 0
    for _ in range(300):
        p = rng.uniform(-6, 6, 3)
        path = np.cumsum(rng.normal(scale=0.3, size=(41, 3)), axis=0) + p
        a = geometry.first_contact(
            path, fine.triangles, fine.normals, fine.has_face, fine.centers, fine.radii,
            *fine._grid(), fine._cell_spheres, fine._marks, fine._stamp, rho,
        )  # fmt: skip
        b = geometry.first_contact(
            path, coarse.triangles, coarse.normals, coarse.has_face, coarse.centers,
            coarse.radii, *coarse._grid(), coarse._cell_spheres, coarse._marks, coarse._stamp,
            rho,
        )  # fmt: skip
        assert (a[0], a[1], a[2]) == (b[0], b[1], b[2])
        np.testing.assert_array_equal(a[3], b[3])
        hits += a[0] >= 0
    assert 30 < hits < 270  # paths that touch and paths that stay clear
