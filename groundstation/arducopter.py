"""Assisted-flight trials over MAVLink, against real ArduCopter SITL or any vehicle URI.

ArduPilot is not part of this project. Build its SITL once per machine (the README's "Flying
ArduPilot's own SITL") and name the binary with $ARDUCOPTER (or put `arducopter` on PATH);
its parameter defaults come from $ARDUCOPTER_DEFAULTS, or from the ArduPilot tree the binary
was built in (Tools/autotest/default_params/copter.parm: without them FRAME_CLASS is 0 and
every arm is refused).

A trial takes off in GUIDED, then flies a scripted operator through the filter for a while:
`forward` (full stick straight ahead), `diagonal` (full stick forward and right), or
`adversarial` (a seeded sequence of full-stick directions held 1-3 s each, half of them at the
nearest wall). The world is virtual: ArduPilot knows nothing of it, so a vehicle the filter
lets through flies on through the wall, and the report says how far. The report: the deepest
the vehicle went into the clearance (radius + margin) and beyond the wall, the top speed, the
share of ticks that hovered and the longest hover, what the policy sent, and the decision's
time per tick. A flight that a failsafe landed before its duration (a position or velocity
stale for longer than the policy's bound) did not fly the trial: the report's `ended_early`
says why and when, and the command line fails on it as on a breach.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import re
import shutil
import subprocess
import tempfile
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import numpy as np

from avoidance import FilterConfig, SafetyFilter, World
from avoidance.geometry import min_distance_brute
from drivers.mavlink.codec import enu_to_latlon_e7
from drivers.mavlink.driver import MavlinkDriver
from drivers.types import Telemetry, rotate_z
from estimation.identify import VelocityFit, fit_velocity_response
from groundstation.assist import AssistedFlight, fly_assisted, next_tick
from groundstation.vehicles import filter_model, open_vehicle
from groundstation.warmup import warm_up
from groundstation.worlds import FENCE_OUTLINES, in_free_space

FloatArray = np.ndarray
_T = TypeVar("_T")
# ArduPilot's autotest home (Canberra model flying club); heading 0: the nose points north
HOME = "-35.363261,149.165230,584,0"
# the command delay the filter's model is told when it flies ArduCopter SITL (the profile's
# `delay`, unless --delay names one): ArduCopter follows a GUIDED velocity setpoint late (its
# jerk-limited shaping; the 2 m/s fit's delay, README "The command delay in the model").
# Without it, at tau 0.5 s and 7 m/s two of five flights went 9.5 and 22.2 cm into the
# apex's clearance (the vehicle let have full stick while it backed away, then accelerating
# on for 0.6 s after the stop was sent); with it none of five entered it (2026-12-24)
ARDUCOPTER_DELAY_S = 0.3
OPERATORS = ("forward", "diagonal", "adversarial")


def defaults_for(binary: Path) -> Path | None:
    """$ARDUCOPTER_DEFAULTS, else copter.parm of the ArduPilot tree the binary sits in."""
    if os.environ.get("ARDUCOPTER_DEFAULTS"):
        return Path(os.environ["ARDUCOPTER_DEFAULTS"])
    for up in binary.resolve().parents:
        parm = up / "Tools" / "autotest" / "default_params" / "copter.parm"
        if parm.is_file():
            return parm
    return None


def find_arducopter() -> Path | None:
    """The ArduCopter SITL binary: $ARDUCOPTER, or `arducopter` on PATH; None if neither."""
    named = os.environ.get("ARDUCOPTER") or shutil.which("arducopter")
    return Path(named) if named else None


@contextlib.asynccontextmanager
async def arducopter(
    binary: Path,
    defaults: Path | None = None,
    *,
    instance: int = 0,
    home: str = HOME,
    boot_timeout_s: float = 60.0,
) -> AsyncIterator[str]:
    """Run `arducopter --model +` (instance I serves MAVLink on TCP 5760 + 10 I) in a fresh
    directory, and yield its URI once the port answers; stop it on the way out."""
    port = 5760 + 10 * instance
    args = ["--model", "+", "--speedup", "1", f"-I{instance}", "--home", home]
    if defaults is not None:
        args += ["--defaults", str(defaults)]
    with tempfile.TemporaryDirectory(prefix="arducopter-") as cwd:
        proc = await asyncio.create_subprocess_exec(
            str(binary), *args, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
        )
        try:
            async with asyncio.timeout(boot_timeout_s):
                while True:  # the TCP port opens once ArduPilot has booted
                    if proc.returncode is not None:
                        err = b"" if proc.stderr is None else await proc.stderr.read()
                        raise RuntimeError(
                            f"{binary} exited with {proc.returncode}: {err.decode()[-500:]}"
                        )
                    try:
                        _, w = await asyncio.open_connection("127.0.0.1", port)
                    except OSError:
                        await asyncio.sleep(0.5)
                        continue
                    w.close()
                    break
            yield f"mavlink:tcp:127.0.0.1:{port}"
        finally:
            if proc.returncode is None:
                proc.terminate()
                try:
                    await asyncio.wait_for(proc.wait(), 10)
                except TimeoutError:
                    proc.kill()
                    await proc.wait()


@dataclass(frozen=True)
class Trial:
    """What to fly: the world (virtual for a real autopilot), the operator, the filter's
    horizon and clearance (radius + margin, m), how long, and at what altitude."""

    world: str = "apex-30"
    operator: str = "forward"
    tau_s: float = 1.25
    clearance_m: float = 1.0
    duration_s: float = 30.0
    altitude_m: float = 3.0
    seed: int = 0
    filtered: bool = True
    # fly ArduPilot's own avoidance instead of the filter (LOITER, the world as its fence)
    ac_avoid: bool = False

    def __post_init__(self) -> None:
        if self.operator not in OPERATORS:
            raise ValueError(
                f"operator must be one of {', '.join(OPERATORS)}, got {self.operator!r}"
            )
        if self.ac_avoid and self.filtered:
            raise ValueError("a trial flies either the filter or ArduPilot's AC_Avoid, not both")

    @property
    def avoidance(self) -> str:
        return "AC_Avoid" if self.ac_avoid else "filter" if self.filtered else "none"


def make_operator(
    name: str, world: World, speed_m_s: float, seed: int = 0
) -> Callable[[float, Telemetry], FloatArray]:
    """A scripted operator: (seconds since start, telemetry) -> velocity stick in the heading
    frame (forward, left, up) m/s, at full stick speed_m_s."""
    if name == "forward":
        return lambda t, tel: np.array([speed_m_s, 0.0, 0.0])
    if name == "diagonal":
        s = speed_m_s / math.sqrt(2.0)
        return lambda t, tel: np.array([s, -s, 0.0])  # forward and right
    rng = np.random.default_rng(seed)
    until = -1.0
    stick = np.zeros(3)  # world ENU, m/s

    def adversarial(t: float, tel: Telemetry) -> FloatArray:
        nonlocal until, stick
        if t >= until:
            until = t + float(rng.uniform(1.0, 3.0))
            direction = None
            if rng.uniform() < 0.5 and tel.position_m is not None:
                _, _, q = world.near(tel.position_m, 20.0, 1)
                if len(q):
                    d = q[0] - tel.position_m
                    d[2] = 0.0
                    if np.linalg.norm(d) > 1e-6:
                        direction = d / np.linalg.norm(d)
            if direction is None:
                a = float(rng.uniform(0.0, 2 * math.pi))
                direction = np.array([math.cos(a), math.sin(a), 0.0])
            stick = speed_m_s * direction
        yaw = tel.yaw_rad or 0.0
        return rotate_z(stick, -yaw)  # world ENU -> heading frame

    return adversarial


_AGE = re.compile(r" \d+(?:\.\d+)? s\b")  # the age in a policy's reason


def summarize(
    run: AssistedFlight, world: World, trial: Trial, radius_m: float
) -> dict[str, object]:
    """The trial's report (see the module docstring); distances from the reported positions."""
    ok = ~np.isnan(run.position_m).any(axis=1)
    pos = run.position_m[ok]
    dist = np.array([min_distance_brute(p, world.triangles) for p in pos])
    outside = np.array([not in_free_space(world, p) for p in pos], dtype=bool)
    signed = np.where(outside, -dist, dist)  # negative beyond the wall
    depth = trial.clearance_m - signed
    hover = np.array([s.startswith("hover") for s in run.status])
    longest = 0.0
    start = None
    for t, h in zip(run.t_s, hover, strict=True):
        if h and start is None:
            start = t
        if not h:
            start = None
        if start is not None:
            longest = max(longest, float(t - start))
    speeds = (
        np.linalg.norm(run.velocity_m_s[:, :2], axis=1)
        if run.velocity_m_s is not None and len(run.velocity_m_s)
        else np.zeros(0)
    )
    counts: dict[str, int] = {}
    for s in run.status:
        kind = _AGE.sub("", s)  # "hover: stale position 0.55 s" counts as "hover: stale position"
        counts[kind] = counts.get(kind, 0) + 1
    decide = run.decide_ms if run.decide_ms is not None else np.zeros(0)
    return {
        "world": trial.world,
        "operator": trial.operator,
        "tau_s": trial.tau_s,
        "clearance_m": trial.clearance_m,
        "filtered": trial.filtered,
        "avoidance": trial.avoidance,
        "ticks": len(run.t_s),
        "flown_s": float(run.t_s[-1]) if len(run.t_s) else 0.0,
        "duration_s": trial.duration_s,
        # the failsafe's reason when it landed the vehicle before duration_s: not a trial flown
        "ended_early": run.ended_early,
        "breached": bool((signed < radius_m).any()),
        "max_into_clearance_m": float(np.max(depth, initial=-math.inf)),
        "beyond_wall_m": float(np.max(-signed, initial=0.0)) if outside.any() else 0.0,
        "min_distance_m": float(np.min(signed, initial=math.inf)),
        "top_speed_m_s": float(np.nanmax(speeds, initial=0.0)),
        "final_position_m": [round(float(v), 3) for v in pos[-1]] if len(pos) else None,
        "hover_tick_fraction": float(hover.mean()) if len(hover) else 0.0,
        "longest_hover_s": longest,
        "status": counts,
        "decide_ms_p50": float(np.median(decide)) if len(decide) else None,
        "decide_ms_p99": float(np.percentile(decide, 99)) if len(decide) else None,
        "decide_ms_max": float(decide.max()) if len(decide) else None,
        "warmup_s": None if run.warmup is None else run.warmup.seconds,
    }


def ac_avoid_parameters(clearance_m: float, speed_m_s: float) -> dict[str, float]:
    """ArduCopter's own avoidance set up to keep what the filter keeps: the polygon fence
    only (FENCE_TYPE bit 2), a breach reported and nothing else done (FENCE_ACTION 0: no RTL,
    so the report sees where the vehicle goes), AC_Avoid on the fence (AVOID_ENABLE bit 0)
    sliding along it (AVOID_BEHAVE 0), the distance kept from it the clearance
    (FENCE_MARGIN: AC_Avoid keeps a fence's own margin; AVOID_MARGIN is for proximity
    sensors), and LOITER's full stick at the profile's speed (LOIT_SPEED, cm/s).
    FENCE_ENABLE last, once all are set."""
    return {
        "FENCE_TYPE": 4.0,
        "FENCE_ACTION": 0.0,
        "AVOID_ENABLE": 1.0,
        "AVOID_BEHAVE": 0.0,
        "FENCE_MARGIN": float(clearance_m),
        "LOIT_SPEED": round(100.0 * speed_m_s),
        "FENCE_ENABLE": 1.0,
    }


def home_origin(home: str = HOME) -> tuple[float, float]:
    """(latitude, longitude) degrees of a SITL --home string: the EKF origin it boots at."""
    lat, lon = home.split(",")[:2]
    return float(lat), float(lon)


async def fly_sticks(
    driver: MavlinkDriver,
    operator: Callable[[float, Telemetry], FloatArray],
    speed_m_s: float,
    duration_s: float,
    *,
    rate_hz: float = 20.0,
) -> AssistedFlight:
    """Fly the operator on the autopilot's own pilot mode: its stick (heading frame, m/s, full
    at speed_m_s) goes out as the radio's pitch and roll (throttle and yaw centred) each tick,
    filtered by nothing here: what the autopilot makes of it is the trial. u_sent is the stick
    sent, in m/s of full stick; a tick without a position centres the sticks."""
    loop = asyncio.get_running_loop()
    start = tick = loop.time()
    period = 1.0 / rate_hz
    rows: list[tuple[float, FloatArray, FloatArray, FloatArray, FloatArray, float, str]] = []
    skipped = 0
    nan3 = np.full(3, np.nan)
    while (now := loop.time()) - start < duration_s:
        t = driver.telemetry
        if t is None or t.position_m is None or t.velocity_m_s is None:
            driver.sticks(0.0, 0.0, 0.0, 0.0)
            u_op, u_out, why = nan3, np.zeros(3), "sticks centred: no position"
        else:
            u_op = np.asarray(operator(now - start, t), dtype=float)
            forward, left = (float(np.clip(v / speed_m_s, -1.0, 1.0)) for v in u_op[:2])
            driver.sticks(-left, forward, 0.0, 0.0)  # roll right is positive
            u_out, why = np.array([forward, left, 0.0]) * speed_m_s, "AC_Avoid (LOITER)"
        pos = nan3 if t is None or t.position_m is None else t.position_m
        vel = nan3 if t is None or t.velocity_m_s is None else t.velocity_m_s
        yaw = 0.0 if t is None or t.yaw_rad is None else t.yaw_rad
        rows.append((now - start, pos, vel, u_op, u_out, yaw, why))
        tick, missed = await next_tick(tick, period)
        skipped += missed
    driver.sticks(0.0, 0.0, 0.0, 0.0)
    return AssistedFlight(
        t_s=np.array([r[0] for r in rows]),
        position_m=np.array([r[1] for r in rows]).reshape(-1, 3),
        u_operator=np.array([r[3] for r in rows]).reshape(-1, 3),
        u_sent=np.array([r[4] for r in rows]).reshape(-1, 3),
        status=tuple(r[6] for r in rows),
        skipped_ticks=skipped,
        velocity_m_s=np.array([r[2] for r in rows]).reshape(-1, 3),
        yaw_rad=np.array([r[5] for r in rows]),
    )


async def _ac_avoid_on(
    driver: MavlinkDriver,
    outline: list[tuple[float, float]],
    origin_deg: tuple[float, float],
    trial: Trial,
    speed_m_s: float,
) -> None:
    """The world's outline uploaded as the vehicle's fence, AC_Avoid set up, sticks centred,
    and LOITER: ArduPilot's own avoidance flying from here on."""
    await driver.upload_fence([enu_to_latlon_e7(x, y, origin_deg) for x, y in outline])
    for name, value in ac_avoid_parameters(trial.clearance_m, speed_m_s).items():
        await driver.set_param(name, value)
    driver.sticks(0.0, 0.0, 0.0, 0.0)
    await driver.set_mode("LOITER")


async def fly_trial(
    uri: str,
    world: World,
    trial: Trial,
    *,
    ready_timeout_s: float = 120.0,
    progress: Callable[[str], None] | None = None,
    origin_deg: tuple[float, float] | None = None,
) -> tuple[dict[str, object], AssistedFlight]:
    """Take off at the URI's vehicle and fly the trial (see the module docstring). The
    vehicle's profile (full-stick speed, acceleration, ...) is the URI's. progress, if
    given, is told each stage as a line of text (warmed up, airborne, landed). A trial of
    AC_Avoid (trial.ac_avoid) needs a MAVLink ArduCopter, a world that is one inclusion fence
    (groundstation.worlds.FENCE_OUTLINES) and the vehicle's EKF origin (origin_deg: latitude,
    longitude) to put that fence on the map."""
    say = progress or (lambda line: None)
    model = filter_model(uri)
    radius = FilterConfig().radius_m
    config = FilterConfig(tau_s=trial.tau_s, margin_m=max(0.0, trial.clearance_m - radius))
    flt = SafetyFilter(model, world, config) if trial.filtered else None
    make_outline = FENCE_OUTLINES.get(trial.world)
    outline = None if make_outline is None else make_outline()
    if trial.ac_avoid:
        if not uri.startswith("mavlink:"):
            raise ValueError(
                f"AC_Avoid is ArduPilot's: a trial of it needs a MAVLink vehicle, not {uri}"
            )
        if outline is None:
            raise ValueError(
                f"AC_Avoid keeps off a fence: world {trial.world!r} is not one (the fences: "
                f"{', '.join(FENCE_OUTLINES)})"
            )
        if origin_deg is None:
            raise ValueError(
                "AC_Avoid's fence needs the vehicle's EKF origin (latitude, longitude)"
            )
    driver = open_vehicle(uri)
    speed = float(driver.u_max[0])
    operator = make_operator(trial.operator, world, speed, trial.seed)
    # the kernels before the link opens: compiling them on a cold cache (27 s) after take-off
    # left the link unread and the first tick's position that stale, and the failsafe landed
    warm = None if flt is None else warm_up(flt)
    if warm is not None:
        cold = " (compiled: the cache was cold)" if warm.cold else ""
        say(f"kernels loaded in {warm.seconds:.1f} s{cold}")
    async with driver:
        if isinstance(driver, MavlinkDriver):
            driver.maneuver_timeout_s = 60.0
            await driver.takeoff(trial.altitude_m, ready_timeout_s=ready_timeout_s)
        else:  # the simulated vehicle takes off to its URI's takeoff_m
            await driver.takeoff()
        if trial.ac_avoid:
            assert isinstance(driver, MavlinkDriver) and outline is not None and origin_deg
            await _ac_avoid_on(driver, outline, origin_deg, trial, speed)
            say(
                f"AC_Avoid on: a fence of {len(outline)} vertices, margin "
                f"{trial.clearance_m:g} m, LOITER at {speed:g} m/s full stick"
            )
        say(f"airborne: flying {trial.operator} for {trial.duration_s:g} s")
        if trial.ac_avoid:
            assert isinstance(driver, MavlinkDriver)
            run = await fly_sticks(driver, operator, speed, trial.duration_s)
        else:
            run = await fly_assisted(driver, flt, operator, trial.duration_s, warmup=warm)
        say(
            f"ended early after {run.t_s[-1]:.1f} s: {run.ended_early}"
            if run.ended_early is not None and len(run.t_s)
            else "flown; landing"
        )
    return summarize(run, world, trial, config.radius_m), run


# the identification flight: (seconds, stick as a share of full: forward, left) in the
# heading frame; full steps saturate the acceleration, the half ones show the time constant
STEPS = (
    (1.0, (0.0, 0.0)),
    (4.0, (1.0, 0.0)),
    (3.0, (0.0, 0.0)),
    (3.0, (-0.5, 0.0)),
    (3.0, (0.0, 1.0)),
    (3.0, (0.0, 0.0)),
    (2.0, (0.0, -0.3)),
    (2.0, (0.0, 0.0)),
)


def step_operator(speed_m_s: float) -> Callable[[float, Telemetry], FloatArray]:
    ends = np.cumsum([d for d, _ in STEPS])

    def operator(t: float, tel: Telemetry) -> FloatArray:
        i = min(int(np.searchsorted(ends, t, side="right")), len(STEPS) - 1)
        f, left = STEPS[i][1]
        return np.array([f * speed_m_s, left * speed_m_s, 0.0])

    return operator


async def identify_vehicle(uri: str) -> tuple[VelocityFit, AssistedFlight]:
    """Take off and fly the step sequence (STEPS, unfiltered: fly it in open space), then fit
    the velocity model to what the vehicle did (estimation.identify)."""
    driver = open_vehicle(uri)
    speed = float(driver.u_max[0])
    async with driver:
        if isinstance(driver, MavlinkDriver):
            driver.maneuver_timeout_s = 60.0
            await driver.takeoff(3.0, ready_timeout_s=120.0)
        else:
            await driver.takeoff()
        total = float(sum(d for d, _ in STEPS))
        run = await fly_assisted(driver, None, step_operator(speed), total)
    if run.ended_early is not None:
        flown = float(run.t_s[-1]) if len(run.t_s) else 0.0
        raise RuntimeError(
            f"the identification flight was cut after {flown:.1f} of {total:g} s by the "
            f"failsafe ({run.ended_early}); nothing to fit"
        )
    assert run.yaw_rad is not None and run.velocity_m_s is not None
    u_world = np.array([rotate_z(u, y) for u, y in zip(run.u_sent, run.yaw_rad, strict=True)])
    return fit_velocity_response(run.t_s, u_world, run.velocity_m_s), run


def with_profile(
    uri: str,
    speed_m_s: float | None,
    time_constant_s: float | None = None,
    delay_s: float | None = None,
) -> str:
    """The URI with the profile's full-stick speed, time constant and command delay set
    (`speed`, `time_constant`, `delay`), each unless the URI sets it already."""
    for key, value in (
        ("speed", speed_m_s),
        ("time_constant", time_constant_s),
        ("delay", delay_s),
    ):
        query = uri.partition("?")[2]
        if value is None or any(p.partition("=")[0] == key for p in query.split("&")):
            continue
        uri = f"{uri}{'&' if '?' in uri else '?'}{key}={value:g}"
    return uri


async def on_vehicle(
    job: Callable[[str], Awaitable[_T]],
    *,
    uri: str | None = None,
    binary: Path | None = None,
    defaults: Path | None = None,
    speed_m_s: float | None = None,
    time_constant_s: float | None = None,
    delay_s: float | None = None,
) -> tuple[str, _T]:
    """Run job(uri) on the vehicle at uri, or on ArduCopter SITL started from binary; the
    URI flown (with the profile's speed, time constant and command delay, with_profile) and
    the job's result. On ArduCopter SITL the command delay is ARDUCOPTER_DELAY_S unless
    delay_s names one (0: none)."""
    if uri is not None:
        flown = with_profile(uri, speed_m_s, time_constant_s, delay_s)
        return flown, await job(flown)
    if binary is None:
        raise ValueError("name a vehicle URI or an arducopter binary")
    delay = ARDUCOPTER_DELAY_S if delay_s is None else delay_s
    async with arducopter(binary, defaults) as sitl:
        flown = with_profile(sitl, speed_m_s, time_constant_s, delay)
        return f"arducopter SITL, {flown}", await job(flown)


async def run_trial(
    trial: Trial,
    world: World,
    *,
    uri: str | None = None,
    binary: Path | None = None,
    defaults: Path | None = None,
    speed_m_s: float | None = None,
    time_constant_s: float | None = None,
    delay_s: float | None = None,
    progress: Callable[[str], None] | None = None,
    origin_deg: tuple[float, float] | None = None,
) -> dict[str, object]:
    """Fly the trial at uri, or start ArduCopter SITL from binary (with its defaults) and fly
    it there; the report (see summarize), with the URI flown. progress: see fly_trial.
    origin_deg: the vehicle's EKF origin for an AC_Avoid trial's fence (default with a
    binary: the home it is started at)."""
    if origin_deg is None and uri is None:
        origin_deg = home_origin()

    async def job(flown: str) -> dict[str, object]:
        return (await fly_trial(flown, world, trial, progress=progress, origin_deg=origin_deg))[0]

    where, report = await on_vehicle(
        job,
        uri=uri,
        binary=binary,
        defaults=defaults,
        speed_m_s=speed_m_s,
        time_constant_s=time_constant_s,
        delay_s=delay_s,
    )
    return {"vehicle": where, **report}


_AVOIDANCE_SHOWN = {
    "filter": "filtered",
    "none": "UNFILTERED",
    "AC_Avoid": "ArduPilot's AC_Avoid in LOITER, the world as its fence; the filter off",
}


def format_report(r: dict[str, object]) -> str:
    fields = [
        f"{r['vehicle']}: {r['operator']} in {r['world']} for {r['ticks']} ticks "
        f"(tau {r['tau_s']} s, clearance {r['clearance_m']} m, "
        f"{_AVOIDANCE_SHOWN[str(r['avoidance'])]})",
        f"  breached: {'YES' if r['breached'] else 'no'}; deepest into the clearance "
        f"{r['max_into_clearance_m']:+.3f} m; beyond the wall {r['beyond_wall_m']:.2f} m",
        f"  top speed {r['top_speed_m_s']:.2f} m/s; final position {r['final_position_m']}",
        f"  hover {100 * float(r['hover_tick_fraction']):.1f} % of ticks "  # type: ignore[arg-type]
        f"(longest {r['longest_hover_s']:.2f} s); sent: {r['status']}",
    ]
    if r["decide_ms_p50"] is not None:
        fields.append(
            f"  decision {r['decide_ms_p50']:.2f} ms median, {r['decide_ms_p99']:.2f} ms p99, "
            f"{r['decide_ms_max']:.2f} ms max"
        )
    if r.get("ended_early"):
        fields.append(
            f"  ENDED EARLY after {r['flown_s']:.1f} of {r['duration_s']:g} s: "
            f"{r['ended_early']} (the failsafe landed the vehicle: the trial was not flown)"
        )
    return "\n".join(fields)
