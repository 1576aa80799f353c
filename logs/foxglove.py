"""Foxglove's own message types for the 3D panel, JSON-encoded under their schema names
(Foxglove recognises `foxglove.SceneUpdate` and `foxglove.FrameTransform` by name whatever
the encoding): the world's triangles, the vehicle's sphere, the nominal and the safe predicted
paths and their ends (the beacons p(tau, 0) and p(tau, du) of the thesis's Fig. 4.5), and the
vehicle's frame. The schemas list the fields this project writes."""

from __future__ import annotations

from typing import Any

import numpy as np

_NUM = {"type": "number"}
_T = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_P3 = {"type": "object", "properties": {"x": _NUM, "y": _NUM, "z": _NUM}}
_Q = {"type": "object", "properties": {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM}}
_ARR = {"type": "array"}
_ENTITY = {
    "type": "object",
    "properties": {
        "timestamp": _T,
        "frame_id": {"type": "string"},
        "id": {"type": "string"},
        "lifetime": _T,
        "frame_locked": {"type": "boolean"},
        "metadata": _ARR,
        "arrows": _ARR,
        "cubes": _ARR,
        "spheres": _ARR,
        "cylinders": _ARR,
        "lines": _ARR,
        "triangles": _ARR,
        "texts": _ARR,
        "models": _ARR,
    },
}
SCHEMAS: dict[str, tuple[str, dict[str, object]]] = {
    "/scene": (
        "foxglove.SceneUpdate",
        {
            "type": "object",
            "title": "foxglove.SceneUpdate",
            "properties": {"deletions": _ARR, "entities": {"type": "array", "items": _ENTITY}},
        },
    ),
    "/tf": (
        "foxglove.FrameTransform",
        {
            "type": "object",
            "title": "foxglove.FrameTransform",
            "properties": {
                "timestamp": _T,
                "parent_frame_id": {"type": "string"},
                "child_frame_id": {"type": "string"},
                "translation": _P3,
                "rotation": _Q,
            },
        },
    ),
}
_IDENTITY_Q = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
_IDENTITY = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": _IDENTITY_Q}
_PARTS = ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models")


def stamp(t_s: float) -> dict[str, int]:
    ns = max(0, round(t_s * 1e9))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _pt(p: Any) -> dict[str, float]:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def _entity(t_s: float, ident: str, **parts: list[Any]) -> dict[str, Any]:
    e: dict[str, Any] = {
        "timestamp": stamp(t_s),
        "frame_id": "world",
        "id": ident,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [],
    }
    for k in _PARTS:
        e[k] = parts.get(k, [])
    return e


def world_scene(t_s: float, triangles: np.ndarray) -> dict[str, Any]:
    """The world's triangles as one triangle list (grey, half transparent)."""
    pts = [_pt(p) for tri in np.asarray(triangles) for p in tri]
    prim = {
        "pose": _IDENTITY,
        "points": pts,
        "color": {"r": 0.6, "g": 0.6, "b": 0.65, "a": 0.5},
        "colors": [],
        "indices": [],
    }
    return {"deletions": [], "entities": [_entity(t_s, "world", triangles=[prim])]}


def vehicle_scene(
    t_s: float,
    position: Any,
    radius_m: float,
    nominal_path: Any | None,
    safe_path: Any | None,
) -> dict[str, Any]:
    """The vehicle's sphere of its radius, the nominal (red) and safe (green) predicted
    paths, and their ends."""
    d = 2 * radius_m
    spheres = [
        {
            "pose": {"position": _pt(position), "orientation": _IDENTITY_Q},
            "size": {"x": d, "y": d, "z": d},
            "color": {"r": 0.1, "g": 0.4, "b": 0.9, "a": 0.6},
        }
    ]
    lines = []
    for path, color in (
        (nominal_path, {"r": 0.9, "g": 0.2, "b": 0.2, "a": 1.0}),
        (safe_path, {"r": 0.1, "g": 0.8, "b": 0.2, "a": 1.0}),
    ):
        if path is None or len(path) == 0:
            continue
        lines.append(
            {
                "type": 0,  # a line strip
                "pose": _IDENTITY,
                "thickness": 0.02,
                "scale_invariant": False,
                "points": [_pt(p) for p in path],
                "color": color,
                "colors": [],
                "indices": [],
            }
        )
        spheres.append(
            {
                "pose": {"position": _pt(path[-1]), "orientation": _IDENTITY_Q},
                "size": {"x": 0.08, "y": 0.08, "z": 0.08},
                "color": color,
            }
        )
    return {"deletions": [], "entities": [_entity(t_s, "vehicle", spheres=spheres, lines=lines)]}


def frame_transform(t_s: float, position: Any, attitude_xyzw: Any | None) -> dict[str, Any]:
    """The vehicle's frame in the world's."""
    q = attitude_xyzw if attitude_xyzw is not None else (0.0, 0.0, 0.0, 1.0)
    return {
        "timestamp": stamp(t_s),
        "parent_frame_id": "world",
        "child_frame_id": "vehicle",
        "translation": _pt(position),
        "rotation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])},
    }
