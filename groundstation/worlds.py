"""Worlds from names and files: the shipped worlds, TOML world files and mesh files.

A world spec is one of
- a shipped world's name: `lab` (the thesis arena), `lab-empty` (its room alone), `corridor`,
  `clutter` (pillars and boxes placed from a seed), `indoor` (the generated furnished room of
  100,456 triangles); the acute ones: `wedge-15`, `wedge-30`, `wedge-45` (a 10 m triangular
  room whose far corner is that sharp), `thin-wall` (a 4 cm fin standing into the lab's room),
  `slot` (a room split by a wall with a 1.2 m slot); and the two outdoor fences the real
  autopilot was flown in: `apex-30` (a 30 degree wedge of 37 m walls, its apex 30 m north of
  the origin) and `square-20` (a 20 x 20 m square around the origin), walls only, 35 m high;
- a TOML file (`.toml`) of rooms, boxes, planes and meshes, for example::

      name = "my room"
      [[room]]              # the inside of a box: floor, ceiling and four walls
      lo = [-3.0, -2.0, 0.0]
      hi = [3.0, 2.0, 2.5]
      [[box]]               # a solid box
      lo = [0.5, -0.5, 0.0]
      hi = [1.0, 0.5, 1.0]
      [[plane]]             # a square facing `normal` (half_size defaults to 50 m)
      point = [0.0, 0.0, 0.0]
      normal = [0.0, 0.0, 1.0]
      [[mesh]]              # a mesh file, relative to this file
      path = "chair.obj"
      [[fence]]             # a polygon from floor to ceiling, as ArduPilot users draw fences
      vertices = [[0.0, 0.0], [20.0, 0.0], [10.0, 15.0]]   # (x, y) m, either winding
      floor = 0.0           # default 0
      ceiling = 10.0
      inside = true         # true: keep the vehicle inside (default); false: a solid obstacle
      caps = true           # false: walls only, no floor and ceiling surfaces

- a mesh file (`.obj`, `.stl`, `.ply`), read with trimesh; its triangles are obstacles and, as
  mesh winding is not to be trusted, two-sided.

Every problem raises WorldFileError naming the file and what is wrong with it.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable
from pathlib import Path

import numpy as np

from avoidance import World, WorldError, box, lab, plane, prism, rectangle, room
from avoidance.scenes import cylinder, indoor_scene

FloatArray = np.ndarray
MESH_SUFFIXES = (".obj", ".stl", ".ply")


class WorldFileError(ValueError):
    """A world spec that cannot be loaded; the message names the file and the problem."""


def corridor() -> World:
    """A narrow L-shaped corridor, 1.6 m wide and 2.4 m high, with two corners: 8 m east,
    then 8 m north. Its surfaces face inward, like a room's."""
    w, h = 1.6, 2.4
    a = w / 2
    x_end, y_end = 8.0 + a, 8.0
    # the outline, counter-clockwise seen from above: the free space is on the left
    outline = [(-1.0, -a), (x_end, -a), (x_end, y_end), (8.0 - a, y_end), (8.0 - a, a), (-1.0, a)]
    parts = []
    for (x0, y0), (x1, y1) in zip(outline, outline[1:] + outline[:1], strict=True):
        # a wall from (x0, y0) to (x1, y1), facing left of its direction
        parts.append(rectangle([x0, y0, 0.0], [0.0, 0.0, h], [x1 - x0, y1 - y0, 0.0]))
    # floor and ceiling: the two legs, facing inward
    for x0, y0, x1, y1 in ((-1.0, -a, x_end, a), (8.0 - a, a, x_end, y_end)):
        parts.append(rectangle([x0, y0, 0.0], [x1 - x0, 0.0, 0.0], [0.0, y1 - y0, 0.0]))
        parts.append(rectangle([x0, y0, h], [0.0, y1 - y0, 0.0], [x1 - x0, 0.0, 0.0]))
    return World.union(*parts, name="corridor")


def clutter(seed: int = 0, n_pillars: int = 8, n_boxes: int = 6) -> World:
    """The lab's room with pillars and boxes at random places from the seed."""
    rng = np.random.default_rng(seed)
    parts = [room([-3.0, -2.0, 0.0], [3.0, 2.0, 2.5])]
    for _ in range(n_pillars):
        c = rng.uniform([-2.5, -1.5], [2.5, 1.5])
        parts.append(
            cylinder((float(c[0]), float(c[1])), float(rng.uniform(0.08, 0.2)), -0.5, 3.0, 24)
        )
    for _ in range(n_boxes):
        c = rng.uniform([-2.5, -1.5, 0.0], [2.5, 1.5, 1.8])
        size = rng.uniform(0.2, 0.6, 3)
        parts.append(box(c - size / 2, c + size / 2))
    return World.union(*parts, name=f"clutter-{seed}")


def _lab_empty() -> World:
    return lab(bump=False, protrusion=False)


def _indoor() -> World:
    return indoor_scene(0)


def wedge(angle_deg: float, length_m: float = 10.0, height_m: float = 2.5) -> World:
    """A triangular room (an inclusion fence with floor and ceiling): the back wall at x = 0,
    the far corner of angle_deg at (length_m, 0)."""
    w = length_m * math.tan(math.radians(angle_deg) / 2)
    outline = [(0.0, -w), (length_m, 0.0), (0.0, w)]
    return World.union(prism(outline, 0.0, height_m), name=f"wedge-{angle_deg:g}")


def thin_wall() -> World:
    """The lab's room with a 4 cm fin from the +y wall to y = -0.5 at x = 0 (into the wall and
    below the floor, so that no hidden face lies on the room's planes)."""
    fin = [(-0.02, -0.5), (0.02, -0.5), (0.02, 2.5), (-0.02, 2.5)]
    return World.union(
        room([-3.0, -2.0, 0.0], [3.0, 2.0, 2.5]),
        prism(fin, -0.5, 3.0, inside=False),
        name="thin-wall",
    )


def slot() -> World:
    """An 8 x 4 m room split at x = 0 by a 10 cm wall with a 1.2 m wide slot at y = 0."""
    return World.union(
        room([-4.0, -2.0, 0.0], [4.0, 2.0, 2.5]),
        box([-0.05, -2.5, -0.5], [0.05, -0.6, 3.0]),
        box([-0.05, 0.6, -0.5], [0.05, 2.5, 3.0]),
        name="slot",
    )


def _apex_30_outline() -> list[tuple[float, float]]:
    half, length, apex = math.radians(15.0), 37.0, (0.0, 30.0)
    return [
        apex,
        (apex[0] - length * math.sin(half), apex[1] - length * math.cos(half)),
        (apex[0] + length * math.sin(half), apex[1] - length * math.cos(half)),
    ]


def apex_30() -> World:
    """The real-autopilot trial's wedge: walls only, 37 m long, meeting at 30 degrees 30 m
    north (ENU +y) of the origin, from 5 m below to 30 m above it."""
    return World.union(prism(_apex_30_outline(), -5.0, 30.0, caps=False), name="apex-30")


def square_20() -> World:
    """The real-autopilot trial's square fence: walls only at x, y = +-10 m."""
    return World.union(
        prism(FENCE_OUTLINES["square-20"](), -5.0, 30.0, caps=False), name="square-20"
    )


# the shipped worlds that are one inclusion fence (walls only), by their outline (ENU x, y m,
# in order around it): what an autopilot's own fence is given to compare its avoidance
FENCE_OUTLINES: dict[str, Callable[[], list[tuple[float, float]]]] = {
    "apex-30": _apex_30_outline,
    "square-20": lambda: [(-10.0, -10.0), (10.0, -10.0), (10.0, 10.0), (-10.0, 10.0)],
}


SHIPPED: dict[str, Callable[[], World]] = {
    "lab": lab,
    "lab-empty": _lab_empty,
    "corridor": corridor,
    "clutter": clutter,
    "indoor": _indoor,
    "wedge-15": lambda: wedge(15.0),
    "wedge-30": lambda: wedge(30.0),
    "wedge-45": lambda: wedge(45.0),
    "thin-wall": thin_wall,
    "slot": slot,
    "apex-30": apex_30,
    "square-20": square_20,
}


def in_free_space(world: World, p: FloatArray) -> bool:
    """Whether p is in the world's free space: inside its enclosure and not inside a solid
    standing in it. Rays up and down each cross an odd number of surfaces (a random tilt keeps
    them off the triangles' shared edges); where nothing is above or below p (a fence of walls
    only, no floor or ceiling), most of three horizontal rays do."""
    from avoidance.geometry import count_crossings

    lo, hi = world.bounds()
    tris = world.triangles
    tilt = np.array([0.0123, 0.0371, 0.0])
    up = p + (hi[2] - p[2] + 1.0) * (np.array([0.0, 0.0, 1.0]) + tilt)
    down = p + (p[2] - lo[2] + 1.0) * (np.array([0.0, 0.0, -1.0]) + tilt)
    n_up, n_down = count_crossings(p, up, tris), count_crossings(p, down, tris)
    if n_up or n_down:
        return bool(n_up % 2 == 1 and n_down % 2 == 1)
    reach = float(np.linalg.norm(hi - lo)) + float(np.linalg.norm(p - (lo + hi) / 2)) + 1.0
    odd = 0
    for a in (0.1234, 2.2345, 4.3456):
        d = np.array([math.cos(a), math.sin(a), 0.0])
        odd += count_crossings(p, p + reach * d, tris) % 2
    return odd >= 2


def load_world(spec: str) -> World:
    """A World from a shipped name, a TOML world file or a mesh file (see the module doc)."""
    if spec in SHIPPED:
        return SHIPPED[spec]()
    path = Path(spec)
    suffix = path.suffix.lower()
    if suffix not in (".toml", *MESH_SUFFIXES):
        raise WorldFileError(
            f"{spec}: not a shipped world ({', '.join(SHIPPED)}) nor a .toml, .obj, .stl or .ply"
            " file"
        )
    if not path.is_file():
        raise WorldFileError(f"{spec}: no such file")
    if suffix == ".toml":
        return _load_toml(path)
    return World(_mesh_triangles(path), two_sided=True, name=path.name)


def _mesh_triangles(path: Path) -> FloatArray:
    import trimesh

    try:
        loaded = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many kinds for a bad file
        raise WorldFileError(f"{path}: cannot read the mesh: {exc}") from exc
    tris = np.asarray(getattr(loaded, "triangles", np.zeros((0, 3, 3))), dtype=float)
    if tris.ndim != 3 or len(tris) == 0:
        raise WorldFileError(f"{path}: the mesh has no triangles")
    if not np.all(np.isfinite(tris)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(tris), axis=(1, 2)))[0])
        raise WorldFileError(f"{path}: triangle {bad} has non-finite coordinates")
    return tris


_KEYS = {
    "room": {"lo", "hi"},
    "box": {"lo", "hi"},
    "plane": {"point", "normal", "half_size"},
    "mesh": {"path"},
    "fence": {"vertices", "floor", "ceiling", "inside", "caps"},
}


def _vector(path: Path, where: str, value: object) -> FloatArray:
    numbers = isinstance(value, list) and all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in value
    )
    arr = np.asarray(value, dtype=float) if numbers else np.zeros(0)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise WorldFileError(
            f"{path}: {where} must be a list of three finite numbers, got {value!r}"
        )
    return arr


def _number(path: Path, where: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise WorldFileError(f"{path}: {where} must be a finite number, got {value!r}")
    return float(value)


def _fence(path: Path, where: str, entry: dict[str, object]) -> FloatArray:
    if "vertices" not in entry:
        raise WorldFileError(f"{path}: {where}: missing key 'vertices'")
    if "ceiling" not in entry:
        raise WorldFileError(f"{path}: {where}: missing key 'ceiling'")
    vertices = entry["vertices"]
    pairs = isinstance(vertices, list) and all(
        isinstance(v, list)
        and len(v) == 2
        and all(isinstance(c, int | float) and not isinstance(c, bool) for c in v)
        for v in vertices
    )
    if not pairs:
        raise WorldFileError(
            f"{path}: {where}.vertices must be a list of [x, y] pairs, got {vertices!r}"
        )
    flags = {}
    for key in ("inside", "caps"):
        flag = entry.get(key, True)
        if not isinstance(flag, bool):
            raise WorldFileError(f"{path}: {where}.{key} must be true or false, got {flag!r}")
        flags[key] = flag
    floor = _number(path, f"{where}.floor", entry.get("floor", 0.0))
    ceiling = _number(path, f"{where}.ceiling", entry["ceiling"])
    if not ceiling > floor:
        raise WorldFileError(f"{path}: {where}: ceiling {ceiling} must be above floor {floor}")
    return prism(vertices, floor, ceiling, inside=flags["inside"], caps=flags["caps"])


def _load_toml(path: Path) -> World:
    try:
        doc = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise WorldFileError(f"{path}: cannot read: {exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise WorldFileError(f"{path}: not valid TOML: {exc}") from exc
    unknown = set(doc) - set(_KEYS) - {"name"}
    if unknown:
        raise WorldFileError(
            f"{path}: unknown key {sorted(unknown)[0]!r}; known: name, " + ", ".join(_KEYS)
        )
    parts: list[FloatArray] = []
    two_sided = False
    for kind, allowed in _KEYS.items():
        entries = doc.get(kind, [])
        if not isinstance(entries, list):
            raise WorldFileError(f"{path}: {kind} must be an array of tables ([[{kind}]])")
        for i, entry in enumerate(entries):
            where = f"{kind}[{i}]"
            extra = set(entry) - allowed
            if extra:
                raise WorldFileError(
                    f"{path}: {where}: unknown key {sorted(extra)[0]!r}; "
                    f"known: {', '.join(sorted(allowed))}"
                )
            try:
                if kind in ("room", "box"):
                    for key in ("lo", "hi"):
                        if key not in entry:
                            raise WorldFileError(f"{path}: {where}: missing key {key!r}")
                    lo = _vector(path, f"{where}.lo", entry["lo"])
                    hi = _vector(path, f"{where}.hi", entry["hi"])
                    parts.append(room(lo, hi) if kind == "room" else box(lo, hi))
                elif kind == "plane":
                    for key in ("point", "normal"):
                        if key not in entry:
                            raise WorldFileError(f"{path}: {where}: missing key {key!r}")
                    normal = _vector(path, f"{where}.normal", entry["normal"])
                    if not np.linalg.norm(normal) > 0:
                        raise WorldFileError(f"{path}: {where}.normal must not be zero")
                    half = entry.get("half_size", 50.0)
                    if not (
                        isinstance(half, int | float)
                        and not isinstance(half, bool)
                        and math.isfinite(half)
                        and half > 0
                    ):
                        raise WorldFileError(f"{path}: {where}.half_size must be > 0")
                    parts.append(
                        plane(_vector(path, f"{where}.point", entry["point"]), normal, float(half))
                    )
                elif kind == "fence":
                    parts.append(_fence(path, where, entry))
                else:
                    if "path" not in entry or not isinstance(entry["path"], str):
                        raise WorldFileError(f"{path}: {where}: missing key 'path'")
                    mesh_path = path.parent / entry["path"]
                    if not mesh_path.is_file():
                        raise WorldFileError(f"{path}: {where}: no such mesh file {mesh_path}")
                    parts.append(_mesh_triangles(mesh_path))
                    two_sided = True
            except WorldError as exc:
                raise WorldFileError(f"{path}: {where}: {exc}") from exc
    if not parts:
        raise WorldFileError(
            f"{path}: the world has no obstacles (no room, box, plane, fence or mesh)"
        )
    name = doc.get("name", path.stem)
    return World.union(*parts, name=str(name), two_sided=two_sided)
