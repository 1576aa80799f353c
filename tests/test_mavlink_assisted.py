"""End to end over MAVLink: the operator holds the stick at a wall, the filter stops the vehicle
before it, judged from the vehicle's own reported position. Against the built-in SITL; the
same against ArduPilot's own SITL is tests/test_arducopter.py."""

from __future__ import annotations

import numpy as np
import pytest

from avoidance import FilterConfig, SafetyFilter, VelocityModel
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


@pytest.mark.asyncio
async def test_a_frozen_position_on_a_live_link_hovers_within_the_bound() -> None:
    """Only the position stream stops (heartbeat and attitude go on, so the link is alive and
    telemetry keeps arriving): the loop must hover within its staleness bound, not fly on."""
    from pymavlink.dialects.v20 import common as mav

    core, world = make_sitl("lab", "velocity", (-2.0, 0.0))
    server = SitlServer(core, "udpin:127.0.0.1:0")
    await server.start()
    cut_s = 1.5
    stale_s = 0.3
    try:
        flt = SafetyFilter(VelocityModel(), world, FilterConfig(tau_s=1.25))

        def operator(t: float, tel: object) -> np.ndarray:
            if t >= cut_s:
                core.muted |= {mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mav.MAVLINK_MSG_ID_ODOMETRY}
            return np.array([0.5, 0.0, 0.0])

        async with MavlinkDriver(parse_uri(f"mavlink:udpout:127.0.0.1:{server.port}")) as drone:
            await drone.takeoff(1.2)
            run = await fly_assisted(drone, flt, operator, 3.0, stale_s=stale_s)
            link_t = drone.telemetry.t_s if drone.telemetry else None
            pos_t = drone.telemetry.position_t_s if drone.telemetry else None
    finally:
        await server.close()
    assert link_t is not None and pos_t is not None
    assert link_t - pos_t > 1.0  # the link stayed alive while the position froze
    before = [s for t, s in zip(run.t_s, run.status, strict=True) if t < cut_s]
    after = [s for t, s in zip(run.t_s, run.status, strict=True) if t > cut_s + stale_s + 0.1]
    assert before and all(not s.startswith("hover") for s in before), before
    assert after and all(s.startswith("hover: stale position") for s in after), after


@pytest.mark.asyncio
async def test_after_a_stall_the_loop_resumes_its_schedule_without_a_burst() -> None:
    import time as _time

    core, _world = make_sitl("lab", "velocity", (-2.0, 0.0))
    server = SitlServer(core, "udpin:127.0.0.1:0")
    await server.start()
    stalled = False
    try:

        def operator(t: float, tel: object) -> np.ndarray:
            nonlocal stalled
            if t >= 0.5 and not stalled:
                stalled = True
                _time.sleep(0.4)  # the loop is blocked for 8 periods of 50 ms
            return np.zeros(3)

        async with MavlinkDriver(parse_uri(f"mavlink:udpout:127.0.0.1:{server.port}")) as drone:
            await drone.takeoff(1.2)
            run = await fly_assisted(drone, None, operator, 1.5, rate_hz=20.0)
    finally:
        await server.close()
    gaps = np.diff(run.t_s)
    # without resynchronising, the 8 missed ticks fire back to back (gaps of ~0 s)
    assert int(np.sum(gaps < 0.02)) == 0, np.round(gaps, 3).tolist()
    assert run.skipped_ticks >= 6
