"""Assisted flight on real ArduCopter SITL (issue 12's table): the 30 degree apex at 2 and
7 m/s, a 90 degree corner with a diagonal stick, and adversarial sticks. They run where an
`arducopter` binary is on PATH or named by $ARDUCOPTER (README: "Flying ArduPilot's own
SITL"), about 90 s each, and are skipped elsewhere; `groundstation trial` flies the same
trials from the command line. The same trials on the project's own simulated vehicle run
everywhere (test_trial_cli)."""

from __future__ import annotations

import asyncio
import json
import math
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from avoidance import FilterConfig, SafetyFilter, VelocityModel, World, plane
from groundstation.arducopter import Trial, arducopter, defaults_for, find_arducopter, run_trial
from groundstation.assist import fly_assisted
from groundstation.vehicles import open_vehicle
from groundstation.worlds import load_world
from tests.conftest import REPO

BINARY = find_arducopter()
needs_arducopter = pytest.mark.skipif(
    BINARY is None,
    reason="no ArduCopter SITL binary found (neither $ARDUCOPTER nor `arducopter` on PATH): "
    "build it (README: Flying ArduPilot's own SITL) and name it to run these",
)


async def _fly(trial: Trial, speed: float) -> dict[str, object]:
    assert BINARY is not None
    world = load_world(trial.world)
    r = await run_trial(trial, world, binary=BINARY, defaults=defaults_for(BINARY), speed_m_s=speed)
    # every trial flew its whole duration: one that a failsafe landed after a tick (a cold
    # kernel cache once did that here) reported no breach and proved nothing
    assert r["ended_early"] is None, r
    return r


def _reachable_apex_y(clearance: float) -> float:
    # apex-30: the walls meet at (0, 30) at 30 degrees; the centre can come within
    # clearance / sin(15 deg) of the apex along the bisector
    return 30.0 - clearance / math.sin(math.radians(15.0))


@needs_arducopter
@pytest.mark.asyncio
@pytest.mark.parametrize("speed", [2.0, 7.0])
async def test_full_stick_into_the_30_degree_apex(speed: float) -> None:
    r = await _fly(Trial("apex-30", "forward", 1.25, 1.0, 30.0), speed)
    assert not r["breached"], r
    assert float(r["max_into_clearance_m"]) <= 0.02, r  # type: ignore[arg-type]
    assert float(r["hover_tick_fraction"]) == 0.0, r  # type: ignore[arg-type]
    final = np.array(r["final_position_m"])
    # the room is used: it ends near the reachable apex (at 2 m/s 0.05 m short, 0.49 m before
    # the scaled start ran near rest at every horizon; at 7 m/s 0.2 m, where it stopped 8.5 m
    # short or breached at first, and 0.7-1.2 m short while the halfspaces' failures fell back
    # to hover), on the bisector
    short = 0.2 if speed < 5 else 0.5
    assert final[1] > _reachable_apex_y(1.0) - short and abs(final[0]) < 0.5, r


@needs_arducopter
@pytest.mark.asyncio
async def test_the_unfiltered_stick_flies_through_the_apex() -> None:
    r = await _fly(Trial("apex-30", "forward", 1.25, 1.0, 20.0, filtered=False), 2.0)
    assert r["breached"] and float(r["beyond_wall_m"]) > 1.0, r  # type: ignore[arg-type]


@needs_arducopter
@pytest.mark.asyncio
async def test_arducopters_own_avoidance_keeps_off_the_fence_it_is_given() -> None:
    """`trial --ac-avoid`: the world uploaded as ArduPilot's fence, its margin the clearance,
    the same stick as RC override in LOITER. Unfiltered, this stick flies 1 m beyond the
    wall (above); here ArduPilot holds it off, so the fence, its margin and the sticks
    reached it. The figures beside the filter's are the README's (AC_Avoid)."""
    r = await _fly(Trial("apex-30", "forward", 1.25, 1.0, 25.0, filtered=False, ac_avoid=True), 2.0)
    assert r["avoidance"] == "AC_Avoid" and r["status"] == {"AC_Avoid (LOITER)": r["ticks"]}, r
    assert not r["breached"], r
    final = np.array(r["final_position_m"])
    # it flew up into the wedge (at 2 m/s in 25 s), and stopped near the margin, not at
    # FENCE_MARGIN's default of 2 m: 7.7 m short of the apex (clearance 2 m) would be y 22.3
    assert final[1] > _reachable_apex_y(1.0) - 1.5, r
    assert float(r["max_into_clearance_m"]) > -0.5, r  # type: ignore[arg-type]


@needs_arducopter
@pytest.mark.asyncio
async def test_a_diagonal_stick_at_7_m_s_holds_the_corner() -> None:
    r = await _fly(Trial("square-20", "diagonal", 1.25, 2.0, 30.0), 7.0)
    assert not r["breached"], r
    assert float(r["max_into_clearance_m"]) <= 0.02, r  # type: ignore[arg-type]
    final = np.array(r["final_position_m"])[:2]
    # in the corner (0.16 m from it; 0.9 m while the halfspaces' failures fell back to hover)
    assert np.linalg.norm(final - [8.0, 8.0]) < 0.5, r


@needs_arducopter
@pytest.mark.asyncio
@pytest.mark.parametrize("speed", [2.0, 7.0])
async def test_adversarial_sticks_never_breach(speed: float) -> None:
    r = await _fly(Trial("apex-30", "adversarial", 1.25, 2.0, 60.0, seed=1), speed)
    assert not r["breached"], r
    assert float(r["max_into_clearance_m"]) <= 0.05, r  # type: ignore[arg-type]
    assert float(r["longest_hover_s"]) < 1.0, r  # type: ignore[arg-type]


@needs_arducopter
@pytest.mark.asyncio
async def test_arducopter_sitl_stops_before_a_virtual_wall() -> None:
    """Straight after boot (arming waits for ArduPilot's EKF), at the default 2 m/s."""
    assert BINARY is not None
    # a virtual wall 4 m north of home (ENU +y): only in our world, not ArduPilot's
    world = World.union(plane([0.0, 4.0, 0.0], [0.0, -1.0, 0.0]), name="virtual wall")
    flt = SafetyFilter(VelocityModel(), world, FilterConfig(tau_s=1.5, margin_m=0.2))
    async with arducopter(BINARY, defaults_for(BINARY)) as uri:
        async with open_vehicle(uri) as drone:
            await drone.takeoff(1.2, ready_timeout_s=120.0)  # type: ignore[call-arg]
            run = await fly_assisted(drone, flt, lambda t, tel: np.array([2.0, 0.0, 0.0]), 12.0)
    north = run.position_m[~np.isnan(run.position_m[:, 1]), 1]  # as ArduPilot reported it
    assert len(north) > 200 and north.max() > 1.0  # it flew north, every tick
    assert north.max() < 4.0 - 0.3, f"ArduPilot reported {north.max():.2f} m, wall at 4 m"


@needs_arducopter
@pytest.mark.asyncio
async def test_groundstation_fly_on_real_arducopter(tmp_path: Path) -> None:
    """`groundstation fly` as a user runs it, on ArduPilot's own SITL: full forward stick at
    2 m/s in the 20 m square room for 25 s; it stops at the wall's clearance."""
    assert BINARY is not None
    cfg = tmp_path / "flight.toml"
    cfg.write_text("[fly]\narm_timeout_s = 120\n")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    async with arducopter(BINARY, defaults_for(BINARY)) as uri:
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "groundstation",
            "fly",
            "--vehicle",
            uri,
            "--world",
            "square-20",
            "--input",
            "script://forward",
            "--duration",
            "25",
            "--zenoh",
            "off",
            "--json",
            "--config",
            str(cfg),
            "--log",
            str(tmp_path),
            cwd=REPO,
            env=env,
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.PIPE,
        )
        out, err = await asyncio.wait_for(proc.communicate(), 300)
    assert proc.returncode == 0, err.decode()[-3000:]
    s = json.loads(out.decode().strip().splitlines()[-1])["summary"]
    assert s["min_clearance_m"] > -0.02, s  # ArduPilot's own position, against the walls
    assert s["min_clearance_m"] < 1.0, s  # it flew up to the wall, not stopped far off
    assert s["failsafes"] == [], s
    # after its 25 s ArduPilot landed it (LAND, disarmed on the ground) before the link closed
    assert s["landing"] is not None and s["landing"]["landed"] is True, s["landing"]
