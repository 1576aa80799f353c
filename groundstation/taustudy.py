"""`groundstation tau-study`: the time-horizon study of section 4.7 (Fig. 4.7).

The straight approach at the far wall (the `tau-wall` scenario: full pitch from 5 m away) at
tau = 0.75, 1.25 and 1.75 s, once with the thesis's own options (`FilterConfig.thesis()`:
position constraints at tau only, first and last point, offset faces, bounds after the solve)
and once with the project's (`FilterConfig()`), each run classified as the thesis does:
under-damped (it overshoots the virtual wall by more than 1 cm), critically damped (no
overshoot, and the fastest approach of the three), over-damped (no overshoot, but more than
1.25 times slower to come within 5 cm of the wall than the fastest).

Conditions: the thesis flew with a saturation of 0.85 rad (Fig. 4.8) and does not give its
identified gains; the vehicle here is the AR.Drone model with that saturation and a drag of
2 1/s, the model exact (the thesis's experiment isolates the horizon). With the default drag
of 0.5 1/s the thesis's options overshoot at all three horizons by 7-10 cm, because the path
may dip past the wall between now and tau while the first-and-last-point test looks only at
the ends, and the vehicle then coasts.

`--vehicle velocity` flies the same approach with the vehicle flown by velocity setpoints (the
velocity model as it is, full forward speed); `--world W` in another world, from the same start
(which must be in its free space), the overshoot and the approach then measured against
whatever obstacle the vehicle is flown at.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from avoidance import (
    ArDroneModel,
    ArDroneParams,
    FilterConfig,
    SafetyFilter,
    VehicleModel,
    VelocityModel,
    World,
    lab,
)
from groundstation.closedloop import run_closed_loop

TAUS = (0.75, 1.25, 1.75)
K_DRAG = 2.0
MAX_TILT_RAD = 0.85
START_M = (-2.0, 0.0, 1.2)
WALL_X_M = 3.0
OVERSHOOT_M = 0.01
SLOW_RATIO = 1.25
DURATION_S = 9.0


@dataclass(frozen=True)
class HorizonRun:
    options: str
    tau_s: float
    overshoot_m: float
    approach_s: float | None
    t: np.ndarray
    x: np.ndarray  # the centre's x over time, m
    virtual_wall_x_m: float


def study_world() -> World:
    """The lab without the bump and the post: the far wall alone ahead of the start."""
    return lab(bump=False, protrusion=False)


def _vehicle(vehicle: str) -> tuple[VehicleModel, np.ndarray]:
    """The model (the plant too: exact) and the operator's full-forward stick."""
    if vehicle == "ardrone":
        params = ArDroneParams(k_drag=K_DRAG, max_tilt_rad=MAX_TILT_RAD)
        return ArDroneModel(params), np.array([0.0, 0.0, params.max_tilt_rad])
    if vehicle == "velocity":
        model = VelocityModel()
        return model, np.array([model.u_max[0], 0.0, 0.0])
    raise ValueError(f"unknown vehicle {vehicle!r}; known: ardrone, velocity")


def _fly(options: str, tau: float, vehicle: str, world: World) -> HorizonRun:
    model, stick = _vehicle(vehicle)
    config = FilterConfig.thesis(tau_s=tau) if options == "thesis" else FilterConfig(tau_s=tau)
    flt = SafetyFilter(model, world, config)
    x0 = np.zeros(model.n_x)
    x0[:3] = START_M
    run = run_closed_loop(flt, x0, lambda _t, _x: stick, DURATION_S)
    gap = run.clearance + config.radius_m - config.clearance_m
    near = np.flatnonzero(gap <= 0.05)
    return HorizonRun(
        options,
        tau,
        float(max(0.0, -float(np.min(gap)))),
        float(run.t[near[0]]) if len(near) else None,
        run.t,
        run.x[:, 0],
        WALL_X_M - config.clearance_m,
    )


def classify(runs: list[HorizonRun]) -> list[str]:
    """The thesis's words for each run of one set of options (see the module docstring)."""
    clean = [r.approach_s for r in runs if r.overshoot_m <= OVERSHOOT_M and r.approach_s]
    fastest = min(clean) if clean else None
    out = []
    for r in runs:
        if r.overshoot_m > OVERSHOOT_M:
            out.append("under-damped")
        elif r.approach_s is None or fastest is None or r.approach_s > SLOW_RATIO * fastest:
            out.append("over-damped")
        else:
            out.append("critically damped")
    return out


def run_study(
    vehicle: str = "ardrone", world: World | None = None
) -> tuple[dict[str, object], list[HorizonRun]]:
    """The table (JSON-ready) and the runs (for the figure); world None: study_world().
    Raises ValueError for an unknown vehicle or a start inside the clearance of world."""
    _vehicle(vehicle)
    w = world if world is not None else study_world()
    clearance = FilterConfig().clearance_m
    if w.distance(np.array(START_M), 10.0) <= clearance:
        raise ValueError(
            f"the study starts at {list(START_M)}, within {clearance} m of an obstacle of "
            f"world {w.name!r}"
        )
    runs: list[HorizonRun] = []
    rows = []
    for options in ("thesis", "best"):
        group = [_fly(options, tau, vehicle, w) for tau in TAUS]
        for r, regime in zip(group, classify(group), strict=True):
            rows.append(
                {
                    "options": options,
                    "tau_s": r.tau_s,
                    "overshoot_m": r.overshoot_m,
                    "approach_s": r.approach_s,
                    "regime": regime,
                }
            )
        runs.extend(group)
    conditions: dict[str, object] = {"vehicle": vehicle, "world": w.name, "start_m": list(START_M)}
    if vehicle == "ardrone":
        conditions.update({"k_drag": K_DRAG, "max_tilt_rad": MAX_TILT_RAD})
    if world is None:
        conditions["wall_x_m"] = WALL_X_M
    result: dict[str, object] = {
        "study": "tau",
        "figure": "Fig. 4.7",
        "conditions": conditions,
        "runs": rows,
    }
    return result, runs


def format_table(result: dict[str, object]) -> str:
    lines = ["options  tau (s)  overshoot (m)  approach (s)  regime"]
    for r in result["runs"]:  # type: ignore[attr-defined]
        approach = "never" if r["approach_s"] is None else f"{r['approach_s']:.2f}"
        lines.append(
            f"{r['options']:<8} {r['tau_s']:>7.2f}  {r['overshoot_m']:>13.3f}  {approach:>12}  "
            f"{r['regime']}"
        )
    return "\n".join(lines)


def plot_study(runs: list[HorizonRun], path: str | Path, walls: bool = True) -> Path:
    """Fig. 4.7: the position over time for each horizon, thesis options and ours; walls:
    draw the study world's far wall and its virtual wall (False for another world)."""
    from groundstation.plots import _pyplot

    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, options in zip(axes, ("thesis", "best"), strict=True):
        for r in runs:
            if r.options == options:
                ax.plot(r.t, r.x, label=f"tau = {r.tau_s} s")
        if walls:
            wall = next(r.virtual_wall_x_m for r in runs)
            ax.axhline(wall, color="tab:orange", linestyle="--", label="virtual wall")
            ax.axhline(WALL_X_M, color="black", label="wall")
        ax.set_title("thesis options" if options == "thesis" else "this project's options")
        ax.set_xlabel("time (s)")
        ax.legend(loc="lower right", fontsize="small")
    axes[0].set_ylabel("x (m)")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
