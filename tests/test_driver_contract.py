"""One contract, every vehicle driver: the AR.Drone driver against its emulator, the MAVLink
driver against the SITL vehicle, and the simulated vehicle, over real sockets where they have
them."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable

import numpy as np
import pytest
import pytest_asyncio

from drivers.ardrone.driver import ArDroneDriver
from drivers.ardrone.driver import parse_uri as ardrone_uri
from drivers.ardrone.server import ArDroneEmulator
from drivers.base import VehicleDriver
from drivers.errors import DriverError
from drivers.mavlink.driver import MavlinkDriver
from drivers.mavlink.driver import parse_uri as mavlink_uri
from drivers.mavlink.sitl import SitlServer
from drivers.mavlink.vehicle import SitlConfig
from drivers.types import FlightState, Telemetry
from groundstation.emulate import make_ardrone, make_sitl
from groundstation.vehicles import open_vehicle

KINDS = ["ardrone", "mavlink", "sim-ardrone", "sim-velocity"]


@pytest_asyncio.fixture(params=KINDS)
async def driver(request: pytest.FixtureRequest) -> AsyncIterator[VehicleDriver]:
    kind = request.param
    stop: Callable[[], object] | None = None
    d: VehicleDriver
    if kind == "ardrone":
        server = ArDroneEmulator(make_ardrone("lab").core, "127.0.0.1", 0, 0)
        await server.start()
        d = ArDroneDriver(
            ardrone_uri(
                f"ardrone://127.0.0.1?at_port={server.at_port}&navdata_port={server.navdata_port}"
                "&local_navdata_port=0"
            )
        )
        stop = server.close
    elif kind == "mavlink":
        core, _ = make_sitl("lab", "velocity", config=SitlConfig(ready_s=0.2))
        sitl = SitlServer(core, "udpin:127.0.0.1:0")
        await sitl.start()
        d = MavlinkDriver(mavlink_uri(f"mavlink:udpout:127.0.0.1:{sitl.port}"))
        stop = sitl.close
    else:
        d = open_vehicle(f"sim://lab?model={kind.split('-')[1]}")
    await d.open()
    try:
        yield d
    finally:
        await d.close()
        await d.close()  # closing twice is harmless
        if stop is not None:
            await stop()  # type: ignore[misc]


async def _until(
    d: VehicleDriver,
    done: Callable[[Telemetry], bool],
    timeout_s: float,
    u: np.ndarray | None = None,
) -> Telemetry:
    async with asyncio.timeout(timeout_s):
        while True:
            if u is not None:
                d.send(u)
            t = await d.next_telemetry(2.0)
            if done(t):
                return t


def _forward(d: VehicleDriver) -> np.ndarray:
    if d.input_names[0] == "vx_cmd_m_s":
        return np.array([0.8 * d.u_max[0], 0.0, 0.0])
    return np.array([0.0, 0.0, 0.6 * d.u_max[2]])  # pitch nose down


@pytest.mark.asyncio
async def test_the_driver_contract(driver: VehicleDriver) -> None:
    d = driver
    assert len(d.input_names) == d.u_min.size == d.u_max.size
    assert np.all(d.u_min < d.u_max)
    t = d.telemetry
    assert t is not None and t.flight_state == FlightState.LANDED
    assert t.attitude_xyzw is not None and t.yaw_rad is not None
    # NaN, out-of-range and misshapen inputs never reach a vehicle
    for bad in (np.full(3, np.nan), d.u_max * 2.0, np.zeros(2)):
        with pytest.raises(DriverError):
            d.send(bad)
    await d.takeoff()
    t = d.telemetry
    assert t is not None and t.flight_state.airborne
    assert t.altitude_m is not None and t.altitude_m > 0.7
    # forward in the heading frame moves the vehicle along +x (every start faces east)
    await _until(
        d, lambda t: t.velocity_m_s is not None and t.velocity_m_s[0] > 0.5, 8.0, _forward(d)
    )
    d.hover()
    await _until(
        d, lambda t: t.velocity_m_s is not None and np.linalg.norm(t.velocity_m_s[:2]) < 0.2, 8.0
    )
    await d.land()
    t = d.telemetry
    assert t is not None and t.flight_state == FlightState.LANDED
