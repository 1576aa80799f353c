"""The AR.Drone driver against the emulator over real UDP sockets on 127.0.0.1."""

from __future__ import annotations

import asyncio
import socket
from collections.abc import AsyncIterator, Callable

import numpy as np
import pytest
import pytest_asyncio

from avoidance import ArDroneModel, ArDroneParams
from drivers.ardrone.codec import CtrlState, State
from drivers.ardrone.driver import ArDroneDriver, parse_uri
from drivers.ardrone.emulator import ArDroneEmulatorCore, EmulatorConfig
from drivers.ardrone.server import ArDroneEmulator
from drivers.errors import DriverError, LinkLost
from drivers.sim import SimVehicle
from drivers.types import FlightState, Telemetry

pytestmark = pytest.mark.asyncio


@pytest_asyncio.fixture
async def emulator() -> AsyncIterator[ArDroneEmulator]:
    plant = ArDroneModel(ArDroneParams(max_tilt_rad=0.52, max_vz_m_s=2.0))
    vehicle = SimVehicle(plant, np.zeros(12), rng=np.random.default_rng(3))
    core = ArDroneEmulatorCore(vehicle, EmulatorConfig(watchdog_s=0.3))
    server = ArDroneEmulator(core, "127.0.0.1", 0, 0)
    await server.start()
    yield server
    await server.close()


def _driver(server: ArDroneEmulator, **kw: float) -> ArDroneDriver:
    uri = (
        f"ardrone://127.0.0.1?at_port={server.at_port}&navdata_port={server.navdata_port}"
        "&local_navdata_port=0"
    )
    return ArDroneDriver(parse_uri(uri), **kw)  # type: ignore[arg-type]


async def _until(
    driver: ArDroneDriver, done: Callable[[Telemetry], bool], timeout_s: float = 5.0
) -> Telemetry:
    async with asyncio.timeout(timeout_s):
        while True:
            t = await driver.next_telemetry(timeout_s)
            if done(t):
                return t


async def test_connect_configure_take_off_fly_and_land(emulator: ArDroneEmulator) -> None:
    core = emulator.core
    async with _driver(emulator) as drone:
        # the handshake set the limits the driver maps its input with
        assert core.settings["general:navdata_demo"] == "TRUE"
        assert float(core.settings["control:euler_angle_max"]) == pytest.approx(0.35)
        assert float(core.settings["control:control_vz_max"]) == pytest.approx(700.0)
        assert core.config_ids == ("00000000", "00000000", "00000000")
        t = drone.telemetry
        assert t is not None and t.flight_state == FlightState.LANDED
        drone.flat_trim()
        await drone.takeoff()
        assert drone.telemetry is not None and drone.telemetry.altitude_m is not None
        assert drone.telemetry.altitude_m >= 0.75
        # full forward stick: nose down, moving along +x (the emulator starts at heading 0)
        drone.send(np.array([0.0, 0.0, 0.35]))
        t = await _until(drone, lambda t: t.velocity_m_s is not None and t.velocity_m_s[0] > 0.8)
        assert core.ctrl == CtrlState.FLYING and core.stats.ftrims == 1
        # then a right bank: velocity turns toward -y
        drone.send(np.array([0.0, 0.35, 0.0]))
        await _until(drone, lambda t: t.velocity_m_s is not None and t.velocity_m_s[1] < -0.3)
        await drone.land()
        assert core.ctrl == CtrlState.LANDED and core.vehicle.on_ground
    assert core.stats.stale_sequence == 0 and not core.stats.at_dropped
    assert drone.stats.navdata_decoded > 10


async def test_watchdog_trip_and_recovery(emulator: ArDroneEmulator) -> None:
    core = emulator.core
    async with _driver(emulator) as drone:
        core.link_outage(emulator.now() + 0.6)  # a Wi-Fi dropout longer than the watchdog

        def bit(t: Telemetry) -> bool:
            nav = drone.session.navdata
            return nav is not None and bool(nav.state & State.COM_WATCHDOG)

        await _until(drone, bit)
        await _until(drone, lambda t: not bit(t))
        assert core.stats.watchdog_trips == 1 and drone.stats.watchdog_trips == 1


async def test_emergency_cuts_the_motors_and_resets(emulator: ArDroneEmulator) -> None:
    core = emulator.core
    async with _driver(emulator) as drone:
        await drone.takeoff()
        await drone.emergency()
        assert drone.telemetry is not None
        assert drone.telemetry.flight_state == FlightState.EMERGENCY
        assert not core.vehicle.motors_on
        with pytest.raises(DriverError, match="emergency"):
            await drone.takeoff()
        await drone.emergency()  # toggles back
        assert drone.telemetry.flight_state != FlightState.EMERGENCY
    assert core.stats.emergencies == 1


async def test_leaving_on_an_error_hovers_then_lands(emulator: ArDroneEmulator) -> None:
    core = emulator.core
    with pytest.raises(RuntimeError, match="operator code failed"):
        async with _driver(emulator) as drone:
            await drone.takeoff()
            drone.send(np.array([0.0, 0.0, 0.35]))
            await _until(drone, lambda t: core.ctrl == CtrlState.FLYING)
            raise RuntimeError("operator code failed")
    assert core.ctrl == CtrlState.LANDED and core.vehicle.on_ground
    modes = [name for _, name in core.transitions]
    assert modes[-4:] == ["FLYING", "HOVERING", "LANDING", "LANDED"]


async def test_a_quiet_caller_gets_hover(emulator: ArDroneEmulator) -> None:
    core = emulator.core
    async with _driver(emulator, command_timeout_s=0.2) as drone:
        await drone.takeoff()
        drone.send(np.array([0.0, 0.0, 0.35]))
        await _until(drone, lambda t: core.ctrl == CtrlState.FLYING)
        await _until(drone, lambda t: core.ctrl == CtrlState.HOVERING)


async def test_bad_commands_never_reach_the_drone(emulator: ArDroneEmulator) -> None:
    async with _driver(emulator) as drone:
        before = emulator.core.stats.pcmd
        with pytest.raises(DriverError, match="not finite"):
            drone.send(np.array([0.0, float("nan"), 0.0]))
        with pytest.raises(DriverError, match="outside"):
            drone.send(np.array([0.0, 0.0, 0.5]))
        with pytest.raises(DriverError, match="values"):
            drone.send(np.array([0.0, 0.0]))
        assert emulator.core._pcmd is None and emulator.core.stats.pcmd >= before


async def test_garbage_navdata_is_counted_and_dropped(emulator: ArDroneEmulator) -> None:
    async with _driver(emulator) as drone:
        assert drone._nav is not None
        port = drone._nav.get_extra_info("sockname")[1]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for junk in (b"\x00" * 30, b"\x88\x77\x66\x55" + b"\xff" * 40, b"x"):
                s.sendto(junk, ("127.0.0.1", port))
        await _until(drone, lambda t: sum(drone.stats.navdata_dropped.values()) >= 3)
        assert drone.session.link_up


async def test_no_drone_is_a_clear_error() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # a port where nobody answers
        drone = ArDroneDriver(
            parse_uri(
                f"ardrone://127.0.0.1?at_port={port}&navdata_port={port}&local_navdata_port=0"
            ),
            open_timeout_s=0.3,
        )
        with pytest.raises(LinkLost, match=r"ardrone://127\.0\.0\.1: no navdata within 0\.3 s"):
            await drone.open()


async def test_navdata_restarts_after_the_drone_goes_quiet(emulator: ArDroneEmulator) -> None:
    async with _driver(emulator) as drone:
        emulator.core.navdata_active = False  # the drone forgot its client (e.g. rebooted)
        await drone.next_telemetry(3.0)  # after 1 s of silence: woken again by 01 00 00 00
        assert drone.stats.link_losses == 1
        assert drone.session.link_up and emulator.core.navdata_active


async def test_full_navdata_when_demo_is_off(emulator: ArDroneEmulator) -> None:
    uri = (
        f"ardrone://127.0.0.1?at_port={emulator.at_port}&navdata_port={emulator.navdata_port}"
        "&local_navdata_port=0&demo=false"
    )
    async with ArDroneDriver(parse_uri(uri)) as drone:
        assert emulator.core.settings["general:navdata_demo"] == "FALSE"
        await drone.next_telemetry(1.0)
        nav = drone.session.navdata
        assert nav is not None and not nav.state & State.NAVDATA_DEMO
        assert [o.tag for o in nav.options] == [0, 1]  # demo and time
        assert drone.telemetry is not None
        assert drone.telemetry.flight_state == FlightState.LANDED
