"""Every vehicle URI the application knows: the drivers' registry plus `sim://`, whose plant
is one of the avoidance models.

``sim://WORLD[?model=ardrone|velocity&speedup=1&seed=0&x=X&y=Y&noise_m=0&latency_s=0
&pose_delay_s=0&dropout=0&command_period_s=0&gust=0&mismatch=0&takeoff_m=1&takeoff_speed=0.5
&landing_speed=0.4]``: WORLD is a shipped world's name or a world file (``sim://lab``,
``sim:///home/me/room.toml``); the vehicle starts on the floor at (x, y) (default the
centre), takes off to takeoff_m at takeoff_speed and lands at landing_speed (m/s, up to its
vertical bound); mismatch scales the plant's gains
(AR.Drone) or time constant (velocity) by 1 + mismatch, so the filter's model is wrong by that
much; the rest are `drivers.sim.SimConfig`'s imperfections (the campaign's
`draw_disturbances` draws the same ones: one simulator flies both).

A velocity-flown vehicle (``mavlink:`` with control=velocity, ``sim://...?model=velocity``)
takes its profile from the same URI: ``speed`` (full stick, m/s), ``climb`` (m/s), ``accel``
(m/s^2), ``time_constant`` (s), ``yaw_rate`` (rad/s), ``delay`` (s: how long after a setpoint
is sent the vehicle starts to follow it; a simulated vehicle then follows its commands that
late, on top of its own ``latency_s``, which the filter is not told), ``shaping`` (clip or
arducopter: how the acceleration limit is shared out) and ``accel_z`` (m/s^2, the vertical
limit of the arducopter shaping; a `mavlink:` vehicle's default is arducopter, a simulated
one's clip), avoidance.VelocityParams.
The driver's
input bounds, the filter's model (`filter_model`) and the stick mapping
(`LoiterMapping.for_profile(vehicle_profile(uri))`) are all made from it, so they agree.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Literal
from urllib.parse import parse_qs, urlencode, urlsplit

import numpy as np

from avoidance import ArDroneModel, ArDroneParams, VehicleModel, VelocityModel, VelocityParams
from avoidance.errors import InvalidInputError
from avoidance.models import PROFILE_CHOICES, PROFILE_KEYS, profile_from_query
from drivers.base import VehicleDriver
from drivers.errors import DriverError, UriError
from drivers.registry import register_vehicle, vehicle_driver
from drivers.sim import SimConfig, SimVehicle
from drivers.sim.driver import SimDriver
from drivers.sim.flight import LANDING_DESCENT_M_S, TAKEOFF_CLIMB_M_S
from groundstation.emulate import ARDUCOPTER_PROFILE, HULL_RADIUS_M, floor_under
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
    "takeoff_speed": TAKEOFF_CLIMB_M_S,
    "landing_speed": LANDING_DESCENT_M_S,
}


# a `mavlink:` vehicle's profile before its URI's keys: the driver flies ArduPilot's GUIDED
# mode, whose position controller shares its acceleration limit out its own way
# (VelocityParams.shaping; `shaping=clip` for an autopilot that clips the whole correction)
MAVLINK_PROFILE = ARDUCOPTER_PROFILE


def split_profile(uri: str) -> tuple[str, VelocityParams]:
    """The URI without its profile keys, and the vehicle profile they name (the defaults for
    those not given: MAVLINK_PROFILE's for `mavlink:`, VelocityParams()'s otherwise);
    UriError naming a bad value."""
    head, _, query_text = uri.partition("?")
    query = parse_qs(query_text, keep_blank_values=True)
    base = MAVLINK_PROFILE if head.partition(":")[0].lower() == "mavlink" else None
    try:
        profile = profile_from_query(query, base)
    except InvalidInputError as exc:
        raise UriError(f"{uri}: {exc}") from None
    profile_keys = PROFILE_KEYS.keys() | PROFILE_CHOICES.keys()
    rest = [(k, v) for k, vs in query.items() if k not in profile_keys for v in vs]
    return (f"{head}?{urlencode(rest)}" if rest else head), profile


def vehicle_profile(uri: str) -> VelocityParams:
    """The vehicle profile a URI names (see the module docstring)."""
    return split_profile(uri)[1]


def filter_model(uri: str) -> VehicleModel:
    """The filter's model for a vehicle URI: the AR.Drone's for ``ardrone://`` and
    ``sim://...`` (the default plant), the velocity model of the URI's profile otherwise."""
    scheme = uri.partition(":")[0].lower()
    query = parse_qs(uri.partition("?")[2])
    ardrone = scheme == "ardrone" or (
        scheme == "sim" and query.get("model", ["ardrone"])[-1] == "ardrone"
    )
    if scheme == "mavlink" and query.get("control", ["velocity"])[-1] == "attitude":
        return ArDroneModel()
    return ArDroneModel() if ardrone else VelocityModel(vehicle_profile(uri))


def sim_driver(uri: str) -> SimDriver:
    """The driver for a ``sim://`` URI (see the module docstring)."""
    uri, profile = split_profile(uri)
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
        plant = VelocityModel(replace(profile, time_constant_s=profile.time_constant_s * k))
    lo, hi = world.bounds()
    x, y = (xy[0], xy[1]) if xy else ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2)
    x0 = np.zeros(plant.n_x)
    floor = floor_under(world, x, y)
    x0[:3] = (x, y, floor)
    try:
        config = SimConfig(
            # the profile's delay is the vehicle's own, which the filter's model knows;
            # latency_s is what it does not
            command_latency_s=values["latency_s"]
            + (profile.command_delay_s if model == "velocity" else 0.0),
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
    try:
        return SimDriver(
            vehicle,
            kind,
            speedup=values["speedup"],
            takeoff_m=values["takeoff_m"],
            takeoff_speed_m_s=values["takeoff_speed"],
            landing_speed_m_s=values["landing_speed"],
        )
    except DriverError as exc:
        raise UriError(f"{uri}: {exc}") from None


def _mavlink_driver(uri: str) -> VehicleDriver:
    from drivers.mavlink.driver import MavlinkDriver, parse_uri

    rest, profile = split_profile(uri)
    return MavlinkDriver(
        parse_uri(rest),
        max_speed_xy_m_s=profile.max_speed_xy_m_s,
        max_speed_z_m_s=profile.max_speed_z_m_s,
    )


def open_vehicle(uri: str) -> VehicleDriver:
    """The driver for any vehicle URI the application knows (not yet open); a velocity
    vehicle's input bounds are its URI's profile."""
    register_vehicle("sim", sim_driver)
    register_vehicle("mavlink", _mavlink_driver)
    return vehicle_driver(uri)
