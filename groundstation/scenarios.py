"""`groundstation scenario NAME`: the thesis's scenarios flown closed-loop in simulation.

Each scenario is a start state, a scripted operator and a world; the report measures what the
thesis's figures show. Without a seed the plant is the filter's own model, exactly; with one it
is off by up to 30 % and the flight has the campaign's noise, latency, dropouts and gusts,
drawn from the seed. `replay` flies a recorded input (a CSV file, see `load_replay`); `--record`
writes the input a run used in that format.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from avoidance import ArDroneModel, SafetyFilter, World, lab
from avoidance.models import VehicleModel
from groundstation.closedloop import (
    ClosedLoopRun,
    default_disturbance,
    run_closed_loop,
    told_commands,
)
from groundstation.warmup import warm_up

FloatArray = np.ndarray


def _constant(u: list[float]) -> Callable[[float, FloatArray], FloatArray]:
    arr = np.array(u)
    return lambda _t, _x: arr


def _there_and_back(t: float, _x: FloatArray) -> FloatArray:
    # Fig. 4.9: full pitch at the wall ahead, then at the one behind
    return np.array([0.0, 0.0, 0.35 if t < 5.0 else -0.35])


@dataclass(frozen=True)
class Scenario:
    """A thesis scenario: start position (m, world ENU, at rest), operator input over time
    (vertical speed m/s, roll rad, pitch rad), world and duration."""

    name: str
    figure: str
    start: tuple[float, float, float]
    operator: Callable[[float, FloatArray], FloatArray]
    duration_s: float
    bump: bool = True
    protrusion: bool = True

    def world(self) -> World:
        return lab(bump=self.bump, protrusion=self.protrusion)


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("wall", "Fig. 4.9", (-2.0, 0.0, 1.2), _there_and_back, 10.0, False, False),
        Scenario(
            "edge", "Fig. 4.10", (-1.5, -0.5, 1.2), _constant([0.0, -0.2, 0.25]), 6.0, False, False
        ),
        Scenario(
            "speed-bump",
            "Fig. 4.11",
            (-2.5, 0.0, 0.5),
            _constant([-0.3, 0.0, 0.35]),
            7.0,
            True,
            False,
        ),
        Scenario(
            "angled-wall",
            "Fig. 4.12",
            (-2.5, 1.0, 1.2),
            _constant([0.0, -0.15, 0.2]),
            6.0,
            False,
            False,
        ),
        Scenario(
            "protrusion",
            "Fig. 4.13",
            (-2.5, 1.4, 1.2),
            _constant([0.0, -0.1, 0.3]),
            6.0,
            False,
            True,
        ),
        Scenario(
            "tau-wall", "Fig. 4.7", (-2.0, 0.0, 1.2), _constant([0.0, 0.0, 0.35]), 8.0, False, False
        ),
        Scenario("replay", "a recorded input", (-2.0, 0.0, 1.2), _constant([0.0, 0.0, 0.0]), 0.0),
    )
}

FILTERS = ("best", "thesis", "stop-slide", "none")
_ARDRONE = ArDroneModel()


def as_velocity_input(u: FloatArray, model: VehicleModel) -> FloatArray:
    """An AR.Drone input (vz, roll, pitch) as the same sticks on a velocity vehicle: full
    pitch forward is full forward speed, full right roll full speed to the right."""
    sticks = np.asarray(u, dtype=float) / _ARDRONE.u_max
    return np.array([sticks[2], -sticks[1], sticks[0]]) * model.u_max


class ReplayError(ValueError):
    """A replay file that cannot be used; the message names the file and the problem."""


def load_replay(path: str | Path, input_names: tuple[str, ...]) -> tuple[FloatArray, FloatArray]:
    """A recorded input: a CSV file with a header `t_s,<input names>` (the vehicle's, e.g.
    `t_s,vz_cmd_m_s,roll_rad,pitch_rad`) and one row per change, times increasing from 0.
    Each row's input is held until the next row's time; the last row's time ends the flight.
    Returns (times (N,), inputs (N, n_u))."""
    p = Path(path)
    try:
        with p.open(newline="") as f:
            rows = list(csv.reader(f))
    except OSError as exc:
        raise ReplayError(f"{p}: cannot read: {exc.strerror or exc}") from None
    if not rows:
        raise ReplayError(f"{p}: empty file")
    header = [h.strip() for h in rows[0]]
    want = ["t_s", *input_names]
    if header != want:
        raise ReplayError(f"{p}: header must be {','.join(want)}, got {','.join(header)}")
    data = []
    for i, row in enumerate(rows[1:], start=2):
        try:
            values = [float(v) for v in row]
        except ValueError:
            raise ReplayError(f"{p}: line {i}: not numbers: {row}") from None
        if len(values) != len(want) or not all(math.isfinite(v) for v in values):
            raise ReplayError(f"{p}: line {i}: need {len(want)} finite numbers, got {row}")
        data.append(values)
    if len(data) < 2:
        raise ReplayError(f"{p}: need at least two rows (the last one's time ends the flight)")
    arr = np.array(data)
    if arr[0, 0] != 0.0 or np.any(np.diff(arr[:, 0]) <= 0):
        raise ReplayError(f"{p}: times must start at 0 and increase")
    return arr[:, 0], arr[:, 1:]


def save_replay(
    path: str | Path, input_names: tuple[str, ...], t: FloatArray, u: FloatArray, duration_s: float
) -> None:
    """Write the inputs of a run (one row per change, then the end) in load_replay's format."""
    with Path(path).open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", *input_names])
        last: FloatArray | None = None
        for ti, ui in zip(t, u, strict=True):
            if last is None or np.any(ui != last):
                w.writerow([repr(float(ti)), *(repr(float(v)) for v in ui)])
                last = ui
        assert last is not None
        w.writerow([repr(float(duration_s)), *(repr(float(v)) for v in last)])


def _replayer(times: FloatArray, inputs: FloatArray) -> Callable[[float, FloatArray], FloatArray]:
    def operator(t: float, _x: FloatArray) -> FloatArray:
        i = int(np.searchsorted(times, t + 1e-9, side="right")) - 1
        return inputs[max(0, min(i, len(inputs) - 1))]

    return operator


CONTROL_DT_S = 0.02


@dataclass(frozen=True)
class ScenarioRun:
    """A flown scenario: its report (JSON-ready), the closed-loop arrays, the model, the
    clearance (radius plus margin) and the world."""

    report: dict[str, object]
    run: ClosedLoopRun
    model: VehicleModel
    clearance_m: float
    world: World
    filter: Any = None  # the filter flown (its model and configuration go into a log)


def run_scenario(
    name: str,
    tau_s: float | None = None,
    filter_kind: str = "best",
    world: World | None = None,
    **options: object,
) -> dict[str, object]:
    """fly_scenario's report."""
    return fly_scenario(name, tau_s, filter_kind, world, **options).report  # type: ignore[arg-type]


def fly_scenario(
    name: str,
    tau_s: float | None = None,
    filter_kind: str = "best",
    world: World | None = None,
    *,
    vehicle: str = "ardrone",
    seed: int | None = None,
    replay: str | Path | None = None,
    start: tuple[float, float, float] | None = None,
    record: str | Path | None = None,
    estimate: bool | str = True,
    disturbance: bool = True,
) -> ScenarioRun:
    """Fly one scenario and report it (see the README for each key); `world` replaces the
    scenario's own lab (the start must then be in its free space); estimate: the filter is
    fed the state estimator's estimate (groundstation.campaign.estimator_for), as `fly` feeds
    it (False: the newest pose sample itself); disturbance: with the estimate, the filter
    predicts with the model's error as the disturbance observer measures it, as `fly` does
    with `disturbance = true` (estimation.disturbance; the default, the AR.Drone only)."""
    from drivers.sim import SimConfig
    from groundstation.campaign import (
        check_estimate,
        draw_disturbances,
        estimator_for,
        flight_policy,
        make_filter,
        make_vehicle,
    )

    check_estimate(estimate)
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    if filter_kind not in FILTERS:
        raise ValueError(f"unknown filter {filter_kind!r}; known: {', '.join(FILTERS)}")
    if filter_kind == "stop-slide" and vehicle != "velocity":
        raise ValueError("--filter stop-slide limits velocity setpoints: use --vehicle velocity")
    if (name == "replay") != (replay is not None):
        raise ValueError("the replay scenario needs --replay FILE, and only it takes one")
    sc = SCENARIOS[name]
    rng = np.random.default_rng(seed) if seed is not None else None
    model, plant = make_vehicle(vehicle, rng)
    flt = make_filter(filter_kind, model, world if world is not None else sc.world(), tau_s)
    config = flt.config
    duration = sc.duration_s
    if replay is not None:
        times, inputs = load_replay(replay, model.input_names)
        operator = _replayer(times, inputs)
        duration = float(times[-1])
    elif vehicle == "velocity":
        base = sc.operator

        def operator(t: float, x: FloatArray) -> FloatArray:
            return as_velocity_input(base(t, x), model)
    else:
        operator = sc.operator
    x0 = np.zeros(model.n_x)
    x0[:3] = start if start is not None else sc.start
    if flt.world.distance(x0[:3], 10.0) <= config.clearance_m:
        raise ValueError(
            f"scenario {name} starts at {list(x0[:3])}, within {config.clearance_m} m of an "
            f"obstacle of world {flt.world.name!r}"
        )
    dist = draw_disturbances(rng) if rng is not None else None

    # load every compiled kernel before the clock starts (numba loads each from its cache on
    # first use, tens of milliseconds apiece): the same flight once, untimed, with the same
    # disturbances (its own generator: the timed flight's draws stay as they are), and the
    # path-only prediction the fallback search uses
    def fly(gen: np.random.Generator | None) -> ClosedLoopRun:
        return run_closed_loop(
            flt,
            x0,
            operator,
            duration,
            control_dt_s=CONTROL_DT_S,
            plant=plant,
            filter_on=filter_kind != "none",
            sim=dist,
            rng=gen,
            policy=flight_policy(),  # fly's bounds
            estimator=(
                estimator_for(dist or SimConfig(), told_commands(estimate)) if estimate else None
            ),
            disturbance=default_disturbance(model, disturbance, estimate),
        )

    warm = warm_up(flt, plant) if isinstance(flt, SafetyFilter) else None
    fly(np.random.default_rng(0))
    model.predict_path(x0.copy(), model.hover_input(), 0.1, 0.025)
    t0 = time.perf_counter()
    run = fly(rng)
    wall_s = time.perf_counter() - t0
    if record is not None:
        save_replay(record, model.input_names, run.t[:-1], run.u_operator, duration)
    rho = config.clearance_m
    # distance from the centre to the offset surface (the virtual wall), negative past it
    gap = run.clearance + config.radius_m - rho
    du = run.u_safe - np.clip(run.u_operator, model.u_min, model.u_max)
    changed = np.any(run.u_safe != run.u_operator, axis=1)
    weight = model.default_weight()
    near = np.flatnonzero(gap <= 0.05)
    report: dict[str, object] = {
        "scenario": name,
        "figure": sc.figure,
        "world": flt.world.name,
        "vehicle": vehicle,
        "filter": filter_kind,
        "tau_s": config.tau_s,
        "seed": seed,
        "estimate": estimate,
        "disturbance": default_disturbance(model, disturbance, estimate) is not None,
        "radius_m": config.radius_m,
        "collided": bool(run.collided),
        "min_clearance_m": run.min_clearance_m,
        "overshoot_m": float(max(0.0, -float(np.min(gap)))),
        "override_fraction": float(np.mean(changed)),
        "mean_override": float(np.mean(np.sqrt(np.einsum("ij,jk,ik->i", du, weight, du)))),
        "approach_s": float(run.t[near[0]]) if len(near) else None,
        "duration_s": duration,
        "realtime_factor": duration / wall_s if wall_s > 0 else math.inf,
        "final_position_m": [float(v) for v in run.x[-1, :3]],
        # what the policy did with decisions it could not send as cleared
        "uncleared_fraction": float(
            np.mean([s in UNCLEARED for s in run.status]) if run.status else 0.0
        ),
        "hover_fraction": run.hover_ticks / max(1, len(run.reasons)),
        # how the sent input moved tick to tick, as fractions of each input's range (issue 17)
        "smoothness": dataclasses.asdict(run.smoothness(model.u_min, model.u_max)),
        "longest_hover_s": run.longest_hover_s,
        # loading every kernel the flight can reach, before it (groundstation.warmup)
        "warmup_s": warm.seconds if warm is not None else None,
        "warmup_cold": warm.cold if warm is not None else None,
    }
    return ScenarioRun(report, run, model, rho, flt.world, flt)


UNCLEARED = ("infeasible", "unresolved", "nonfinite", "error")


def format_report(r: dict[str, object]) -> str:
    approach = r["approach_s"]
    return (
        f"{r['scenario']} ({r['figure']}), filter {r['filter']}, tau {r['tau_s']} s: "
        f"{'COLLIDED' if r['collided'] else 'no collision'}; "
        f"min clearance {r['min_clearance_m']:.3f} m, overshoot {r['overshoot_m']:.3f} m, "
        f"input changed on {100 * float(r['override_fraction']):.0f} % of ticks "  # type: ignore[arg-type]
        f"(mean override {r['mean_override']:.3f}), "
        f"approach {'never' if approach is None else f'{approach:.2f} s'}, "
        f"largest input step {100 * r['smoothness']['max_step']:.0f} % of its range "  # type: ignore[index]
        f"({r['smoothness']['jumps_over_half']} jumps over half), "  # type: ignore[index]
        f"{r['duration_s']} s flown at {r['realtime_factor']:.0f}x real time"
    )


def _disturbance(seen: np.ndarray | None, i: int) -> list[float] | None:
    """The disturbance the filter predicted with on tick i (None: none)."""
    if seen is None or not np.all(np.isfinite(seen[i])):
        return None
    return [float(v) for v in seen[i]]


def write_log(sr: ScenarioRun, path: str | Path, name: str, what: str = "scenario") -> Path:
    """The scenario's flight as an MCAP log, the same channels `groundstation fly` records
    (its ticks are simulated time: written after the flight); what and name say what flew it
    (the log's vehicle: "scenario wall", "campaign lab seed 7"). The heading is the one the
    filter was given (the estimate's: the scenarios never yaw, so within rounding of 0)."""
    from logs.foxglove import frame_transform, vehicle_scene
    from logs.recorder import FlightRecorder, filter_table

    r = sr.run
    flt = sr.filter
    rec = FlightRecorder(
        path,
        metadata={
            "config": {"vehicle": f"{what} {name}", "world": sr.world.name},
            **({"filter": filter_table(flt)} if flt is not None else {}),
        },
        world_name=sr.world.name,
        world_triangles=sr.world.triangles,
        queue_max=10_000_000,  # written after the flight: nothing may be dropped
    )
    rec.open()
    radius = sr.clearance_m
    span = np.asarray(sr.model.u_max) - np.asarray(sr.model.u_min)
    seen = r.x_seen if r.x_seen is not None else r.x[:-1]
    headings = r.heading_seen if r.heading_seen is not None else np.zeros(len(r.status))
    for i, status in enumerate(r.status):
        t = float(r.t[i])
        u_op, u_sent = r.u_operator[i], r.u_safe[i]
        over = float(np.max(np.abs(u_sent - u_op) / span))
        filtered = status in ("free", "constrained", "infeasible", "unresolved", "nonfinite")
        rec.record(
            "/operator",
            t,
            {"t_s": t, "u": u_op, "sticks": None, "yaw_rate_rad_s": 0.0, "input_age_s": 0.0},
        )
        rec.record(
            "/command",
            t,
            {
                "t_s": t,
                "action": "send",
                "u": u_sent,
                "reason": r.reasons[i] if r.reasons else status,
                "override": over,
                "avoidance": status != "off",
            },
        )
        rec.record(
            "/decision",
            t,
            {
                "t_s": t,
                "status": status if filtered else None,
                "u_operator": u_op,
                "u_safe": u_sent if filtered else None,
                "n_constraints": None,
                "filter_ms": 0.0,
                "heading_rad": float(headings[i]),
                "disturbance_m_s2": _disturbance(r.disturbance_seen, i),
            },
        )
        rec.record(
            "/state",
            t,
            {
                "t_s": t,
                "x": seen[i],
                "yaw_rad": float(headings[i]),
                "position_sd_m": [0.0, 0.0, 0.0],
                "position_age_s": 0.0,
                "velocity_age_s": 0.0,
                "clearance_m": float(r.clearance[i]),
            },
        )
        rec.record("/tf", t, frame_transform(t, r.x[i, :3], None))
        if i % 5 == 0:
            rec.record("/scene", t, vehicle_scene(t, r.x[i, :3], radius, None, None))
    rec.record("/summary", float(r.t[-1]), {"finished": what, **sr.report})
    rec.close()
    assert rec.path is not None
    return rec.path
