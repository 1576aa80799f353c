"""World specs: shipped names, TOML world files, mesh files, and their errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from groundstation.cli import main
from groundstation.worlds import SHIPPED, WorldFileError, load_world


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_worlds_load(name: str) -> None:
    w = load_world(name)
    assert len(w) > 0 and np.all(np.isfinite(w.triangles))
    if name == "indoor":
        assert len(w) >= 100_000


def test_corridor_is_a_corridor() -> None:
    w = load_world("corridor")
    assert w.distance(np.array([3.0, 0.0, 1.2])) == pytest.approx(0.8)  # 1.6 m wide
    assert w.distance(np.array([8.0, 4.0, 1.2])) == pytest.approx(0.8)  # round the corner


def test_clutter_is_seeded() -> None:
    from groundstation.worlds import clutter

    np.testing.assert_array_equal(clutter(3).triangles, clutter(3).triangles)
    assert not np.array_equal(clutter(3).triangles, clutter(4).triangles)


def _cube_mesh(path: Path) -> None:
    trimesh.creation.box(extents=[1.0, 1.0, 1.0]).export(str(path))


def test_toml_world_with_every_kind(tmp_path: Path) -> None:
    _cube_mesh(tmp_path / "cube.stl")
    (tmp_path / "w.toml").write_text(
        'name = "test room"\n'
        "[[room]]\nlo = [-3.0, -2.0, 0.0]\nhi = [3.0, 2.0, 2.5]\n"
        "[[box]]\nlo = [0.5, -0.5, 0.0]\nhi = [1.0, 0.5, 1.0]\n"
        "[[plane]]\npoint = [0.0, 0.0, 2.0]\nnormal = [0.0, 0.0, -1.0]\nhalf_size = 4\n"
        '[[mesh]]\npath = "cube.stl"\n'
    )
    w = load_world(str(tmp_path / "w.toml"))
    assert w.name == "test room"
    assert len(w) == 12 + 12 + 2 + 12
    assert w.two_sided  # it holds a mesh
    assert w.distance(np.array([0.0, 0.0, 1.0])) == pytest.approx(0.5)  # the cube's faces


@pytest.mark.parametrize("suffix", [".obj", ".stl", ".ply"])
def test_mesh_files_are_two_sided_worlds(tmp_path: Path, suffix: str) -> None:
    p = tmp_path / f"cube{suffix}"
    _cube_mesh(p)
    w = load_world(str(p))
    assert len(w) == 12 and w.two_sided
    assert w.distance(np.array([2.0, 0.0, 0.0])) == pytest.approx(1.5)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[[room]]\nlo = [0, 0, 0]\n", "room[0]: missing key 'hi'"),
        ("[[box]]\nlo = [0, 0]\nhi = [1, 1, 1]\n", "box[0].lo must be a list of three"),
        ('[[box]]\nlo = [0, 0, 0]\nhi = [1, 1, "a"]\n', "box[0].hi must be a list of three"),
        ("[[box]]\nlo = [0, 0, 0]\nhi = [1, 1, true]\n", "box[0].hi must be a list of three"),
        (
            "[[plane]]\npoint = [0, 0, 0]\nnormal = [0, 0, 1]\nhalf_size = inf\n",
            "plane[0].half_size must be > 0",
        ),
        ("[[box]]\nlo = [0, 0, 0]\nhi = [1, 1, 1]\ncolour = 'red'\n", "unknown key 'colour'"),
        ("[[box]]\nlo = [1, 1, 1]\nhi = [0, 0, 0]\n", "box[0]: box needs lo < hi"),
        ("walls = 4\n", "unknown key 'walls'"),
        ("[[plane]]\npoint = [0, 0, 0]\nnormal = [0, 0, 0]\n", "plane[0].normal must not be zero"),
        ('[[mesh]]\npath = "missing.obj"\n', "no such mesh file"),
        ("name = 'empty'\n", "no obstacles"),
        ("[[box]\n", "not valid TOML"),
    ],
)
def test_bad_toml_names_file_and_problem(tmp_path: Path, text: str, message: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(WorldFileError) as exc:
        load_world(str(p))
    assert str(p) in str(exc.value) and message in str(exc.value)


def test_bad_mesh_files(tmp_path: Path) -> None:
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing here\n")
    nan = tmp_path / "nan.obj"
    nan.write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    garbage = tmp_path / "garbage.stl"
    garbage.write_bytes(b"\x00\x01not an stl at all" * 3)
    for path, message in (
        (empty, "no triangles"),
        (nan, "non-finite"),
        (tmp_path / "no.ply", "no such file"),
    ):
        with pytest.raises(WorldFileError) as exc:
            load_world(str(path))
        assert str(path) in str(exc.value) and message in str(exc.value)
    with pytest.raises(WorldFileError) as exc:
        load_world(str(garbage))
    assert str(garbage) in str(exc.value)
    with pytest.raises(WorldFileError, match="not a shipped world"):
        load_world("moon")


def test_scenario_in_a_world_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "w.toml").write_text("[[room]]\nlo = [-3.0, -2.0, 0.0]\nhi = [3.0, 2.0, 2.5]\n")
    assert main(["scenario", "tau-wall", "--world", str(tmp_path / "w.toml"), "--json"]) == 0
    assert '"collided": false' in capsys.readouterr().out
    assert main(["scenario", "tau-wall", "--world", "clutter"]) == 2
    assert "within 0.4 m of an obstacle" in capsys.readouterr().err
