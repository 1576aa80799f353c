"""Every vehicle URI the application knows: the drivers' registry plus `sim://`, whose plant
is one of the avoidance models.

``sim://WORLD[?model=ardrone|velocity&speedup=1&seed=0&x=X&y=Y&noise_m=0&latency_s=0
&pose_delay_s=0&dropout=0&command_period_s=0&gust=0&mismatch=0&takeoff_m=1]``: WORLD is a
shipped world's name or a world file (``sim://lab``, ``sim:///home/me/room.toml``); the
vehicle starts on the floor at (x, y) (default the centre); mismatch scales the plant's gains
(AR.Drone) or time constant (velocity) by 1 + mismatch, so the filter's model is wrong by that
much; the rest are `drivers.sim.SimConfig`'s imperfections (the campaign's
`draw_disturbances` draws the same ones: one simulator flies both).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Literal
from urllib.parse import parse_qs, urlsplit

import numpy as np

from avoidance import ArDroneModel, ArDroneParams, VelocityModel, VelocityParams
from drivers.base import VehicleDriver
from drivers.errors import DriverError, UriError
from drivers.registry import register_vehicle, vehicle_driver
from drivers.sim import SimConfig, SimVehicle
from drivers.sim.driver import SimDriver
from groundstation.emulate import HULL_RADIUS_M, floor_under
from groundstation.worlds import WorldFileError, load_world

_FLOATS = {
    "speedup": 1.0,
    "noise_m": 0.0,
    "latency_s": 0.0,
    "pose_delay_s": 0.0,
    "dropout": 0.0,
    "command_period_s": 0.0,
    "gust": 0.0,
    "mismatch": 0.0,
    "takeoff_m": 1.0,
}


def sim_driver(uri: str) -> SimDriver:
    """The driver for a ``sim://`` URI (see the module docstring)."""
    parts = urlsplit(uri)
    spec = (parts.netloc + parts.path) or "lab"
    query = parse_qs(parts.query, keep_blank_values=True)
    known = set(_FLOATS) | {"model", "seed", "x", "y"}
    unknown = sorted(set(query) - known)
    if unknown:
        raise UriError(
            f"{uri}: unknown parameter {unknown[0]!r}; known: {', '.join(sorted(known))}"
        )
    try:
        values = {k: float(query[k][-1]) if k in query else d for k, d in _FLOATS.items()}
        seed = int(query.get("seed", ["0"])[-1])
        xy = [float(query[k][-1]) for k in ("x", "y") if k in query]
    except ValueError as exc:
        raise UriError(f"{uri}: {exc}") from None
    model = query.get("model", ["ardrone"])[-1]
    if model not in ("ardrone", "velocity"):
        raise UriError(f"{uri}: model must be ardrone or velocity, got {model!r}")
    if len(xy) == 1:
        raise UriError(f"{uri}: give both x and y, or neither")
    try:
        world = load_world(spec)
    except WorldFileError as exc:
        raise UriError(f"{uri}: {exc}") from None
    k = 1.0 + values["mismatch"]
    plant: ArDroneModel | VelocityModel
    if model == "ardrone":
        p = ArDroneParams()
        plant = ArDroneModel(
            replace(p, k_drag=p.k_drag * k, k_p1=p.k_p1 * k, k_p2=p.k_p2 * k, k_d=p.k_d * k)
        )
    else:
        plant = VelocityModel(VelocityParams(time_constant_s=VelocityParams().time_constant_s * k))
    lo, hi = world.bounds()
    x, y = (xy[0], xy[1]) if xy else ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2)
    x0 = np.zeros(plant.n_x)
    floor = floor_under(world, x, y)
    x0[:3] = (x, y, floor)
    try:
        config = SimConfig(
            command_latency_s=values["latency_s"],
            pose_noise_m=values["noise_m"],
            pose_delay_s=values["pose_delay_s"],
            pose_dropout=values["dropout"],
            command_period_s=values["command_period_s"],
            gust_m_s2=values["gust"],
            floor_z_m=floor,
        )
    except DriverError as exc:
        raise UriError(f"{uri}: {exc}") from None
    vehicle = SimVehicle(
        plant,
        x0,
        config=config,
        rng=np.random.default_rng(seed),
        clearance=lambda q: world.distance(q, 2.0) - HULL_RADIUS_M,
    )
    kind: Literal["ardrone", "velocity"] = "ardrone" if model == "ardrone" else "velocity"
    return SimDriver(vehicle, kind, speedup=values["speedup"], takeoff_m=values["takeoff_m"])


def open_vehicle(uri: str) -> VehicleDriver:
    """The driver for any vehicle URI the application knows (not yet open)."""
    register_vehicle("sim", sim_driver)
    return vehicle_driver(uri)
