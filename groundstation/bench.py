"""`groundstation bench`: time the filter on states that trigger constraints, and the solver
against generic QP solvers on the same constraint sets."""

from __future__ import annotations

import gc
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from avoidance import (
    ArDroneModel,
    Decision,
    FilterStatus,
    SafetyFilter,
    VehicleModel,
    World,
    lab,
    linear_ardrone_model,
)
from avoidance.qp import MinNormSolver, box_constraints, solve_du
from avoidance.scenes import indoor_scene
from groundstation.closedloop import run_closed_loop
from groundstation.fly import PRECISE_WAKE_S, rehearsal_lead
from groundstation.scenarios import SCENARIOS, run_scenario
from groundstation.warmup import warm_up

Sample = tuple[np.ndarray, np.ndarray, float]  # state, operator input, heading


@dataclass(frozen=True)
class CaseResult:
    name: str
    model: str
    triangles: int
    calls: int
    median_s: float
    p99_s: float
    max_s: float
    iterations: float
    max_iterations: int
    statuses: dict[str, int]


def _flights(
    flt: SafetyFilter,
    starts: list[list[float]],
    inputs: list[list[float]],
    seconds: float,
    every_tick: bool = False,
) -> list[Sample]:
    """Closed-loop flights with the operator holding full-stick inputs into the obstacles;
    the ticks at which the filter changed the input are the benchmark's samples (every_tick:
    all ticks, in the order flown)."""
    samples: list[Sample] = []
    for p0 in starts:
        for u in inputs:
            x0 = np.zeros(flt.model.n_x)
            x0[:3] = p0
            run = run_closed_loop(flt, x0, _constant(np.array(u)), seconds)
            for i, st in enumerate(run.status):
                if every_tick or st != FilterStatus.FREE.value:
                    samples.append((run.x[i], run.u_operator[i], 0.0))
    return samples


def _constant(u: np.ndarray) -> Callable[[float, np.ndarray], np.ndarray]:
    return lambda _t, _x: u


def _adversarial_inputs(model: VehicleModel) -> list[list[float]]:
    hi = model.u_max
    out = []
    for vz in (-hi[0], 0.0, hi[0]):
        for roll in (-hi[1], 0.0, hi[1]):
            for pitch in (-hi[2], hi[2]):
                out.append([vz, roll, pitch])
    return out


def _random_states(flt: SafetyFilter, n: int, rng: np.random.Generator) -> list[Sample]:
    """Random positions in free space, velocities up to 1.5 m/s, random inputs and headings,
    kept where the operator's own path collides (a harsher mix than real flights)."""
    m, w = flt.model, flt.world
    lo, hi = w.bounds()
    out: list[Sample] = []
    while len(out) < n:
        x = np.zeros(m.n_x)
        x[:3] = rng.uniform(lo + 0.05, hi - 0.05)
        if w.distance(x[:3]) <= flt.config.clearance_m:
            continue
        x[3:6] = rng.uniform(-1.5, 1.5, 3) * [1, 1, 0.4]
        if m.n_x == 12:
            x[6:8] = rng.uniform(-0.15, 0.15, 2)
        u = rng.uniform(m.u_min, m.u_max)
        psi = float(rng.uniform(-np.pi, np.pi))
        if w.first_contact(flt.predict(x, u, psi).positions, flt.config.clearance_m) is not None:
            out.append((x, u, psi))
    return out


def _time_calls(
    flt: SafetyFilter,
    samples: list[Sample],
    calls: int,
    name: str,
    decisions: list[Decision] | None = None,
    reset_each: bool = True,
    spacing_s: float = 0.0,
    twin: SafetyFilter | None = None,
) -> CaseResult:
    """Time `calls` filter calls on samples (cycled), after `fly`'s warm-up (every kernel a
    flight can reach: groundstation.warmup) and 50 untimed calls. spacing_s: idle that long
    before each (as a loop's tick does); twin: with it, `fly`'s rehearsal in that idle time
    (FlyConfig.rehearse: a second filter called on the previous sample, given
    fly.rehearsal_lead before the precise wake, PRECISE_WAKE_S before the call)."""
    # (the 50 calls alone left kernels to load in the timed calls: a recorded ArduCopter
    # flight's first family search at tick 288 loaded two from the cache, 30 ms, as its max_s)
    warm_up(flt)
    if twin is not None:
        warm_up(twin)
    for x, u, psi in samples[: min(50, len(samples))]:  # the processor's caches
        flt(x, u, psi)
    flt.reset()
    times = np.empty(calls)
    iters = np.empty(calls, dtype=np.int64)
    statuses: dict[str, int] = {}
    rehearsals_ms: list[float] = []
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for i in range(calls):
            x, u, psi = samples[i % len(samples)]
            if reset_each:  # each sample stands alone: no warm start from an unrelated state
                flt.reset()
            if spacing_s:  # idle between calls, as a control loop's tick does
                due = time.perf_counter() + spacing_s
                if twin is not None and i > 0:
                    lead = rehearsal_lead(rehearsals_ms)
                    time.sleep(max(0.0, spacing_s - PRECISE_WAKE_S - lead))
                    if reset_each:
                        twin.reset()
                    t_r = time.perf_counter()
                    twin(*samples[(i - 1) % len(samples)])
                    rehearsals_ms.append(1e3 * (time.perf_counter() - t_r))
                rest = due - time.perf_counter()
                if rest > 0.0:
                    time.sleep(rest)
            t0 = time.perf_counter_ns()
            d = flt(x, u, psi)
            times[i] = (time.perf_counter_ns() - t0) * 1e-9
            iters[i] = d.iterations
            statuses[d.status.value] = statuses.get(d.status.value, 0) + 1
            if decisions is not None and i < len(samples):
                decisions.append(d)
    finally:
        if gc_was:
            gc.enable()
    return CaseResult(
        name,
        flt.model.name,
        len(flt.world),
        calls,
        float(np.median(times)),
        float(np.percentile(times, 99)),
        float(times.max()),
        float(iters.mean()),
        int(iters.max()),
        statuses,
    )


def _constraint_sets(
    flt: SafetyFilter, decisions: list[Decision]
) -> list[tuple[np.ndarray, np.ndarray]]:
    """The final (A, b) of each feasible constrained decision, the input bounds included."""
    m = flt.model
    sets = []
    for d in decisions:
        if d.status is not FilterStatus.CONSTRAINED or d.searched:
            continue
        u0 = np.clip(d.u_operator, m.u_min, m.u_max)
        ab, bb = box_constraints(m.u_min - u0, m.u_max - u0)
        a = np.vstack([ab] + [c.a[None, :] for c in d.constraints])
        b = np.concatenate([bb, [c.b for c in d.constraints]])
        sets.append((a, b))
    return sets


def _native_peer(name: str, weight: np.ndarray):  # type: ignore[no-untyped-def]
    """The solver's own Python entry point, without qpsolvers' conversions (None if absent)."""
    m = len(weight)
    if name == "quadprog":
        import quadprog

        def qp_solve(a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
            try:
                return np.asarray(quadprog.solve_qp(weight, np.zeros(m), a.T.copy(), b, 0)[0])
            except ValueError:
                return None

        return qp_solve
    if name == "daqp":
        import daqp

        def dq_solve(a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
            k = len(b)
            x, _, flag, _ = daqp.solve(
                weight,
                np.zeros(m),
                np.ascontiguousarray(a),
                np.full(k, 1e30),
                np.ascontiguousarray(b),
                np.zeros(k, dtype=np.intc),
            )
            return None if flag < 0 else np.asarray(x)

        return dq_solve
    return None


def _peers(
    weight: np.ndarray, sets: list[tuple[np.ndarray, np.ndarray]], repeat: int
) -> list[dict[str, object]]:
    """Each installed generic solver against ours on the same problems, at two levels: the
    call a user makes (qpsolvers.solve_qp against MinNormSolver.solve) and the solvers' own
    entry points (quadprog.solve_qp, daqp.solve against our compiled kernel)."""
    try:
        import qpsolvers
    except ImportError:
        return []
    ours = MinNormSolver(weight)
    tz = ours.transform
    for a, b in sets[:20]:
        ours.solve(a, b)

    def timed(fn: object) -> tuple[float, list[np.ndarray | None]]:
        out: list[np.ndarray | None] = []
        ts = []
        for _ in range(repeat):
            for a, b in sets:
                t0 = time.perf_counter_ns()
                out.append(fn(a, b))  # type: ignore[operator]
                ts.append((time.perf_counter_ns() - t0) * 1e-9)
        return float(np.median(ts)), out

    def ours_kernel(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.asarray(solve_du(a, b, np.zeros(len(b)), tz, 0.0)[0])

    ours_median, ours_out = timed(lambda a, b: ours.solve(a, b).du)
    kernel_median, _ = timed(ours_kernel)
    results: list[dict[str, object]] = []
    q = np.zeros(len(weight))
    for name in ("quadprog", "daqp", "osqp"):
        if name not in qpsolvers.available_solvers:
            continue
        kwargs = {"eps_abs": 1e-9, "eps_rel": 1e-9} if name == "osqp" else {}

        def solve(
            a: np.ndarray, b: np.ndarray, name: str = name, kw: dict[str, float] = kwargs
        ) -> np.ndarray | None:
            return qpsolvers.solve_qp(weight, q, -a, -b, solver=name, **kw)  # type: ignore[arg-type]

        peer_median, peer_out = timed(solve)
        diffs = [
            float(np.max(np.abs(p - o)))
            for p, o in zip(peer_out, ours_out, strict=True)
            if p is not None and o is not None
        ]
        row: dict[str, object] = {
            "solver": name,
            "median_s": peer_median,
            "ours_median_s": ours_median,
            "ratio": peer_median / ours_median,
            "problems": len(sets),
            "max_abs_diff": max(diffs) if diffs else None,
        }
        native = _native_peer(name, weight)
        if native is not None:
            native_median, _ = timed(native)
            row.update(
                {
                    "native_median_s": native_median,
                    "ours_kernel_median_s": kernel_median,
                    "native_ratio": native_median / kernel_median,
                }
            )
        results.append(row)
    return results


def run_bench(quick: bool = False, seed: int = 0) -> dict[str, object]:
    """All cases and peers; `quick` uses fewer calls (for tests), not other problems."""
    rng = np.random.default_rng(seed)
    calls = 300 if quick else 3000
    world_lab = lab()
    ardrone = ArDroneModel()
    cases: list[CaseResult] = []
    decisions: list[Decision] = []

    starts = [[-2.0, 0.0, 1.2], [-2.0, 1.2, 0.6], [0.0, -1.0, 1.8], [2.0, 1.0, 1.0]]
    flight_s = 2.0 if quick else 4.0
    flt_nl = SafetyFilter(ardrone, world_lab)
    lab_samples = _flights(
        flt_nl, starts[:2] if quick else starts, _adversarial_inputs(ardrone), flight_s
    )
    cases.append(_time_calls(flt_nl, lab_samples, calls, "lab-ardrone", decisions))
    # the same calls through the Python loop (the reference of avoidance.fastloop)
    flt_py = SafetyFilter(ardrone, world_lab, compiled=False)
    cases.append(_time_calls(flt_py, lab_samples, calls, "lab-ardrone-python-loop"))

    flt_lin = SafetyFilter(linear_ardrone_model(), world_lab)
    lin_samples = [(x, u, h) for x, u, h in lab_samples]
    cases.append(_time_calls(flt_lin, lin_samples, calls, "lab-ardrone-linear"))
    # the same calls 20 ms apart, as a 50 Hz loop makes them: the caches go cold in between
    cases.append(_time_calls(flt_nl, lab_samples, 300, "lab-ardrone-spaced-20ms", spacing_s=0.02))
    # and with fly's rehearsal in each idle time: a twin filter called on the call before
    twin = SafetyFilter(ardrone, world_lab, flt_nl.config, flt_nl.compiled)
    cases.append(
        _time_calls(
            flt_nl, lab_samples, 300, "lab-ardrone-spaced-20ms-rehearsed", spacing_s=0.02, twin=twin
        )
    )

    cases.append(
        _time_calls(
            flt_nl,
            _random_states(flt_nl, 300 if quick else 1000, rng),
            calls,
            "lab-ardrone-random-states",
        )
    )

    t0 = time.perf_counter()
    mesh: World = indoor_scene(seed)
    build_s = time.perf_counter() - t0
    flt_mesh = SafetyFilter(ardrone, mesh)
    mesh_starts = [[2.0, 2.0, 1.5], [6.0, 4.0, 1.2], [9.0, 6.0, 1.0], [3.0, 6.0, 2.0]]
    mesh_samples = _flights(
        flt_mesh, mesh_starts[:2] if quick else mesh_starts, _adversarial_inputs(ardrone), flight_s
    )
    cases.append(_time_calls(flt_mesh, mesh_samples, calls, "indoor-mesh-ardrone"))

    cases.extend(_large_geometry(quick, calls))

    peers = _peers(
        flt_nl.solver.weight, _constraint_sets(flt_nl, decisions), repeat=1 if quick else 5
    )
    by_name = {c.name: c for c in cases}
    result: dict[str, object] = {
        "cases": [c.__dict__ for c in cases],
        "compiled_speedup": by_name["lab-ardrone-python-loop"].median_s
        / by_name["lab-ardrone"].median_s,
        "peers": peers,
        "scenarios": _scenario_speeds(),
        "estimator": _estimator_speeds(300 if quick else 3000, rng),
        "mesh_build_s": build_s,
        "targets": dict(TARGETS),
        "quick": quick,
    }
    result["target_results"] = check_targets(result)
    return result


# the bench's targets on a 2-core machine (README, `groundstation bench`): a case's p99 or
# slowest call (CASE_p99_s, CASE_max_s, seconds, at most), and the slowest scenario's real-time
# factor (at least)
TARGETS: dict[str, float] = {
    "lab-ardrone_p99_s": 1e-3,
    "indoor-mesh-ardrone_p99_s": 2e-3,
    # every call, the fallback search included (issue 11)
    "lab-ardrone-random-states_p99_s": 1e-3,
    "lab-ardrone-random-states_max_s": 2e-3,
    # large geometry and a long horizon (issues 12 point 5, 14)
    "apex-30-velocity-7_p99_s": 1e-3,
    "apex-30-velocity-7-flown_p99_s": 1e-3,
    "apex-30-arducopter_p99_s": 1e-3,
    "apex-30-arducopter-first-interval_p99_s": 1e-3,
    "apex-30-arducopter-clearance-2_p99_s": 1e-3,
    "scenario_realtime_factor": 100.0,
}
# a case's figure a target names, by the target's suffix
_CASE_FIGURES = {"_p99_s": "p99_s", "_max_s": "max_s"}


def check_targets(result: dict[str, object]) -> list[dict[str, object]]:
    """Each of result["targets"] against what was measured: {target, value, measured, met,
    what}, where `what` names the figure (a case's p99 or slowest call, in seconds; the
    slowest scenario's real-time factor). A target whose case is missing from the result is
    measured None and not met."""
    cases = {c["name"]: c for c in result["cases"]}  # type: ignore[attr-defined]
    out: list[dict[str, object]] = []
    for name, value in result["targets"].items():  # type: ignore[attr-defined]
        measured: float | None = None
        if name == "scenario_realtime_factor":
            speeds: dict[str, float] = result["scenarios"]  # type: ignore[assignment]
            slowest = min(speeds, key=lambda k: speeds[k]) if speeds else None
            measured = speeds[slowest] if slowest is not None else None
            what = f"the slowest scenario, {slowest}: at least"
            met = measured is not None and measured >= value
        else:
            suffix = next(s for s in _CASE_FIGURES if name.endswith(s))
            case = name.removesuffix(suffix)
            figure = _CASE_FIGURES[suffix]
            if case in cases:
                measured = float(cases[case][figure])
            what = f"{case}'s {figure.removesuffix('_s')}: at most"
            met = measured is not None and measured <= value
        out.append({"target": name, "value": value, "measured": measured, "met": met, "what": what})
    return out


def _large_geometry(quick: bool, calls: int) -> list[CaseResult]:
    """The velocity vehicle at 7 m/s full stick over a 3.5 s horizon in the 37 m walls of
    `apex-30` (the fence the real autopilot flew, issue 12): closed-loop flights from inside
    the wedge with every full-stick combination held, the constrained ticks timed as the other
    cases (`apex-30-velocity-7`, each call from a reset filter), and the ticks of the same
    flights, every one, in the order flown (the first `calls` of them), the warm start and the
    easing carried from call to call as in a flight (`apex-30-velocity-7-flown`)."""
    from avoidance import FilterConfig, VelocityModel
    from avoidance.models import VelocityParams
    from groundstation.worlds import load_world

    model = VelocityModel(VelocityParams(max_speed_xy_m_s=7.0))
    flt = SafetyFilter(model, load_world("apex-30"), FilterConfig(tau_s=3.5))
    starts = [[0.0, 10.0, 2.0], [3.0, 5.0, 2.0], [-2.0, 18.0, 3.0]]
    inputs = [
        [vx, vy, 0.0]
        for vx in (-7.0, 0.0, 7.0)
        for vy in (-7.0, 0.0, 7.0)
        if (vx, vy) != (0.0, 0.0)
    ]
    flights = (starts[:1] if quick else starts, inputs, 4.0 if quick else 8.0)
    reset = _time_calls(flt, _flights(flt, *flights), calls, "apex-30-velocity-7")
    ticks = _flights(flt, *flights, every_tick=True)
    flown = _time_calls(flt, ticks, calls, "apex-30-velocity-7-flown", reset_each=False)
    # the ArduCopter flights' ticks through the model a `mavlink:` vehicle gets (ArduCopter's
    # shaping of its acceleration limit: groundstation.vehicles.MAVLINK_PROFILE)
    from groundstation.vehicles import MAVLINK_PROFILE

    model = VelocityModel(replace(MAVLINK_PROFILE, max_speed_xy_m_s=7.0))
    flt = SafetyFilter(model, load_world("apex-30"), FilterConfig(tau_s=3.5))
    real_ticks = arducopter_ticks()  # every one, --quick too: its slowest come late (at the apex)
    real = _time_calls(flt, real_ticks, len(real_ticks), "apex-30-arducopter", reset_each=False)
    # the same flight flown with the scaled start's first interval (113cb05), which comes
    # nearer the apex and searches more there: its states, not the older flight's
    near_ticks = arducopter_ticks(ARDUCOPTER_TICKS_FIRST_INTERVAL)
    near = _time_calls(
        flt, near_ticks, len(near_ticks), "apex-30-arducopter-first-interval", reset_each=False
    )
    # the 2 m clearance over tau 1.25 s (the README's trial row): the query boxes of 2 m
    # spanned thousands of the fence's 0.25 m grid cells
    wide = SafetyFilter(
        model,
        load_world("apex-30"),
        FilterConfig(tau_s=1.25, margin_m=2.0 - FilterConfig().radius_m),
    )
    wide_ticks = arducopter_ticks(ARDUCOPTER_TICKS_WIDE)
    real_wide = _time_calls(
        wide, wide_ticks, len(wide_ticks), "apex-30-arducopter-clearance-2", reset_each=False
    )
    return [reset, flown, real, near, real_wide]


# one flight of real ArduCopter SITL (ArduPilot 90700977, `--model +`): `groundstation fly
# --vehicle "mavlink:tcp:127.0.0.1:5760?speed=7" --world apex-30 --input script://forward
# --tau 3.5 --duration 25 --log DIR`, 2026-12-23; the states it reported and the inputs, every
# tick whose filter was called (logs.replay.tick_inputs), saved with numpy.savez_compressed
ARDUCOPTER_TICKS = Path(__file__).parent / "benchdata" / "apex-30-arducopter-7ms.npz"
# the same command flown with the scaled start's first interval (be8f1e6's decisions: it
# parks 0.17 m from the apex's clearance where the older flight parked 0.29 m), 2026-12-24
ARDUCOPTER_TICKS_FIRST_INTERVAL = (
    Path(__file__).parent / "benchdata" / "apex-30-arducopter-7ms-first-interval.npz"
)
# and `groundstation trial --arducopter --speed 7 --clearance 2` (tau 1.25 s, 30 s, the
# filter's calls after warm-up), 2026-12-24: a decision p99 of 3.2 ms live, 1.8 ms replayed
ARDUCOPTER_TICKS_WIDE = (
    Path(__file__).parent / "benchdata" / "apex-30-arducopter-7ms-clearance-2.npz"
)


def arducopter_ticks(path: Path = ARDUCOPTER_TICKS) -> list[Sample]:
    """The filter's calls of a real ArduCopter's flight at 7 m/s into `apex-30`'s apex
    (ARDUCOPTER_TICKS: over a 3.5 s horizon; ARDUCOPTER_TICKS_WIDE: tau 1.25 s and a 2 m
    clearance), in the order flown: the states whose decisions were slower live than the
    simulated vehicle's (issue 14), for the bench's `apex-30-arducopter` cases (the warm
    start and the easing carried as in the flight)."""
    with np.load(path) as data:
        states, inputs, headings = data["states"], data["inputs"], data["headings"]
    return [(states[i], inputs[i], float(headings[i])) for i in range(len(headings))]


def _estimator_speeds(n: int, rng: np.random.Generator) -> dict[str, float]:
    """Median seconds of one tick's state estimation, as the campaign and `fly` do it: a pose
    sample fused (position and velocity; for the AR.Drone's 12 states its attitude too) and
    the estimate predicted to the tick; and the same through filterpy's 9-state
    KalmanFilter (the textbook form this estimator's per-axis filter replaces)."""
    from filterpy.common import Q_continuous_white_noise
    from filterpy.kalman import KalmanFilter

    from estimation import StateAssembler, quaternion_from

    dt = 0.02
    ps = rng.normal(0.0, 0.01, (n, 3)) + np.linspace(0.0, 2.0, n)[:, None]
    vs = rng.normal(0.0, 0.1, (n, 3))
    out: dict[str, float] = {}
    for n_x in (6, 12):
        a = StateAssembler(n_x)
        times = []
        for i in range(n):
            t0 = time.perf_counter()
            a.add(i * dt, ps[i], vs[i])
            if n_x == 12:
                a.add_attitude(i * dt, quaternion_from(np.zeros(3), 0.1))
            a.estimate(i * dt + 0.01)
            times.append(time.perf_counter() - t0)
        out[f"assembler_{n_x}_median_s"] = float(np.median(times))
    i3 = np.eye(3)
    kf = KalmanFilter(dim_x=9, dim_z=6)
    kf.P *= 1.0
    h = np.hstack([np.eye(6), np.zeros((6, 3))])
    r = np.diag([1e-4] * 3 + [1e-2] * 3)
    times = []
    for i in range(n):
        t0 = time.perf_counter()
        f1 = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
        kf.predict(F=np.kron(f1, i3), Q=np.kron(Q_continuous_white_noise(3, dt, 3.0), i3))
        kf.update(np.concatenate([ps[i], vs[i]]), R=r, H=h)
        f2 = np.kron(np.array([[1.0, 0.01, 5e-5], [0.0, 1.0, 0.01], [0.0, 0.0, 1.0]]), i3)
        _ = f2 @ kf.x, f2 @ kf.P @ f2.T
        times.append(time.perf_counter() - t0)
    out["filterpy_9_state_median_s"] = float(np.median(times))
    return out


def _scenario_speeds() -> dict[str, float]:
    """The real-time factor of each thesis scenario flown as `groundstation scenario NAME`
    flies it (the AR.Drone, the project's filter; the report's own measurement, a second
    flight after an untimed one)."""
    out: dict[str, float] = {}
    for name in SCENARIOS:
        if name == "replay":  # needs a recording
            continue
        out[name] = float(run_scenario(name)["realtime_factor"])  # type: ignore[arg-type]
    return out


def _target_line(r: dict[str, Any]) -> str:
    """One checked target as the table shows it: seconds in ms, a factor as it is."""
    seconds = str(r["target"]).endswith("_s")
    scale, unit = (1e3, " ms") if seconds else (1.0, "x")
    m = r["measured"]
    shown = "not measured" if m is None else f"{m * scale:.3f}{unit}"
    return f"{r['target']}: {shown}, target {r['value'] * scale:g}{unit} ({r['what']})"


def format_table(result: dict[str, object]) -> str:
    lines = [
        f"{'case':28s} {'model':15s} {'tris':>7s} {'median ms':>10s} {'p99 ms':>8s} "
        f"{'iters':>6s}  statuses"
    ]
    for c in result["cases"]:  # type: ignore[attr-defined]
        lines.append(
            f"{c['name']:28s} {c['model']:15s} {c['triangles']:7d} {c['median_s'] * 1e3:10.3f} "
            f"{c['p99_s'] * 1e3:8.3f} {c['iterations']:6.2f}  {c['statuses']}"
        )
    lines.append(f"compiled loop: {result['compiled_speedup']:.1f}x the Python loop (lab-ardrone)")
    speeds = result["scenarios"]
    lines.append(
        "scenarios (x real time): " + ", ".join(f"{k} {v:.0f}" for k, v in speeds.items())  # type: ignore[attr-defined]
    )
    est = result["estimator"]
    lines.append(
        "state estimation a tick (us): "
        + ", ".join(f"{k.removesuffix('_median_s')} {v * 1e6:.1f}" for k, v in est.items())  # type: ignore[attr-defined]
    )
    checked: list[dict[str, Any]] = result.get("target_results", [])  # type: ignore[assignment]
    if checked:
        missed = [r for r in checked if not r["met"]]
        lines.append(f"targets met: {len(checked) - len(missed)} of {len(checked)}")
        lines.extend(f"  missed {_target_line(r)}" for r in missed)
    peers = result["peers"]
    if peers:
        lines.append("")
        lines.append(
            f"{'peer solver':12s} {'median us':>10s} {'ours us':>8s} {'ratio':>6s}"
            f" {'native us':>10s} {'kernel us':>10s} {'ratio':>6s}"
        )
        for p in peers:  # type: ignore[attr-defined]
            native = (
                f" {p['native_median_s'] * 1e6:10.1f} {p['ours_kernel_median_s'] * 1e6:10.1f}"
                f" {p['native_ratio']:6.1f}"
                if "native_median_s" in p
                else ""
            )
            lines.append(
                f"{p['solver']:12s} {p['median_s'] * 1e6:10.1f} "
                f"{p['ours_median_s'] * 1e6:8.1f} {p['ratio']:6.1f}{native}"
            )
    return "\n".join(lines)
