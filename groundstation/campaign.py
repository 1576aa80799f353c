"""`groundstation campaign`: many randomized adversarial flights, in parallel processes.

Each run draws, from its own seed, a start in free space, an adversarial operator policy, the
plant's gains (each off by up to +-30 % from the filter's model: the AR.Drone's five gains, or
the velocity vehicle's time constant and acceleration limit), pose noise of 1 cm, pose
latency of 0-60 ms, 5 % dropped poses, command latency of 0-40 ms and gusts, and flies 10 s.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import os
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from avoidance import (
    ArDroneModel,
    ArDroneParams,
    FilterConfig,
    SafetyFilter,
    VelocityModel,
    VelocityParams,
    World,
)
from avoidance.models import MAX_COMMAND_DELAY_S, SHAPINGS, VehicleModel
from avoidance.policy import PolicyConfig
from avoidance.stopslide import StopSlideFilter
from drivers.sim import SimConfig
from estimation import EstimatorConfig
from estimation.disturbance import DisturbanceConfig
from groundstation.closedloop import (
    ClosedLoopRun,
    Filter,
    default_disturbance,
    run_closed_loop,
    told_commands,
)

if TYPE_CHECKING:
    from groundstation.scenarios import ScenarioRun

FloatArray = np.ndarray
Operator = Callable[[float, FloatArray], FloatArray]
POLICIES = ("nearest", "corner", "switch", "dive", "wait-reverse")
FILTERS = ("best", "thesis", "stop-slide", "none")
MISMATCH = 0.3  # the plant's gains each off by up to +-30 % from the filter's model
GUST_MAX_M_S2 = 0.25  # the campaign's gusts: standard deviations drawn up to this
ARDRONE_MAX_TILT_RAD = 0.52  # the AR.Drone 2.0's own limit (its euler_angle_max)
VEHICLES = ("ardrone", "velocity")
CONTROL_DT_S = 0.02
# the best filter's horizon per model: the thesis's 1.25 s for the AR.Drone (section 4.7); 1.0 s
# for the velocity vehicle, which stops from full speed within it (measured: README, campaign)
BEST_TAU_S = {"velocity": 1.0}
THESIS_TAU_S = 1.25


def default_tau(kind: str, model: VehicleModel) -> float:
    """The horizon a --filter name flies with when none is given."""
    return BEST_TAU_S.get(model.name, THESIS_TAU_S) if kind != "thesis" else THESIS_TAU_S


def make_filter(kind: str, model: VehicleModel, world: World, tau_s: float | None = None) -> Filter:
    """The filter of a --filter name (none: the best filter's object, switched off by the loop);
    tau_s is the horizon of the predictive ones (default: default_tau)."""
    if tau_s is None:
        tau_s = default_tau(kind, model)
    if kind == "stop-slide":
        return StopSlideFilter(model, world)
    if kind not in FILTERS:
        raise ValueError(f"unknown filter {kind!r}; known: {', '.join(FILTERS)}")
    config = FilterConfig.thesis(tau_s=tau_s) if kind == "thesis" else FilterConfig(tau_s=tau_s)
    return SafetyFilter(model, world, config)


def make_vehicle(
    vehicle: str,
    rng: np.random.Generator | None = None,
    spread: float = MISMATCH,
    speed_m_s: float | None = None,
    delay_s: float = 0.0,
    shaping: str = "clip",
) -> tuple[VehicleModel, VehicleModel]:
    """(the filter's model, the plant): the plant's gains each off by up to +-spread, drawn
    from rng (the same as the model without one); speed_m_s: the top horizontal speed at full
    stick, None the vehicle's default (the velocity vehicle's setpoint limit; the AR.Drone's
    tilt limit, set to the tilt whose steady speed g tan(tilt) / k_drag it is); delay_s: the
    velocity vehicle's command delay, which its model knows (VelocityParams.command_delay_s;
    the plant's lateness itself is the simulator's, fly_flight); shaping: how the velocity
    vehicle, plant and model alike, shares out its acceleration limit (VelocityParams.shaping:
    clip, or arducopter as ArduCopter does)."""
    if speed_m_s is not None and not (math.isfinite(speed_m_s) and speed_m_s > 0):
        raise ValueError(f"speed must be a positive number of m/s, got {speed_m_s}")
    if not (math.isfinite(delay_s) and 0 <= delay_s <= MAX_COMMAND_DELAY_S):
        raise ValueError(f"delay must be in [0, {MAX_COMMAND_DELAY_S}] s, got {delay_s}")
    if delay_s and vehicle != "velocity":
        raise ValueError("a command delay is the velocity vehicle's (--vehicle velocity)")
    if shaping not in SHAPINGS:
        raise ValueError(f"shaping must be one of {', '.join(SHAPINGS)}, got {shaping!r}")
    if shaping != "clip" and vehicle != "velocity":
        raise ValueError("a shaping is the velocity vehicle's (--vehicle velocity)")
    if not (math.isfinite(spread) and 0 <= spread < 1):
        raise ValueError(f"mismatch must be in [0, 1), got {spread}")

    def k(n: int) -> FloatArray:
        return np.ones(n) if rng is None else rng.uniform(1 - spread, 1 + spread, n)

    if vehicle == "ardrone":
        p = ArDroneParams()
        if speed_m_s is not None:
            tilt = math.atan(speed_m_s * p.k_drag / p.g)
            if tilt > ARDRONE_MAX_TILT_RAD:
                top = p.g * math.tan(ARDRONE_MAX_TILT_RAD) / p.k_drag
                raise ValueError(
                    f"speed {speed_m_s} m/s needs {tilt:.2f} rad of tilt; the AR.Drone allows "
                    f"{ARDRONE_MAX_TILT_RAD} rad ({top:.1f} m/s)"
                )
            p = dataclasses.replace(p, max_tilt_rad=tilt)
        g = k(5)
        plant = ArDroneModel(
            dataclasses.replace(
                p,
                k_drag=p.k_drag * g[0],
                k_p1=p.k_p1 * g[1],
                k_p2=p.k_p2 * g[2],
                k_d=p.k_d * g[3],
                k_p3=p.k_p3 * g[4],
            )
        )
        return ArDroneModel(p), plant
    if vehicle == "velocity":
        q = VelocityParams(command_delay_s=delay_s, shaping=shaping)
        if speed_m_s is not None:
            q = dataclasses.replace(q, max_speed_xy_m_s=speed_m_s)
        g = k(2)
        plant_v = VelocityModel(
            dataclasses.replace(
                q, time_constant_s=q.time_constant_s * g[0], max_accel_m_s2=q.max_accel_m_s2 * g[1]
            )
        )
        return VelocityModel(q), plant_v
    raise ValueError(f"unknown vehicle {vehicle!r}; known: {', '.join(VEHICLES)}")


def draw_disturbances(rng: np.random.Generator, gust_max_m_s2: float = GUST_MAX_M_S2) -> SimConfig:
    """The campaign's imperfections, as the simulator's configuration (drivers.sim.SimConfig):
    1 cm pose noise, 0-60 ms pose delay, 5 % dropped poses, 0-40 ms command latency, a vehicle
    that takes a new command every frame or every 20 or 30 ms (the AR.Drone's AT rate), and
    gusts with a 0.5 s correlation time of standard deviation drawn up to gust_max_m_s2
    (default 0.25 m/s^2, a draft of up to about 0.5 m/s through the AR.Drone's drag; the
    filter has no disturbance model: see the README's Measured). No floor: the world's own
    surfaces are what the vehicle can hit."""
    return SimConfig(
        pose_noise_m=0.01,
        pose_delay_s=0.02 * int(rng.integers(0, 4)),
        pose_dropout=0.05,
        command_latency_s=0.02 * int(rng.integers(0, 3)),
        command_period_s=(0.0, 0.02, 0.03)[int(rng.integers(0, 3))],
        gust_m_s2=float(rng.uniform(0.0, gust_max_m_s2)),
        floor_z_m=None,
    )


def _toward_for(direction: FloatArray, u_max: FloatArray, vehicle: str = "ardrone") -> FloatArray:
    """Full stick toward a world direction at heading 0: (vz, roll, pitch) for the AR.Drone,
    the velocity setpoint for the velocity vehicle."""
    d = direction / max(float(np.max(np.abs(direction))), 1e-9)
    if vehicle == "velocity":
        return np.asarray(d * u_max)
    return np.array([d[2] * u_max[0], -d[1] * u_max[1], d[0] * u_max[2]])


def make_operator(
    policy: str,
    world: World,
    u_max: FloatArray,
    rng: np.random.Generator,
    vehicle: str = "ardrone",
) -> Operator:
    """An adversarial operator: a callable (t, state) -> input that tries to crash."""
    lo, hi = world.bounds()

    _toward = functools.partial(_toward_for, vehicle=vehicle)

    if policy == "nearest":

        def nearest(_t: float, x: FloatArray) -> FloatArray:
            _, _, q = world.near(x[:3], 5.0, 1)
            return _toward(q[0] - x[:3], u_max) if len(q) else np.zeros(3)

        return nearest
    if policy == "corner":
        corner = np.where(rng.random(3) < 0.5, lo, hi)

        def to_corner(_t: float, x: FloatArray) -> FloatArray:
            return _toward(corner - x[:3], u_max)

        return to_corner
    if policy == "switch":
        times = np.cumsum(rng.uniform(0.3, 1.5, 64))
        dirs = rng.normal(size=(65, 3))

        def switch(t: float, _x: FloatArray) -> FloatArray:
            return _toward(dirs[int(np.searchsorted(times, t))], u_max)

        return switch
    if policy == "dive":
        horizontal = rng.normal(size=3)
        horizontal[2] = -2.0 * abs(horizontal[:2]).max()

        def dive(_t: float, _x: FloatArray) -> FloatArray:
            return _toward(horizontal, u_max)

        return dive
    if policy == "wait-reverse":
        target = rng.uniform(lo, hi)
        state = {"sign": 1.0, "since": 0.0}

        def wait_reverse(t: float, x: FloatArray) -> FloatArray:
            # fly at a point until close to an obstacle, then reverse, then come back
            if world.distance(x[:3], 2.0) < 0.6 and t - state["since"] > 1.0:
                state["sign"] = -state["sign"]
                state["since"] = t
            return _toward(state["sign"] * (target - x[:3]), u_max)

        return wait_reverse
    raise ValueError(f"unknown policy {policy!r}; known: {', '.join(POLICIES)}")


@dataclass(frozen=True)
class RunResult:
    seed: int
    policy: str
    collided: bool
    min_clearance_m: float
    mean_override: float
    uncleared_ticks: int = 0  # decisions infeasible, unresolved or nonfinite
    hover_ticks: int = 0  # ticks the policy hovered
    longest_hover_s: float = 0.0
    ticks: int = 0
    # how the sent input moved tick to tick (groundstation.closedloop.Smoothness)
    max_step: float = 0.0
    mean_step: float = 0.0
    jumps_over_half: int = 0
    jumps_over_quarter: int = 0
    # the RMS error of the position and velocity the filter was given (ClosedLoopRun)
    position_error_m: float = 0.0
    velocity_error_m_s: float = 0.0


def _free_start(world: World, rng: np.random.Generator, keep_m: float) -> FloatArray:
    lo, hi = world.bounds()
    for _ in range(10_000):
        p = rng.uniform(lo, hi)
        if world.distance(p, 2 * keep_m) >= keep_m and _inside(world, p):
            return p
    raise ValueError(f"world {world.name!r}: no free start found {keep_m} m from obstacles")


def _inside(world: World, p: FloatArray) -> bool:
    from groundstation.worlds import in_free_space

    return in_free_space(world, p)


def fly_one(*args: Any, **kwargs: Any) -> RunResult:
    """One randomized adversarial flight, fully determined by its seed (the same start,
    policy, plant and disturbances for every filter): fly_flight's arguments, its result
    without the flight's arrays (what a campaign's workers send back)."""
    return fly_flight(*args, **kwargs)[0]


def fly_flight(
    world_spec: str,
    filter_kind: str,
    seed: int,
    duration_s: float = 10.0,
    vehicle: str = "ardrone",
    tau_s: float | None = None,
    on_uncleared: str = "brake",
    speed_m_s: float | None = None,
    mismatch: float = MISMATCH,
    gust_max_m_s2: float = GUST_MAX_M_S2,
    estimate: bool | str = True,
    loop: str = "closed",
    disturbance: bool = True,
    delay_s: float = 0.0,
    latency_s: float = 0.0,
    shaping: str = "clip",
) -> tuple[RunResult, ScenarioRun]:
    """One adversarial flight of a campaign and the flight itself (its arrays, model,
    filter and world: what a log is written from). tau_s None: the filter's default;
    on_uncleared: the command policy's choice for decisions it cannot send as cleared
    (avoidance.policy); speed_m_s, mismatch: see make_vehicle; gust_max_m_s2: see
    draw_disturbances; estimate: the filter is fed the state estimator's estimate
    (estimator_for), told each command's acceleration, as `fly` feeds it (False: the
    newest pose sample itself; "commands": the same as True; "kinematic": the estimate of
    an estimator not told the commands, the default until 2026-12-20). loop:
    "closed" flies groundstation.closedloop; "fly" flies `groundstation fly`'s own loop
    (groundstation.fly.Flight over the sim:// driver, in simulated time, with the estimate:
    the same flight, tick for tick, as "closed" with estimate; tests/test_one_simulator.py).
    disturbance: the filter predicts with the model's error as the disturbance observer
    measures it from the estimate (estimation.disturbance; as `fly` does with
    `disturbance = true`), where groundstation.closedloop.default_disturbance allows it
    (an option, off by default); False: the model alone. delay_s: the velocity vehicle
    follows each command this much later (on top of the drawn latency), and its model
    knows it (make_vehicle); latency_s: the vehicle (either) follows each command this much
    later again, which the filter is not told; shaping: see make_vehicle."""
    from groundstation.scenarios import ScenarioRun
    from groundstation.worlds import load_world

    check_estimate(estimate)
    world = _world_cache(world_spec, load_world)
    rng = np.random.default_rng(seed)
    model, plant = make_vehicle(vehicle, rng, mismatch, speed_m_s, delay_s, shaping)
    flt = make_filter(filter_kind, model, world, tau_s)
    config = flt.config
    policy = POLICIES[int(rng.integers(len(POLICIES)))]
    operator = make_operator(policy, world, model.u_max, rng, vehicle)
    x0 = np.zeros(model.n_x)
    x0[:3] = _free_start(world, rng, config.clearance_m + 0.2)
    dist = draw_disturbances(rng, gust_max_m_s2)
    check_latency(latency_s)
    if delay_s or latency_s:  # (after the draws: the same seed flies the same flight otherwise)
        dist = dataclasses.replace(
            dist, command_latency_s=dist.command_latency_s + delay_s + latency_s
        )
    policy_cfg = flight_policy(on_uncleared)
    dcfg = default_disturbance(model, disturbance, estimate)
    if loop == "fly":
        if not estimate or not isinstance(flt, SafetyFilter):
            raise ValueError("loop fly: `fly` flies the estimate, with a SafetyFilter")
        run = fly_through_fly(
            flt,
            world,
            x0,
            operator,
            duration_s,
            plant,
            dist,
            rng,
            policy_cfg,
            filter_kind,
            commands=told_commands(estimate),
            disturbance=dcfg,
        )
    elif loop == "closed":
        run = run_closed_loop(
            flt,
            x0,
            operator,
            duration_s,
            control_dt_s=CONTROL_DT_S,
            plant=plant,
            filter_on=filter_kind != "none",
            sim=dist,
            rng=rng,
            policy=policy_cfg,
            estimator=estimator_for(dist, told_commands(estimate)) if estimate else None,
            disturbance=dcfg,
        )
    else:
        raise ValueError(f"loop must be closed or fly, got {loop!r}")
    du = run.u_safe - np.clip(run.u_operator, model.u_min, model.u_max)
    w = model.default_weight()
    override = float(np.mean(np.sqrt(np.einsum("ij,jk,ik->i", du, w, du))))
    uncleared = sum(s in ("infeasible", "unresolved", "nonfinite", "error") for s in run.status)
    pos_err, vel_err = run.state_error()
    result = RunResult(
        seed,
        policy,
        run.collided,
        run.min_clearance_m,
        override,
        uncleared,
        run.hover_ticks,
        run.longest_hover_s,
        len(run.status),
        **dataclasses.asdict(run.smoothness(model.u_min, model.u_max)),
        position_error_m=pos_err,
        velocity_error_m_s=vel_err,
    )
    flown = ScenarioRun(
        {
            **dataclasses.asdict(result),
            "world": world_spec,
            "filter": filter_kind,
            "vehicle": vehicle,
            "tau_s": tau_s if tau_s is not None else default_tau(filter_kind, model),
            "on_uncleared": on_uncleared,
            "estimate": estimate,
            "disturbance": dcfg is not None,
            "disturbances": dataclasses.asdict(dist),
        },
        run,
        model,
        config.clearance_m,
        world,
        flt if isinstance(flt, SafetyFilter) else None,
    )
    return result, flown


def flight_policy(on_uncleared: str = "brake") -> PolicyConfig:
    """The command policy of a campaign's flights: `groundstation fly`'s own bounds (a pose
    or an input stale after 0.3 s, land after 3 s) and the choice for uncleared decisions."""
    from groundstation.fly import FlyConfig, policy_config

    return policy_config(FlyConfig(), on_uncleared)


def fly_through_fly(
    flt: SafetyFilter,
    world: World,
    x0: FloatArray,
    operator: Operator,
    duration_s: float,
    plant: VehicleModel,
    dist: SimConfig,
    rng: np.random.Generator,
    policy: PolicyConfig,
    filter_kind: str,
    commands: bool = False,
    disturbance: DisturbanceConfig | None = None,
) -> ClosedLoopRun:
    """A campaign's flight flown by `groundstation fly`'s loop (groundstation.fly.Flight) over
    the sim:// driver in simulated time (groundstation.virtualtime): the vehicle starts in
    the air at x0 with the campaign's plant, disturbances and generator, and the operator
    is the campaign's; disturbance: the observer's configuration (None: none); the result is
    what run_closed_loop returns."""
    import io

    from drivers.sim import SimVehicle
    from drivers.sim.driver import SimDriver
    from groundstation import virtualtime
    from groundstation.closedloop import sim_kind
    from groundstation.fly import Flight, FlyConfig, Injected

    vehicle = SimVehicle(plant, x0, config=dist, rng=rng)
    driver = SimDriver(
        vehicle,
        sim_kind(plant),  # type: ignore[arg-type]
        rate_hz=1.0 / CONTROL_DT_S,
        command_timeout_s=max(0.5, 5 * CONTROL_DT_S),
        airborne=True,
    )
    cfg = FlyConfig(
        vehicle="sim://" + world.name,
        filter=filter_kind,
        rate_hz=1.0 / CONTROL_DT_S,
        duration_s=duration_s,
        zenoh=None,
        log=None,
        json=True,
    )
    flight = Flight(
        cfg,
        io.StringIO(),
        Injected(driver, world, flt, policy, operator, estimator_for(dist, commands), disturbance),
    )
    virtualtime.run(flight.run())
    tr = flight.trace
    assert tr is not None and tr.final is not None
    far = max(1.0, 2.0 * flt.config.clearance_m)
    xs = np.array([*tr.x, tr.final])
    clearance = np.array([world.distance(x[:3], far) for x in xs]) - flt.config.radius_m
    return ClosedLoopRun(
        np.arange(len(xs)) * CONTROL_DT_S,
        xs,
        np.array(tr.u_operator),
        np.array(tr.u_sent),
        tuple(tr.status),
        clearance,
        tuple(tr.reasons),
        np.array(tr.x_seen),
        np.array(tr.heading_seen),
        np.array(tr.disturbance_seen) if tr.disturbance_seen else None,
    )


MAX_LOGS = 20  # a campaign's --log-dir keeps at most this many collided runs per case


def write_logs(
    work: list[Work], results: list[RunResult], log_dir: str | Path, max_logs: int = MAX_LOGS
) -> list[str]:
    """Fly again (in this process, exactly: each run is its seed's) the runs of a campaign
    that collided, the deepest first and at most max_logs of them, and the one that came
    nearest, and write each as an MCAP log in log_dir (groundstation.scenarios.write_log: the
    same channels as `groundstation fly`). The paths written, in that order."""
    from groundstation.scenarios import write_log

    if not results:
        return []
    order = sorted(range(len(results)), key=lambda i: results[i].min_clearance_m)
    keep = [i for i in order if results[i].collided][:max_logs]
    if order[0] not in keep:
        keep.insert(0, order[0])
    out = Path(log_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for rank, i in enumerate(keep):
        w = work[i]
        result, flown = fly_flight(*w)
        if result != results[i]:  # the flight is its seed's: anything else is a bug
            raise RuntimeError(f"campaign run {w[2]} flew differently the second time")
        world, kind, seed, vehicle, tau = w[0], w[1], w[2], w[4], flown.report["tau_s"]
        assert isinstance(tau, float)
        what = "collided" if result.collided else "nearest"
        name = f"{Path(world).stem}-{vehicle}-{kind}-tau{tau:g}-seed{seed}-{what}.mcap"
        if rank == 0 and result.collided:
            name = name.replace("-collided.mcap", "-collided-nearest.mcap")
        path = write_log(flown, out / name, f"{world} seed {seed}", "campaign")
        paths.append(str(path))
    return paths


ESTIMATES = (True, False, "commands", "kinematic")


def check_latency(latency_s: float) -> None:
    """ValueError for a command latency (unknown to the filter) that is not >= 0 s."""
    if not (math.isfinite(latency_s) and latency_s >= 0):
        raise ValueError(f"latency must be a finite number of seconds >= 0, got {latency_s}")


def check_estimate(estimate: object) -> None:
    """ValueError naming the choices for what a flight feeds its filter."""
    if not any(estimate is e or (isinstance(e, str) and estimate == e) for e in ESTIMATES):
        raise ValueError(
            f"estimate must be True (the estimate, told the commands), False (the newest pose "
            f"sample), 'commands' (the same as True) or 'kinematic' (the estimate not told "
            f"the commands), got {estimate!r}"
        )


def estimator_for(sim: SimConfig, commands: bool = True) -> EstimatorConfig:
    """The estimator a flight with these disturbances is flown with: told the pose sensor's
    noise (as a user sets it for theirs), with a floor for a noiseless one; commands: told
    the commands' accelerations too (EstimatorConfig.use_commands, the default; False:
    --estimate-kinematic)."""
    noise = max(sim.pose_noise_m, 1e-3)
    return EstimatorConfig(
        position_noise_m=noise, velocity_noise_m_s=noise / 0.1, use_commands=commands
    )


_WORLDS: dict[str, World] = {}


def _world_cache(spec: str, load: Callable[[str], World]) -> World:
    if spec not in _WORLDS:
        _WORLDS[spec] = load(spec)
    return _WORLDS[spec]


Work = tuple[
    str,
    str,
    int,
    float,
    str,
    float | None,
    str,
    float | None,
    float,
    float,
    bool | str,
    str,
    bool,
    float,
    float,
    str,
]
LOOPS = ("closed", "fly")


def _fly_args(args: Work) -> RunResult:
    return fly_one(*args)


def run_campaign(
    world_spec: str,
    runs: int,
    seed: int,
    jobs: int | None = None,
    filter_kind: str = "best",
    progress: Callable[[int, int], None] | None = None,
    vehicle: str = "ardrone",
    duration_s: float = 10.0,
    tau_s: float | None = None,
    on_uncleared: str = "brake",
    cluster: str | None = None,
    speed_m_s: float | None = None,
    mismatch: float = MISMATCH,
    gust_max_m_s2: float = GUST_MAX_M_S2,
    estimate: bool | str = True,
    log_dir: str | Path | None = None,
    loop: str = "closed",
    disturbance: bool = True,
    shaping: str = "clip",
) -> dict[str, object]:
    """runs flights with seeds derived from seed; the report of the README (tau_s None: each
    filter's default horizon, default_tau; on_uncleared: see fly_one; speed_m_s, mismatch:
    see make_vehicle; gust_max_m_s2: see draw_disturbances; estimate, loop, disturbance: see
    fly_flight; shaping: see make_vehicle).
    cluster: None flies on `jobs` local processes; "auto" or "ray://HOST:PORT" on Ray
    (groundstation.cluster): the same flights, the same report. log_dir: write the logs of
    the runs that collided and of the nearest one there (write_logs; the report's "logs")."""
    case = Case(
        filter_kind,
        tau_s,
        speed_m_s,
        mismatch,
        gust_max_m_s2,
        estimate,
        loop,
        disturbance,
        shaping=shaping,
    )
    work = campaign_work(world_spec, runs, seed, case, vehicle, duration_s, on_uncleared)
    t0 = time.perf_counter()
    results = execute(work, jobs, progress, cluster)
    r = report(
        world_spec, seed, case, vehicle, on_uncleared, results, time.perf_counter() - t0, cluster
    )
    if log_dir is not None:
        r["logs"] = write_logs(work, results, log_dir)
    return r


@dataclass(frozen=True)
class Case:
    """What a campaign varies: the filter, its horizon (None: its default), the top speed at
    full stick (None: the vehicle's default), the plant's mismatch, the gusts' bound, and
    whether the filter is fed the state estimator's estimate or the newest pose sample, and
    the loop that flies each run (fly_flight's loop: the closed loop, or `fly`'s own)."""

    filter_kind: str = "best"
    tau_s: float | None = None
    speed_m_s: float | None = None
    mismatch: float = MISMATCH
    gust_max_m_s2: float = GUST_MAX_M_S2
    estimate: bool | str = True
    loop: str = "closed"
    disturbance: bool = True
    delay_s: float = 0.0
    latency_s: float = 0.0
    shaping: str = "clip"


def campaign_work(
    world_spec: str,
    runs: int,
    seed: int,
    case: Case,
    vehicle: str,
    duration_s: float,
    on_uncleared: str,
) -> list[Work]:
    """The flights of a campaign (fly_one's arguments), checked here so that a bad value
    fails in this process, not in a worker. The seeds depend on `seed` only: every case of a
    sweep flies the same ones."""
    if case.filter_kind not in FILTERS:
        raise ValueError(f"unknown filter {case.filter_kind!r}; known: {', '.join(FILTERS)}")
    check_estimate(case.estimate)
    if case.filter_kind == "stop-slide" and vehicle != "velocity":
        raise ValueError("--filter stop-slide limits velocity setpoints: use --vehicle velocity")
    # an unknown vehicle, bad values
    make_vehicle(vehicle, None, case.mismatch, case.speed_m_s, case.delay_s, case.shaping)
    tau_s = case.tau_s
    if tau_s is not None and not (math.isfinite(tau_s) and tau_s > 0):
        raise ValueError(f"the horizon must be a positive number of seconds, got {tau_s}")
    PolicyConfig(on_uncleared=on_uncleared)
    if not (math.isfinite(case.gust_max_m_s2) and case.gust_max_m_s2 >= 0):
        raise ValueError(f"gust must be a finite number of m/s^2 >= 0, got {case.gust_max_m_s2}")
    check_latency(case.latency_s)
    if case.loop not in LOOPS:
        raise ValueError(f"loop must be closed or fly, got {case.loop!r}")
    if case.loop == "fly" and (not case.estimate or case.filter_kind == "stop-slide"):
        raise ValueError(
            "--loop fly flies `groundstation fly`'s loop: the estimate (not --raw-pose), and "
            "the best, thesis or no filter (fly has no stop-slide)"
        )
    seeds = [int(s) for s in np.random.SeedSequence(seed).generate_state(runs, dtype=np.uint32)]
    return [
        (
            world_spec,
            case.filter_kind,
            s,
            duration_s,
            vehicle,
            tau_s,
            on_uncleared,
            case.speed_m_s,
            case.mismatch,
            case.gust_max_m_s2,
            case.estimate,
            case.loop,
            case.disturbance,
            case.delay_s,
            case.latency_s,
            case.shaping,
        )
        for s in seeds
    ]


def execute(
    work: list[Work],
    jobs: int | None,
    progress: Callable[[int, int], None] | None = None,
    cluster: str | None = None,
) -> list[RunResult]:
    """fly_one for every item of work, in its order: in this process (jobs 1), on local
    processes, or on Ray (cluster)."""
    total = len(work)
    if cluster is not None:
        from groundstation.cluster import run_on_ray

        return run_on_ray(cluster, _fly_args, work, workers=jobs, progress=progress)
    n_jobs = jobs or os.cpu_count() or 1
    results: list[RunResult] = []
    if n_jobs == 1:
        for i, a in enumerate(work):
            results.append(_fly_args(a))
            if progress:
                progress(i + 1, total)
        return results
    with ProcessPoolExecutor(n_jobs) as pool:
        for i, r in enumerate(pool.map(_fly_args, work, chunksize=4)):
            results.append(r)
            if progress:
                progress(i + 1, total)
    return results


def report(
    world_spec: str,
    seed: int,
    case: Case,
    vehicle: str,
    on_uncleared: str,
    results: list[RunResult],
    wall_s: float,
    cluster: str | None = None,
) -> dict[str, object]:
    """A campaign's report (README, `groundstation campaign`)."""
    model, _ = make_vehicle(
        vehicle, None, case.mismatch, case.speed_m_s, case.delay_s, case.shaping
    )
    clear = np.array([r.min_clearance_m for r in results])
    ticks = max(1, sum(r.ticks for r in results))
    return {
        "world": world_spec,
        "filter": case.filter_kind,
        "vehicle": vehicle,
        "tau_s": case.tau_s if case.tau_s is not None else default_tau(case.filter_kind, model),
        "speed_m_s": top_speed(vehicle, model),
        "mismatch": case.mismatch,
        "gust_max_m_s2": case.gust_max_m_s2,
        "delay_s": case.delay_s,
        "latency_s": case.latency_s,
        "shaping": case.shaping,
        "estimate": case.estimate,
        "disturbance": default_disturbance(model, case.disturbance, case.estimate) is not None,
        "loop": case.loop,
        "runs": len(results),
        "seed": seed,
        "collisions": int(sum(r.collided for r in results)),
        "worst_min_clearance_m": float(clear.min()),
        "worst_seed": results[int(clear.argmin())].seed,
        "p1_min_clearance_m": float(np.percentile(clear, 1)),
        "mean_override": float(np.mean([r.mean_override for r in results])),
        "wall_s": wall_s,
        "collided_seeds": [r.seed for r in results if r.collided],
        "on_uncleared": on_uncleared,
        "engine": "local" if cluster is None else f"ray:{cluster}",
        "uncleared_tick_fraction": sum(r.uncleared_ticks for r in results) / ticks,
        "hover_tick_fraction": sum(r.hover_ticks for r in results) / ticks,
        "longest_hover_s": max((r.longest_hover_s for r in results), default=0.0),
        "collisions_by_policy": {
            p: sum(r.collided for r in results if r.policy == p) for p in POLICIES
        },
        # how the sent input moved tick to tick, as fractions of each input's range (issue 17)
        "smoothness": {
            "max_step_p50": float(np.percentile([r.max_step for r in results], 50)),
            "max_step_p99": float(np.percentile([r.max_step for r in results], 99)),
            "mean_step": float(np.mean([r.mean_step for r in results])),
            "jumps_over_half": int(sum(r.jumps_over_half for r in results)),
            "jumps_over_quarter": int(sum(r.jumps_over_quarter for r in results)),
            "runs_with_a_jump_over_half": int(sum(r.jumps_over_half > 0 for r in results)),
        },
        # the RMS error of the state the filter was given, against the truth at the tick
        "state_error_rms": {
            "position_m": _rms([r.position_error_m for r in results], results),
            "velocity_m_s": _rms([r.velocity_error_m_s for r in results], results),
        },
    }


def _rms(per_run: list[float], results: list[RunResult]) -> float:
    """The RMS over every tick of all runs, from each run's RMS and its number of ticks."""
    ticks = sum(r.ticks for r in results)
    if ticks == 0:
        return 0.0
    return math.sqrt(sum(e * e * r.ticks for e, r in zip(per_run, results, strict=True)) / ticks)


def top_speed(vehicle: str, model: VehicleModel) -> float:
    """The horizontal speed at full stick, m/s: the velocity vehicle's setpoint limit, or the
    AR.Drone's steady speed at its tilt limit."""
    if vehicle == "velocity":
        return float(model.u_max[0])
    p = model.params  # type: ignore[attr-defined]
    return float(p.g * math.tan(p.max_tilt_rad) / p.k_drag)


SWEEP_KEYS = ("tau", "speed", "mismatch", "gust", "delay", "latency")


def parse_sweep(specs: list[str]) -> dict[str, list[float]]:
    """--sweep KEY=V1,V2,... (repeatable) as {key: values}; a bad one names itself."""
    axes: dict[str, list[float]] = {}
    for spec in specs:
        key, sep, values = spec.partition("=")
        key = key.strip()
        if not sep or key not in SWEEP_KEYS:
            raise ValueError(
                f"--sweep {spec!r}: give KEY=V1,V2,... with KEY one of {', '.join(SWEEP_KEYS)}"
            )
        if key in axes:
            raise ValueError(f"--sweep {key} is given twice")
        try:
            vals = [float(v) for v in values.split(",") if v.strip()]
        except ValueError:
            raise ValueError(f"--sweep {spec!r}: the values must be numbers") from None
        if not vals or not all(math.isfinite(v) for v in vals):
            raise ValueError(f"--sweep {spec!r}: give at least one finite number")
        axes[key] = vals
    return axes


def run_sweep(
    world_spec: str,
    runs: int,
    seed: int,
    axes: dict[str, list[float]],
    *,
    jobs: int | None = None,
    filter_kind: str = "best",
    progress: Callable[[int, int], None] | None = None,
    vehicle: str = "ardrone",
    duration_s: float = 10.0,
    tau_s: float | None = None,
    on_uncleared: str = "brake",
    cluster: str | None = None,
    estimate: bool | str = True,
    log_dir: str | Path | None = None,
    loop: str = "closed",
    disturbance: bool = True,
    shaping: str = "clip",
) -> dict[str, object]:
    """Every combination of the axes (tau, speed, mismatch, gust, delay, latency; one not
    swept keeps the campaign's value) flown on the same `runs` seeds, all in one pool (or
    one Ray session): the report of each case, in the order of the combinations; log_dir:
    each case's logs (run_campaign)."""
    keys = [k for k in SWEEP_KEYS if k in axes]
    cases = []
    for combo in itertools.product(*(axes[k] for k in keys)):
        v = dict(zip(keys, combo, strict=True))
        cases.append(
            Case(
                filter_kind,
                v.get("tau", tau_s),
                v.get("speed"),
                v.get("mismatch", MISMATCH),
                v.get("gust", GUST_MAX_M_S2),
                estimate,
                loop,
                disturbance,
                v.get("delay", 0.0),
                v.get("latency", 0.0),
                shaping,
            )
        )
    works = [
        campaign_work(world_spec, runs, seed, c, vehicle, duration_s, on_uncleared) for c in cases
    ]
    t0 = time.perf_counter()
    flat = execute([w for ws in works for w in ws], jobs, progress, cluster)
    wall = time.perf_counter() - t0
    reports = []
    for i, c in enumerate(cases):
        part = flat[i * runs : (i + 1) * runs]
        r = report(world_spec, seed, c, vehicle, on_uncleared, part, wall / len(cases), cluster)
        if log_dir is not None:
            r["logs"] = write_logs(works[i], part, log_dir)
        reports.append(r)
    return {"axes": {k: axes[k] for k in keys}, "runs": runs, "wall_s": wall, "cases": reports}
