"""End to end over MAVLink: the operator holds the stick at a wall, the filter stops the vehicle
before it, judged from the vehicle's own reported position. Against the built-in SITL always;
against ArduPilot's SITL when an `arducopter` binary is on PATH or named by $ARDUCOPTER."""

from __future__ import annotations

import asyncio
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from avoidance import FilterConfig, SafetyFilter, VelocityModel, World, plane
from drivers.mavlink.driver import MavlinkDriver, parse_uri
from drivers.mavlink.sitl import SitlServer
from groundstation.assist import AssistedFlight, fly_assisted
from groundstation.emulate import make_sitl

FORWARD = np.array([2.0, 0.0, 0.0])  # full stick forward (heading frame, m/s)


async def _push(driver: MavlinkDriver, flt: SafetyFilter | None, seconds: float) -> AssistedFlight:
    await driver.takeoff(1.2)
    return await fly_assisted(driver, flt, lambda t, tel: FORWARD, seconds)


@pytest.mark.asyncio
@pytest.mark.parametrize("filtered", [True, False])
async def test_the_filter_stops_the_sitl_vehicle_before_the_wall(filtered: bool) -> None:
    core, world = make_sitl("lab", "velocity", (0.0, 0.0))
    server = SitlServer(core, "udpin:127.0.0.1:0")
    await server.start()
    try:
        flt = SafetyFilter(VelocityModel(), world, FilterConfig(tau_s=1.25))
        async with MavlinkDriver(parse_uri(f"mavlink:udpout:127.0.0.1:{server.port}")) as drone:
            run = await _push(drone, flt if filtered else None, 5.0)
    finally:
        await server.close()
    x_max = float(np.nanmax(run.position_m[:, 0]))  # as the vehicle reported it
    wall = 3.0 - 0.3  # the lab's +x wall, less the vehicle's radius
    if filtered:
        assert x_max < wall, f"reached x = {x_max:.3f} m"
        assert "constrained" in run.status
        assert np.linalg.norm(core.vehicle.state[3:5]) < 0.2  # stopped at the wall, leaning on it
        assert core.min_air_clearance_m > 0.0
    else:  # the same stick without the filter goes through (so the test above can fail)
        assert x_max > wall


def _arducopter() -> str | None:
    return os.environ.get("ARDUCOPTER") or shutil.which("arducopter")


@pytest.mark.asyncio
@pytest.mark.skipif(
    _arducopter() is None,
    reason="ArduPilot SITL not installed: put `arducopter` on PATH or set ARDUCOPTER to run it",
)
async def test_arducopter_sitl_stops_before_a_virtual_wall(tmp_path: Path) -> None:
    binary = _arducopter()
    assert binary is not None
    home = "-35.363261,149.165230,584,0"  # heading 0: facing north
    args = ["--model", "+", "--speedup", "1", "-I0", "--home", home]
    if os.environ.get("ARDUCOPTER_DEFAULTS"):
        args += ["--defaults", os.environ["ARDUCOPTER_DEFAULTS"]]
    proc = await asyncio.create_subprocess_exec(
        binary, *args, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        async with asyncio.timeout(300):
            while True:  # the TCP port opens once ArduPilot has booted
                try:
                    _, w = await asyncio.open_connection("127.0.0.1", 5760)
                except OSError:
                    await asyncio.sleep(1.0)
                    continue
                w.close()
                break
            # a virtual wall 4 m north of home (ENU +y): only in our world, not ArduPilot's
            world = World.union(plane([0.0, 4.0, 0.0], [0.0, -1.0, 0.0]), name="virtual wall")
            flt = SafetyFilter(VelocityModel(), world, FilterConfig(tau_s=1.5, margin_m=0.2))
            uri = "mavlink:tcp:127.0.0.1:5760"
            async with MavlinkDriver(parse_uri(uri), open_timeout_s=30.0) as drone:
                await drone.set_param("ARMING_CHECK", 0)  # SITL without RC calibration
                while True:  # the EKF needs GPS before GUIDED can arm
                    try:
                        await drone.set_mode("GUIDED")
                        await drone.arm()
                        break
                    except Exception:
                        await asyncio.sleep(2.0)
                run = await _push(drone, flt, 12.0)
        north = run.position_m[~np.isnan(run.position_m[:, 1]), 1]  # as ArduPilot reported it
        assert len(north) > 100 and north.max() > 1.0  # it did fly north
        assert north.max() < 4.0 - 0.3, f"ArduPilot reported {north.max():.2f} m, wall at 4 m"
    finally:
        if proc.returncode is None:
            proc.terminate()
            try:
                await asyncio.wait_for(proc.wait(), 10)
            except TimeoutError:
                proc.kill()
