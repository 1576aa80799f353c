"""The pretend vehicles, until interrupted: `groundstation emulate ardrone` (an AR.Drone on UDP)
and `groundstation sitl` (an ArduCopter-like MAVLink vehicle), each flying the simulated
vehicle in a world."""

from __future__ import annotations

import asyncio
import json
import math
import signal
import sys
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

import numpy as np

from avoidance import ArDroneModel, ArDroneParams, VelocityModel, VelocityParams, World
from drivers.ardrone.emulator import ArDroneEmulatorCore, EmulatorConfig
from drivers.ardrone.server import ArDroneEmulator
from drivers.mavlink.sitl import SitlServer
from drivers.mavlink.vehicle import PlantKind, SitlConfig, SitlVehicleCore
from drivers.sim import SimConfig, SimVehicle
from groundstation.worlds import load_world

FloatArray = np.ndarray
HULL_RADIUS_M = 0.26  # half the width of the AR.Drone 2.0 with its indoor hull (0.517 m)


def surfaces_below(world: World, x: float, y: float) -> FloatArray:
    """The heights (sorted) where the vertical line through (x, y) meets the world."""
    tris = world.triangles
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    v0, v1 = b[:, :2] - a[:, :2], c[:, :2] - a[:, :2]
    den = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
    ok = np.abs(den) > 1e-12  # vertical triangles have no height of their own here
    a, b, c, v0, v1, den = a[ok], b[ok], c[ok], v0[ok], v1[ok], den[ok]
    d = np.array([x, y]) - a[:, :2]
    s = (d[:, 0] * v1[:, 1] - d[:, 1] * v1[:, 0]) / den
    t = (v0[:, 0] * d[:, 1] - v0[:, 1] * d[:, 0]) / den
    inside = (s >= -1e-9) & (t >= -1e-9) & (s + t <= 1 + 1e-9)
    z = a[:, 2] + s * (b[:, 2] - a[:, 2]) + t * (c[:, 2] - a[:, 2])
    return np.sort(z[inside])


def floor_under(world: World, x: float, y: float, z_probe: float | None = None) -> float:
    """The surface the drone stands on at (x, y): the highest one below z_probe (default 1 m
    above the lowest surface there); 0 when nothing is under (x, y)."""
    zs = surfaces_below(world, x, y)
    if len(zs) == 0:
        return 0.0
    probe = float(zs[0]) + 1.0 if z_probe is None else z_probe
    below = zs[zs <= probe]
    return float(below[-1]) if len(below) else 0.0


@dataclass(frozen=True)
class EmulatedDrone:
    core: ArDroneEmulatorCore
    world: World
    start_m: FloatArray


def _vehicle(
    world_spec: str,
    start_xy: tuple[float, float] | None,
    plant: object,
    n_x: int,
    seed: int,
    frame_s: float = SimConfig.frame_s,
) -> tuple[World, SimVehicle]:
    world = load_world(world_spec)
    lo, hi = world.bounds()
    x, y = start_xy if start_xy is not None else ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2)
    floor = floor_under(world, x, y)
    x0 = np.zeros(n_x)
    x0[:3] = (x, y, floor)

    def clearance(p: FloatArray) -> float:
        return world.distance(p, 2.0) - HULL_RADIUS_M

    vehicle = SimVehicle(
        plant,  # type: ignore[arg-type]
        x0,
        config=SimConfig(floor_z_m=floor, frame_s=frame_s),
        rng=np.random.default_rng(seed),
        clearance=clearance,
    )
    return world, vehicle


def make_ardrone(
    world_spec: str = "lab",
    start_xy: tuple[float, float] | None = None,
    *,
    seed: int = 0,
    config: EmulatorConfig | None = None,
) -> EmulatedDrone:
    """An emulated AR.Drone on the floor of a world (at start_xy, default the centre of the
    world's bounds; see floor_under), its plant the AR.Drone model with the drone's widest
    limits (0.52 rad of tilt, 2 m/s vertical)."""
    plant = ArDroneModel(ArDroneParams(max_tilt_rad=0.52, max_vz_m_s=2.0))
    world, vehicle = _vehicle(world_spec, start_xy, plant, plant.n_x, seed)
    return EmulatedDrone(ArDroneEmulatorCore(vehicle, config), world, vehicle.state[:3].copy())


# ArduCopter's velocity loop: VelocityParams' defaults with ArduCopter's shaping of its
# acceleration limit (the emulated SITL vehicle's plant, and a `mavlink:` URI's defaults)
ARDUCOPTER_PROFILE = VelocityParams(shaping="arducopter")


def make_sitl(
    world_spec: str = "lab",
    model: PlantKind = "velocity",
    start_xy: tuple[float, float] | None = None,
    *,
    seed: int = 0,
    config: SitlConfig | None = None,
) -> tuple[SitlVehicleCore, World]:
    """The SITL vehicle on the floor of a world: the velocity model (a GUIDED copter's
    velocity loop, with ArduCopter's shaping of its acceleration limit: the profile a
    `mavlink:` URI names by default) or the AR.Drone model flown by attitude, with
    ArduCopter's 30 degrees of tilt and 2.5 m/s climb."""
    plant: VelocityModel | ArDroneModel
    if model == "velocity":
        plant = VelocityModel(ARDUCOPTER_PROFILE)
    else:
        plant = ArDroneModel(ArDroneParams(max_tilt_rad=0.52, max_vz_m_s=2.5))
    cfg = config or SitlConfig()
    # the vehicle's frames are the autopilot's control steps
    world, vehicle = _vehicle(world_spec, start_xy, plant, plant.n_x, seed, cfg.control_step_s)
    return SitlVehicleCore(vehicle, model, cfg), world


def summary(drone: EmulatedDrone) -> dict[str, object]:
    core = drone.core
    st = core.stats
    clear = st.min_flying_clearance_m
    return {
        "emulator": "ardrone",
        "state": core.ctrl.name,
        "position_m": [round(float(v), 4) for v in core.vehicle.state[:3]],
        "at_datagrams": st.at_datagrams,
        "at_commands": st.at_commands,
        "at_dropped": dict(st.at_dropped),
        "stale_sequence": st.stale_sequence,
        "pcmd": st.pcmd,
        "configs": st.configs,
        "configs_rejected": st.configs_rejected,
        "ftrims": st.ftrims,
        "watchdog_trips": st.watchdog_trips,
        "emergencies": st.emergencies,
        "navdata_sent": st.navdata_sent,
        "min_flying_clearance_m": None if math.isinf(clear) else round(clear, 4),
    }


async def _until_interrupted(
    ready: dict[str, object], close: Callable[[], Awaitable[None]]
) -> None:
    """Print the ready line, serve until SIGINT or SIGTERM, then close."""
    print(json.dumps(ready), flush=True)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        await stop.wait()
    finally:
        await close()


def vehicle_poses(vehicle: SimVehicle, body_id: int) -> Callable[[float], list[object]]:
    """The simulated vehicle's true pose now, as a mocap body (the AR.Drone has no position
    of its own: in the lab, OptiTrack gives it)."""
    from drivers.natnet.emulator import BodyPose
    from estimation import quaternion_from

    def poses(_t: float) -> list[object]:
        x = vehicle.state
        r = x[6:9] if len(x) >= 9 else np.zeros(3)
        return [BodyPose(body_id, x[0:3].copy(), quaternion_from(r, vehicle.yaw_rad))]

    return poses


async def serve(
    drone: EmulatedDrone,
    host: str,
    at_port: int,
    navdata_port: int,
    natnet_port: int | None = None,
) -> int:
    """The AR.Drone on its ports; with natnet_port, also a NatNet server (unicast to each
    client that connects) streaming the drone's true pose as rigid body 1, "ardrone"."""
    server = ArDroneEmulator(drone.core, host, at_port, navdata_port)
    mocap = None
    try:
        at, nav = await server.start()
        if natnet_port is not None:
            from drivers.natnet.emulator import NatNetServer, NatNetServerCore

            core = NatNetServerCore(
                {1: "ardrone"},
                vehicle_poses(drone.core.vehicle, 1),  # type: ignore[arg-type]
                multicast=None,
                latency_s=0.0,  # the pose streamed is the vehicle's now
            )
            mocap = NatNetServer(core, host, natnet_port)
            natnet_port = await mocap.start()
    except OSError as exc:
        await server.close()
        print(f"groundstation emulate ardrone: cannot bind {host}: {exc}", file=sys.stderr)
        return 2
    ready: dict[str, object] = {
        "emulator": "ardrone",
        "host": host,
        "at_port": at,
        "navdata_port": nav,
        "world": drone.world.name,
        "start_m": [round(float(v), 4) for v in drone.start_m],
    }
    if mocap is not None:
        ready["natnet_uri"] = (
            f"natnet://{host}?command_port={natnet_port}&body=ardrone&multicast=off"
        )

    async def close() -> None:
        if mocap is not None:
            await mocap.close()
        await server.close()

    await _until_interrupted(ready, close)
    print(json.dumps(summary(drone)), flush=True)
    return 0


def sitl_summary(core: SitlVehicleCore, server: SitlServer) -> dict[str, object]:
    v = core.vehicle
    st = core.stats
    return {
        "sitl": "arducopter",
        "mode": core.mode,
        "armed": core.armed,
        "position_m": [round(float(x), 4) for x in v.state[:3]],
        "messages": dict(st.messages),
        "rejected": server.dropped,
        "commands": dict(st.commands),
        "velocity_targets": st.velocity_targets,
        "attitude_targets": st.attitude_targets,
        "ignored_targets": st.ignored_targets,
        "target_timeouts": st.target_timeouts,
        "min_flying_clearance_m": None
        if math.isinf(core.min_air_clearance_m)
        else round(core.min_air_clearance_m, 4),
    }


async def serve_sitl(
    core: SitlVehicleCore, world: World, listen: str, key: bytes | None, speedup: float
) -> int:
    server = SitlServer(core, listen, key=key, speedup=speedup)
    try:
        port = await server.start()
    except Exception as exc:  # a bad address or a busy port: say which
        print(f"groundstation sitl: cannot listen on {listen}: {exc}", file=sys.stderr)
        return 2
    e = server.endpoint
    ready = {
        "sitl": "arducopter",
        "listen": f"{e.kind}:{e.host}:{port}",
        "system_id": core.config.system_id,
        "model": core.kind,
        "world": world.name,
        "start_m": [round(float(x), 4) for x in core.vehicle.state[:3]],
        "signed": key is not None,
        "speedup": speedup,
    }
    await _until_interrupted(ready, server.close)
    print(json.dumps(sitl_summary(core, server)), flush=True)
    return 0


# --- pose emulators ----------------------------------------------------------------------------


def pose_path(
    world_spec: str,
    start_xy: tuple[float, float] | None,
    radius_m: float = 1.0,
    height_m: float = 1.0,
) -> tuple[World, tuple[float, float, float]]:
    """Where the emulated pose flies: a circle of radius_m, height_m above the floor, round
    start_xy (default the centre of the world's bounds)."""
    world = load_world(world_spec)
    lo, hi = world.bounds()
    x, y = start_xy if start_xy is not None else ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2)
    return world, (x, y, floor_under(world, x, y) + height_m)


async def serve_natnet(
    *,
    world_spec: str,
    start_xy: tuple[float, float] | None,
    host: str,
    command_port: int,
    data_port: int,
    multicast: str | None,
    version: str,
    rate_hz: float,
    body_id: int,
    body_name: str,
    replay: str | None,
    frames: list[bytes],
) -> int:
    """`groundstation emulate natnet`: a NatNet server streaming a body flying a circle in the
    world (or `frames`, read from the capture `replay`, as they were), until interrupted."""
    from drivers.natnet.codec import Version
    from drivers.natnet.emulator import NatNetServer, NatNetServerCore, circle_poses

    try:
        v = Version.parse(version)
        world, centre = pose_path(world_spec, start_xy)
        core = NatNetServerCore(
            {body_id: body_name},
            None if frames else circle_poses(body_id, centre),
            version=v,
            rate_hz=rate_hz,
            data_port=data_port,
            multicast=multicast,
            replay=frames,
        )
    except (OSError, ValueError) as exc:
        print(f"groundstation emulate natnet: {exc}", file=sys.stderr)
        return 2
    server = NatNetServer(core, host, command_port)
    try:
        port = await server.start()
    except OSError as exc:
        print(
            f"groundstation emulate natnet: cannot bind {host}:{command_port}: {exc}",
            file=sys.stderr,
        )
        return 2
    query = f"command_port={port}&body={body_name}" + ("" if multicast else "&multicast=off")
    ready = {
        "emulator": "natnet",
        "host": host,
        "command_port": port,
        "data_port": data_port,
        "multicast": multicast,
        "version": str(v),
        "rate_hz": rate_hz,
        "body": {"id": body_id, "name": body_name},
        "world": world.name,
        "replay": replay,
        "uri": f"natnet://{host}?{query}",
    }
    await _until_interrupted(ready, server.close)
    print(
        json.dumps(
            {"emulator": "natnet", "frames_sent": server.frames_sent, "commands": dict(core.counts)}
        ),
        flush=True,
    )
    return 0


async def serve_pose(
    *,
    to: str,
    world_spec: str,
    start_xy: tuple[float, float] | None,
    rate_hz: float,
    json_lines: bool,
) -> int:
    """`groundstation emulate pose --to udp://HOST:PORT|zenoh://KEY`: the UDP pose stream's
    format (drivers.udppose), a body flying a circle, until interrupted."""
    import socket

    from drivers.natnet.emulator import circle_poses
    from drivers.udppose import encode, encode_json, wire_pose
    from drivers.zenohpose import ZenohPosePublisher

    scheme = to.partition(":")[0].lower()
    try:
        world, centre = pose_path(world_spec, start_xy)
        send: Callable[[bytes], None]
        if scheme == "udp":
            from urllib.parse import urlsplit

            parts = urlsplit(to)
            if not parts.hostname or not parts.port:
                raise ValueError(f"{to}: say where to send: udp://HOST:PORT")
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            dest = (parts.hostname, parts.port)

            def send(b: bytes) -> None:
                sock.sendto(b, dest)

            close: Callable[[], None] = sock.close
        elif scheme == "zenoh":
            pub = ZenohPosePublisher(to)
            await asyncio.to_thread(pub.open)

            send = pub.put
            close = pub.close
        else:
            raise ValueError(f"{to}: send to udp://HOST:PORT or zenoh://KEY")
    except (OSError, ValueError) as exc:
        print(f"groundstation emulate pose: {exc}", file=sys.stderr)
        return 2
    poses = circle_poses(0, centre)
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    sent = 0

    async def stream() -> None:
        nonlocal sent
        period = 1.0 / rate_hz
        nxt = loop.time()
        while True:
            nxt += period
            await asyncio.sleep(max(0.0, nxt - loop.time()))
            t = loop.time() - t0
            (b,) = poses(t)
            w = wire_pose(sent + 1, b.position_m, b.attitude_xyzw, stamp_s=t)
            send(encode_json(w) if json_lines else encode(w))
            sent += 1

    task = asyncio.create_task(stream())

    async def stop() -> None:
        from drivers.aio import stop_task

        await stop_task(task)
        close()

    ready = {
        "emulator": "pose",
        "to": to,
        "rate_hz": rate_hz,
        "world": world.name,
        "format": "json" if json_lines else "binary",
    }
    await _until_interrupted(ready, stop)
    print(json.dumps({"emulator": "pose", "sent": sent}), flush=True)
    return 0
