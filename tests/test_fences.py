"""Polygon fences ([[fence]] in world files, avoidance.prism), the acute shipped worlds, and
the grid that keeps large diagonal geometry cheap (issue 12 points 2 and 5)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from avoidance import World, WorldError, prism
from avoidance.geometry import min_distance_brute
from avoidance.world import triangulate_polygon
from groundstation.worlds import WorldFileError, load_world


def _area(tris: np.ndarray) -> float:
    return float(
        np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1).sum() / 2
    )


def test_an_l_shaped_fence_keeps_the_inside_free_and_faces_inward() -> None:
    outline = [(0, 0), (6, 0), (6, 2), (2, 2), (2, 5), (0, 5)]  # an L: one reflex corner
    tris = prism(outline, 0.0, 3.0)
    w = World(tris)
    # floor and ceiling are the L's area each (6*2 + 2*3 = 18 m^2); walls are perimeter x 3
    caps = tris[np.abs(tris[:, :, 2] - tris[:, :1, 2]).max(axis=1) < 1e-12]
    assert _area(caps) == pytest.approx(2 * 18.0)
    assert _area(tris) == pytest.approx(2 * 18.0 + 22.0 * 3.0)
    inside = np.array([1.0, 4.0, 1.5])
    assert w.distance(inside, 5.0) == pytest.approx(1.0)  # the walls at x = 0 and x = 2
    # every normal points into the free space: a point a little along it is inside the L
    centres = tris.mean(axis=1) + 0.01 * w.normals
    xy = centres[:, :2]
    in_l = ((xy[:, 0] > 0) & (xy[:, 0] < 6) & (xy[:, 1] > 0) & (xy[:, 1] < 2)) | (
        (xy[:, 0] > 0) & (xy[:, 0] < 2) & (xy[:, 1] > 0) & (xy[:, 1] < 5)
    )
    assert in_l.all() and ((centres[:, 2] > 0) & (centres[:, 2] < 3)).all()


def test_a_solid_prism_faces_outward_and_either_winding_is_the_same() -> None:
    square = [(0, 0), (1, 0), (1, 1), (0, 1)]
    a, b = prism(square, 0, 1, inside=False), prism(square[::-1], 0, 1, inside=False)
    np.testing.assert_allclose(World(a).normals.sum(axis=0), 0.0, atol=1e-12)
    centre = np.array([0.5, 0.5, 0.5])
    assert all(
        np.dot(t.mean(axis=0) - centre, n) > 0 for t, n in zip(a, World(a).normals, strict=True)
    )
    assert sorted(map(tuple, np.round(a.reshape(-1, 3), 9))) == sorted(
        map(tuple, np.round(b.reshape(-1, 3), 9))
    )
    assert len(prism(square, 0, 1, caps=False)) == 8  # walls only


def test_ear_clipping_covers_a_comb_exactly() -> None:
    comb = [
        (0, 0),
        (5, 0),
        (5, 3),
        (4, 3),
        (4, 1),
        (3, 1),
        (3, 3),
        (2, 3),
        (2, 1),
        (1, 1),
        (1, 3),
        (0, 3),
    ]
    v = np.array(comb, dtype=float)
    tris = triangulate_polygon(v)
    assert len(tris) == len(comb) - 2
    area = sum(
        abs((v[b] - v[a])[0] * (v[c] - v[a])[1] - (v[b] - v[a])[1] * (v[c] - v[a])[0]) / 2
        for a, b, c in tris
    )
    assert area == pytest.approx(5 * 1 + 3 * 1 * 2)  # the base and three teeth


@pytest.mark.parametrize(
    ("outline", "message"),
    [
        ([(0, 0), (1, 0)], "at least 3 vertices"),
        ([(0, 0), (1, 0), (2, 0)], "no area"),
        ([(0, 0), (2, 2), (2, 0), (0, 2)], "cross"),  # a bow tie
        ([(0, 0), (1, 0), (1, 0), (0, 1)], "same point"),
        ([(0, 0), (1, float("nan")), (0, 1)], "not finite"),
    ],
)
def test_bad_polygons_are_named(outline: list[tuple[float, float]], message: str) -> None:
    with pytest.raises(WorldError, match=message):
        prism(outline, 0.0, 1.0)


def test_fence_in_a_world_file(tmp_path: Path) -> None:
    p = tmp_path / "field.toml"
    p.write_text(
        "[[fence]]\nvertices = [[0, 0], [20, 0], [10, 15]]\nceiling = 10\n"
        "[[fence]]\nvertices = [[9, 4], [11, 4], [11, 6], [9, 6]]\nceiling = 12\nfloor = -1\n"
        "inside = false\ncaps = false\n"
    )
    w = load_world(str(p))
    assert len(w) == 3 * 2 + 2 + 4 * 2
    assert w.distance(np.array([10.0, 2.0, 5.0]), 10.0) == pytest.approx(2.0)  # the pillar
    assert w.distance(np.array([10.0, 1.0, 9.5]), 10.0) == pytest.approx(0.5)  # the ceiling


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[[fence]]\nceiling = 3\n", "fence[0]: missing key 'vertices'"),
        ("[[fence]]\nvertices = [[0, 0], [1, 0], [0, 1]]\n", "fence[0]: missing key 'ceiling'"),
        ("[[fence]]\nvertices = [[0, 0], [1, 0], [0]]\nceiling = 3\n", "fence[0].vertices must be"),
        (
            "[[fence]]\nvertices = [[0, 0], [1, 0], [0, 1]]\nceiling = 'high'\n",
            "fence[0].ceiling must be",
        ),
        (
            "[[fence]]\nvertices = [[0, 0], [1, 0], [0, 1]]\nceiling = 3\nfloor = 4\n",
            "must be above floor",
        ),
        (
            "[[fence]]\nvertices = [[0, 0], [1, 0], [0, 1]]\nceiling = 3\ninside = 1\n",
            "fence[0].inside must be",
        ),
        (
            "[[fence]]\nvertices = [[0, 0], [2, 2], [2, 0], [0, 2]]\nceiling = 3\n",
            "edges 0 and 2 cross",
        ),
        (
            "[[fence]]\nvertices = [[0, 0], [1, 0], [0, 1]]\nceiling = 3\nheight = 2\n",
            "unknown key 'height'",
        ),
    ],
)
def test_bad_fences_name_the_file_and_the_key(tmp_path: Path, text: str, message: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(WorldFileError) as exc:
        load_world(str(p))
    assert str(p) in str(exc.value) and message in str(exc.value)


@pytest.mark.parametrize("angle", [15, 30, 45])
def test_wedges_have_their_angle(angle: int) -> None:
    w = load_world(f"wedge-{angle}")
    # at distance s from the apex along the bisector the walls are s sin(angle / 2) away
    # (or the floor and ceiling, 1.25 m away, where those are nearer)
    for s in (0.5, 2.0, 4.0):
        p = np.array([10.0 - s, 0.0, 1.25])
        walls = s * np.sin(np.radians(angle) / 2)
        assert w.distance(p, 5.0) == pytest.approx(min(walls, 1.25), rel=1e-9)


def test_the_acute_worlds_are_what_they_say() -> None:
    thin = load_world("thin-wall")
    assert thin.distance(np.array([0.3, 0.0, 1.0]), 2.0) == pytest.approx(0.28)  # the fin's face
    assert thin.distance(np.array([0.0, -0.8, 1.0]), 2.0) == pytest.approx(0.3)  # its tip
    slot = load_world("slot")
    assert slot.distance(np.array([0.0, 0.0, 1.2]), 2.0) == pytest.approx(0.6)  # mid-slot
    assert not slot.segment_crosses(np.array([-1.0, 0.0, 1.2]), np.array([1.0, 0.0, 1.2]))
    assert slot.segment_crosses(np.array([-1.0, 1.0, 1.2]), np.array([1.0, 1.0, 1.2]))
    apex = load_world("apex-30")
    assert apex.distance(np.array([0.0, 30.0 - 4.0, 2.0]), 5.0) == pytest.approx(
        4 * np.sin(np.radians(15))
    )
    square = load_world("square-20")
    assert square.distance(np.array([8.0, 8.0, 3.0]), 5.0) == pytest.approx(2.0)


def test_a_long_diagonal_wall_fills_a_band_of_cells_not_its_box() -> None:
    # the world: 37 m walls at 15 degrees to north, 35 m high, filled 3.17 M
    # (triangle, cell) pairs when every triangle filled its bounding box
    w = load_world("apex-30")
    assert len(w.cell_tris) < 300_000
    # and every cell a triangle passes through still lists it: sample points on each one
    rng = np.random.default_rng(0)
    for t, tri in enumerate(w.triangles):
        ab = rng.uniform(size=(2000, 2))
        ab[ab.sum(axis=1) > 1] = 1 - ab[ab.sum(axis=1) > 1]
        pts = tri[0] + ab[:, :1] * (tri[1] - tri[0]) + ab[:, 1:] * (tri[2] - tri[0])
        idx = np.clip(np.floor((pts - w.origin) / w.cell_size).astype(int), 0, w.dims - 1)
        cells = (idx[:, 0] * w.dims[1] + idx[:, 1]) * w.dims[2] + idx[:, 2]
        for c in np.unique(cells):
            assert t in w.cell_tris[w.cell_start[c] : w.cell_start[c + 1]]


def test_large_triangles_query_as_brute_force(rng: np.random.Generator) -> None:
    # big, thin, tilted triangles: each passes through a small part of its bounding box
    tris = rng.uniform(-20, 20, size=(30, 3, 3))
    w = World(tris, two_sided=True)
    for _ in range(200):
        p = rng.uniform(-20, 20, 3)
        assert w.distance(p, 100.0) == pytest.approx(min_distance_brute(p, w.triangles))
        path = np.cumsum(rng.normal(scale=0.5, size=(20, 3)), axis=0) + p
        a = w.first_contact(path, 0.3)
        b = World(tris, two_sided=True, cell_size=100.0).first_contact(path, 0.3)
        assert (a is None) == (b is None)
        if a is not None and b is not None:
            assert (a.segment, a.fraction) == pytest.approx((b.segment, b.fraction), abs=1e-12)


def test_free_space_in_fences_of_walls_only_and_in_closed_rooms(tmp_path: Path) -> None:
    from groundstation.worlds import in_free_space

    apex = load_world("apex-30")
    assert in_free_space(apex, np.array([0.0, 10.0, 3.0]))
    assert not in_free_space(apex, np.array([0.0, 35.0, 3.0]))  # beyond the apex
    assert not in_free_space(apex, np.array([9.0, 0.0, 3.0]))  # outside the east wall
    p = tmp_path / "pillar.toml"
    p.write_text(
        "[[fence]]\nvertices = [[0, 0], [20, 0], [20, 20], [0, 20]]\nceiling = 10\ncaps = false\n"
        "[[fence]]\nvertices = [[9, 9], [11, 9], [11, 11], [9, 11]]\nceiling = 10\n"
        "inside = false\ncaps = false\n"
    )
    field = load_world(str(p))
    assert in_free_space(field, np.array([5.0, 5.0, 2.0]))
    assert not in_free_space(field, np.array([10.0, 10.0, 2.0]))  # inside the pillar
    lab = load_world("lab")
    assert in_free_space(lab, np.array([0.0, 0.0, 1.0]))
    assert not in_free_space(lab, np.array([0.0, 0.0, 2.8]))  # above the ceiling
    assert not in_free_space(lab, np.array([-0.4, 1.9, 1.0]))  # inside the protrusion


@pytest.mark.parametrize("world", ["apex-30", "square-20"])
def test_campaigns_fly_in_fences_of_walls_only(world: str) -> None:
    from groundstation.campaign import fly_one

    r = fly_one(world, "best", 5, vehicle="velocity")  # a free start is found, and kept clear
    assert not r.collided and r.ticks > 100
