"""The MAVLink driver against the built-in SITL vehicle over real UDP and TCP on 127.0.0.1."""

from __future__ import annotations

import asyncio
import math
import socket
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path

import numpy as np
import pytest
import pytest_asyncio
from pymavlink.dialects.v20 import ardupilotmega as mav
from scipy.spatial.transform import Rotation

from avoidance import ArDroneModel, ArDroneParams, VelocityModel
from drivers.errors import CommandRejected, LinkLost
from drivers.mavlink.codec import load_key
from drivers.mavlink.driver import MavlinkDriver, parse_uri
from drivers.mavlink.session import VehicleLost
from drivers.mavlink.sitl import SitlServer
from drivers.mavlink.vehicle import SitlConfig, SitlVehicleCore
from drivers.sim import SimConfig, SimVehicle
from drivers.types import FlightState, Telemetry, rotate_z

Factory = Callable[..., Awaitable[SitlServer]]


@pytest_asyncio.fixture
async def sitl() -> AsyncIterator[Factory]:
    servers: list[SitlServer] = []

    async def make(
        link: str = "tcp", kind: str = "velocity", key: bytes | None = None, speedup: float = 1.0
    ) -> SitlServer:
        plant = (
            VelocityModel()
            if kind == "velocity"
            else ArDroneModel(ArDroneParams(max_tilt_rad=0.52, max_vz_m_s=2.5))
        )
        core = SitlVehicleCore(
            SimVehicle(plant, np.zeros(plant.n_x), config=SimConfig(frame_s=0.01)),
            kind,  # type: ignore[arg-type]
            SitlConfig(ready_s=0.5),
        )
        server = SitlServer(core, f"{link}:127.0.0.1:0", key=key, speedup=speedup)
        await server.start()
        servers.append(server)
        return server

    yield make
    for s in servers:
        await s.close()


def _uri(server: SitlServer, extra: str = "") -> str:
    kind = "tcp" if server.endpoint.kind == "tcp" else "udpout"
    return f"mavlink:{kind}:127.0.0.1:{server.port}{extra}"


async def _until(
    drone: MavlinkDriver, done: Callable[[Telemetry], bool], timeout_s: float = 10.0
) -> Telemetry:
    async with asyncio.timeout(timeout_s):
        while True:
            t = await drone.next_telemetry(timeout_s)
            if done(t):
                return t


async def _fly(
    drone: MavlinkDriver, u: np.ndarray, done: Callable[[Telemetry], bool], timeout_s: float = 5.0
) -> Telemetry:
    """Hold the stick at u until done(telemetry)."""
    async with asyncio.timeout(timeout_s):
        while True:
            drone.send(u)
            t = await drone.next_telemetry(1.0)
            if t.velocity_m_s is not None and done(t):
                return t


@pytest.mark.asyncio
@pytest.mark.parametrize("link", ["tcp", "udpin"])
async def test_connect_stream_take_off_fly_land(sitl: Factory, link: str) -> None:
    server = await sitl(link)
    async with MavlinkDriver(parse_uri(_uri(server))) as drone:
        t = await _until(drone, lambda t: t.position_m is not None and t.attitude_xyzw is not None)
        assert t.mode == "STABILIZE" and t.armed is False
        assert server.core._streams[mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED][0] == pytest.approx(0.05)
        await drone.takeoff(1.5)
        t = drone.telemetry
        assert t is not None and t.mode == "GUIDED" and t.armed and t.position_m is not None
        assert t.position_m[2] == pytest.approx(1.5, abs=0.15)
        # the operator's velocity (heading frame: forward, left, up) moves the vehicle
        t = await _fly(drone, np.array([1.0, 0.0, 0.0]), lambda t: t.velocity_m_s[0] > 0.9)
        assert t.flight_state == FlightState.FLYING
        await drone.land()
        assert drone.telemetry is not None and drone.telemetry.armed is False
    assert server.dropped == {}
    assert server.core.vehicle.on_ground and server.core.vehicle.state[0] > 0.5


@pytest.mark.asyncio
async def test_a_diagonal_stick_keeps_the_heading(sitl: Factory) -> None:
    """The driver holds the heading when the yaw stick is centred: left to ArduCopter's
    WP_YAW_BEHAVIOR the nose (and with it the heading frame) would turn toward the velocity,
    and a held diagonal stick would fly a circle."""
    server = await sitl("tcp")
    async with MavlinkDriver(parse_uri(_uri(server))) as drone:
        await drone.takeoff(1.5)
        yaw0 = server.core.vehicle.yaw_rad
        diagonal = np.array([1.0, 1.0, 0.0])  # forward and left, held
        t = await _fly(drone, diagonal, lambda t: float(np.hypot(*t.velocity_m_s[:2])) > 1.3)
        for _ in range(40):  # two more seconds of the same stick
            drone.send(diagonal)
            t = await drone.next_telemetry(1.0)
        assert abs(math.remainder(server.core.vehicle.yaw_rad - yaw0, math.tau)) < 0.02
        assert t.velocity_m_s is not None
        v = rotate_z(t.velocity_m_s, -yaw0)  # in the starting heading frame: still diagonal
        assert v[0] == pytest.approx(1.0, abs=0.15) and v[1] == pytest.approx(1.0, abs=0.15)
        assert server.core.stats.velocity_targets > 20


@pytest.mark.asyncio
async def test_attitude_setpoints_tilt_the_vehicle(sitl: Factory) -> None:
    server = await sitl("tcp", kind="ardrone")
    async with MavlinkDriver(parse_uri(_uri(server, "?control=attitude"))) as drone:
        await drone.takeoff(1.0)
        # 0.2 rad nose down: forward
        t = await _fly(drone, np.array([0.0, 0.0, 0.2]), lambda t: t.velocity_m_s[0] > 0.5)
        assert t.attitude_xyzw is not None and t.velocity_m_s is not None
        _, pitch, roll = Rotation.from_quat(t.attitude_xyzw).as_euler("ZYX")
        assert pitch == pytest.approx(0.2, abs=0.03) and abs(roll) < 0.03
        assert t.velocity_m_s[0] > 0.5
        # it got there on attitude targets (about 11 of them at 20 Hz; 10 on a loaded machine)
        assert server.core.stats.attitude_targets >= 5 and server.core.stats.velocity_targets == 0


@pytest.mark.asyncio
async def test_a_denied_command_raises_with_its_result(sitl: Factory) -> None:
    server = await sitl("tcp")
    async with MavlinkDriver(parse_uri(_uri(server))) as drone:
        with pytest.raises(CommandRejected, match="denied"):
            await drone.set_mode("RTL")  # not simulated: denied
        await drone.set_mode("LAND")
        with pytest.raises(CommandRejected, match="MAV_CMD_COMPONENT_ARM_DISARM: failed"):
            await drone.arm()  # LAND is not armable
        with pytest.raises(CommandRejected, match="unsupported"):
            await drone.command(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH)
        assert any("Mode not armable" in s for s in drone.stats.status_texts)


@pytest.mark.asyncio
async def test_heartbeat_loss_is_detected_and_reported(sitl: Factory) -> None:
    server = await sitl("udpin")
    async with MavlinkDriver(parse_uri(_uri(server))) as drone:
        await server.close()  # the vehicle goes silent
        async with asyncio.timeout(6.0):
            while not any(isinstance(e, VehicleLost) for e in drone.events):
                await drone._changed.wait()
                drone._changed.clear()
        assert not drone.session.link_up and drone.stats.vehicle_losses == 1
        with pytest.raises(LinkLost):
            await drone.next_telemetry(0.3)


@pytest.mark.asyncio
async def test_signing_right_key_wrong_key_and_none(sitl: Factory, tmp_path: Path) -> None:
    right, wrong = tmp_path / "right.key", tmp_path / "wrong.key"
    right.write_text("our secret passphrase")
    wrong.write_text("an impostor's passphrase")
    server = await sitl("tcp", key=load_key(right))
    async with MavlinkDriver(parse_uri(_uri(server, f"?key={right}"))) as drone:
        await drone.set_mode("GUIDED")
        assert drone.dropped == {}
    # a wrong key: each side rejects the other's messages
    before = server.dropped.get("invalid signature", 0)
    impostor = MavlinkDriver(parse_uri(_uri(server, f"?key={wrong}")), open_timeout_s=1.5)
    with pytest.raises(LinkLost):
        await impostor.open()
    assert impostor.dropped.get("invalid signature", 0) > 0
    assert server.dropped.get("invalid signature", 0) > before
    # no key: it can read the vehicle (signing authenticates, it does not encrypt), but the
    # vehicle takes none of its commands
    before = server.dropped.get("invalid signature", 0)
    async with MavlinkDriver(parse_uri(_uri(server))) as unsigned:
        with pytest.raises(CommandRejected, match="no COMMAND_ACK"):
            await unsigned.command(mav.MAV_CMD_DO_SET_MODE, 1, 9, timeout_s=1.5)  # LAND
    assert server.dropped.get("invalid signature", 0) > before
    assert server.core.mode == "GUIDED"  # set by the right key only


@pytest.mark.asyncio
async def test_garbage_on_the_link_is_counted_and_ignored(sitl: Factory) -> None:
    server = await sitl("udpin")
    async with MavlinkDriver(parse_uri(_uri(server))) as drone:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for junk in (b"\xfd\x09\x00\x00\x00" + b"\x00" * 20, b"hello", bytes(range(256))):
                s.sendto(junk, ("127.0.0.1", server.port))
        await drone.set_mode("GUIDED")  # still flying the link
        assert sum(server.dropped.values()) >= 2
        assert server.core.mode == "GUIDED"


@pytest.mark.asyncio
async def test_parameters_over_the_link(sitl: Factory) -> None:
    server = await sitl("tcp")
    async with MavlinkDriver(parse_uri(_uri(server))) as drone:
        assert await drone.get_param("GUID_TIMEOUT") == 3.0
        assert await drone.set_param("DISARM_DELAY", 4.0) == 4.0
        assert server.core.params["DISARM_DELAY"] == 4.0
        with pytest.raises(CommandRejected, match="no PARAM_VALUE"):
            await drone.get_param("NO_SUCH_PARAM", timeout_s=0.5)


@pytest.mark.asyncio
async def test_a_serial_link_through_a_pseudo_terminal(sitl: Factory) -> None:
    """The driver on a real tty (a pty pair), bridged to the SITL vehicle's UDP port, as a
    telemetry radio would be."""
    import os

    server = await sitl("udpin")
    master, slave = os.openpty()
    loop = asyncio.get_running_loop()

    class Bridge(asyncio.DatagramProtocol):
        def datagram_received(self, data: bytes, addr: tuple[str | int, ...]) -> None:
            os.write(master, data)  # vehicle -> radio -> ground station

    udp, _ = await loop.create_datagram_endpoint(Bridge, remote_addr=("127.0.0.1", server.port))

    def from_tty() -> None:
        udp.sendto(os.read(master, 4096))  # ground station -> radio -> vehicle

    loop.add_reader(master, from_tty)
    try:
        uri = f"mavlink:{os.ttyname(slave)},57600"
        async with MavlinkDriver(parse_uri(uri)) as drone:
            await drone.set_mode("GUIDED")
            await drone.arm()
            assert drone.telemetry is not None and drone.telemetry.armed
            await drone.disarm()
    finally:
        loop.remove_reader(master)
        udp.close()
        os.close(master)
        os.close(slave)
    assert server.core.mode == "GUIDED" and not server.core.armed


@pytest.mark.asyncio
@pytest.mark.parametrize("link", ["tcp", "udpin"])
async def test_a_fence_uploaded_over_the_link_is_the_vehicles(sitl: Factory, link: str) -> None:
    """The mission protocol's fence upload, every vertex asked for and answered, on TCP and
    UDP; the vehicle holds the vertices sent, and a fence put on the map comes back to the
    local outline it was made from within the 1e-7 degree rounding (about a centimetre)."""
    from drivers.mavlink.codec import enu_to_latlon_e7, latlon_e7_to_enu
    from groundstation.worlds import FENCE_OUTLINES

    server = await sitl(link)
    origin = (-35.363261, 149.165230)
    outline = FENCE_OUTLINES["apex-30"]()
    vertices = [enu_to_latlon_e7(x, y, origin) for x, y in outline]
    async with MavlinkDriver(parse_uri(_uri(server))) as drone:
        await drone.upload_fence(vertices)
        assert server.core.fence == vertices
        assert server.core.stats.messages["MISSION_ITEM_INT"] == len(vertices)
        square = [enu_to_latlon_e7(x, y, origin) for x, y in FENCE_OUTLINES["square-20"]()]
        await drone.upload_fence(square)  # a second upload replaces the first
        assert server.core.fence == square
    back = [latlon_e7_to_enu(lat, lon, origin) for lat, lon in vertices]
    assert np.abs(np.array(back) - np.array(outline)).max() < 0.012


@pytest.mark.asyncio
async def test_sticks_go_out_as_rc_override_and_centre_when_the_caller_goes_quiet(
    sitl: Factory,
) -> None:
    server = await sitl("tcp")
    async with MavlinkDriver(parse_uri(_uri(server))) as drone:
        drone.sticks(roll=1.0, pitch=1.0, throttle=0.0, yaw=-0.5)  # right, forward, yaw left
        await asyncio.sleep(0.2)
        # pitch forward is the low end, as a radio sends it; channels 5-8 left to the radio
        assert server.core.rc_override == (2000, 1000, 1500, 1250, *(0xFFFF,) * 4)
        drone.sticks(roll=-0.3, pitch=-0.2, throttle=0.1, yaw=0.0)
        await asyncio.sleep(0.2)
        assert server.core.rc_override == (1350, 1600, 1550, 1500, *(0xFFFF,) * 4)
        await asyncio.sleep(drone.command_timeout_s + 0.3)  # the caller said nothing since
        assert server.core.rc_override == (1500, 1500, 1500, 1500, *(0xFFFF,) * 4)
        for bad in (1.2, math.nan):
            with pytest.raises(ValueError, match="stick pitch must be in"):
                drone.sticks(0.0, bad, 0.0, 0.0)


@pytest.mark.asyncio
async def test_an_ac_avoid_trials_operator_goes_out_as_the_radios_sticks(sitl: Factory) -> None:
    """fly_sticks (`trial --ac-avoid`'s loop): the operator's stick, full at the profile's
    speed, as pitch and roll each tick (left is roll to the left, below 1500 us), and the
    sticks centred once the flight ends."""
    from groundstation.arducopter import fly_sticks

    server = await sitl("tcp")
    seen: list[tuple[int, ...] | None] = []

    def operator(t: float, tel: Telemetry) -> np.ndarray:
        seen.append(server.core.rc_override)
        return np.array([2.0, 1.0, 0.0])  # full forward, half left, at 2 m/s full stick

    async with MavlinkDriver(parse_uri(_uri(server))) as drone:
        await _until(drone, lambda t: t.position_m is not None)
        run = await fly_sticks(drone, operator, 2.0, 1.0)
        await asyncio.sleep(0.2)
        assert server.core.rc_override == (1500, 1500, 1500, 1500, *(0xFFFF,) * 4)
    assert 15 <= len(run.t_s) <= 21 and set(run.status) == {"AC_Avoid (LOITER)"}
    assert run.u_sent[-1] == pytest.approx([2.0, 1.0, 0.0])
    assert (1250, 1000, 1500, 1500, *(0xFFFF,) * 4) in seen[2:]
