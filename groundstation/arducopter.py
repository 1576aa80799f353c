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
from drivers.mavlink.driver import MavlinkDriver
from drivers.types import Telemetry, rotate_z
from estimation.identify import VelocityFit, fit_velocity_response
from groundstation.assist import AssistedFlight, fly_assisted
from groundstation.vehicles import filter_model, open_vehicle
from groundstation.warmup import warm_up
from groundstation.worlds import in_free_space

FloatArray = np.ndarray
_T = TypeVar("_T")
# ArduPilot's autotest home (Canberra model flying club); heading 0: the nose points north
HOME = "-35.363261,149.165230,584,0"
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

    def __post_init__(self) -> None:
        if self.operator not in OPERATORS:
            raise ValueError(
                f"operator must be one of {', '.join(OPERATORS)}, got {self.operator!r}"
            )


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


async def fly_trial(
    uri: str,
    world: World,
    trial: Trial,
    *,
    ready_timeout_s: float = 120.0,
    progress: Callable[[str], None] | None = None,
) -> tuple[dict[str, object], AssistedFlight]:
    """Take off at the URI's vehicle and fly the trial (see the module docstring). The
    vehicle's profile (full-stick speed, acceleration, ...) is the URI's. progress, if
    given, is told each stage as a line of text (warmed up, airborne, landed)."""
    say = progress or (lambda line: None)
    model = filter_model(uri)
    radius = FilterConfig().radius_m
    config = FilterConfig(tau_s=trial.tau_s, margin_m=max(0.0, trial.clearance_m - radius))
    flt = SafetyFilter(model, world, config) if trial.filtered else None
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
        say(f"airborne: flying {trial.operator} for {trial.duration_s:g} s")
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
    the job's result."""
    if uri is not None:
        flown = with_profile(uri, speed_m_s, time_constant_s, delay_s)
        return flown, await job(flown)
    if binary is None:
        raise ValueError("name a vehicle URI or an arducopter binary")
    async with arducopter(binary, defaults) as sitl:
        flown = with_profile(sitl, speed_m_s, time_constant_s, delay_s)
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
) -> dict[str, object]:
    """Fly the trial at uri, or start ArduCopter SITL from binary (with its defaults) and fly
    it there; the report (see summarize), with the URI flown. progress: see fly_trial."""

    async def job(flown: str) -> dict[str, object]:
        return (await fly_trial(flown, world, trial, progress=progress))[0]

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


def format_report(r: dict[str, object]) -> str:
    fields = [
        f"{r['vehicle']}: {r['operator']} in {r['world']} for {r['ticks']} ticks "
        f"(tau {r['tau_s']} s, clearance {r['clearance_m']} m, "
        f"{'filtered' if r['filtered'] else 'UNFILTERED'})",
        f"  breached: {'YES' if r['breached'] else 'no'}; deepest into the clearance "
        f"{r['max_into_clearance_m']:+.3f} m; beyond the wall {r['beyond_wall_m']:.2f} m",
        f"  top speed {r['top_speed_m_s']:.2f} m/s; final position {r['final_position_m']}",
        f"  hover {100 * float(r['hover_tick_fraction']):.1f} % of ticks "  # type: ignore[arg-type]
        f"(longest {r['longest_hover_s']:.2f} s); sent: {r['status']}",
        f"  decision {r['decide_ms_p50']:.2f} ms median, {r['decide_ms_p99']:.2f} ms p99, "
        f"{r['decide_ms_max']:.2f} ms max",
    ]
    if r.get("ended_early"):
        fields.append(
            f"  ENDED EARLY after {r['flown_s']:.1f} of {r['duration_s']:g} s: "
            f"{r['ended_early']} (the failsafe landed the vehicle: the trial was not flown)"
        )
    return "\n".join(fields)
