"""Figures (matplotlib, the `plot` extra): a scenario as the thesis's Fig. 4.9 shows one."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from groundstation.scenarios import ScenarioRun


class PlotUnavailable(RuntimeError):
    """matplotlib is not installed."""


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise PlotUnavailable(
            "--plot needs matplotlib: pip install 'groundstation[plot]' (or '.[plot]')"
        ) from None
    return plt


def plot_scenario(sr: ScenarioRun, path: str | Path) -> Path:
    """One panel per input (the operator's, the filtered one, the saturation limits), then the
    position over time, then the distance to the nearest obstacle against the real wall (the
    vehicle's radius: touching) and the offset wall (radius plus margin), then how far each
    sent input moved from tick to tick (as a fraction of its range: issue 17's smoothness)."""
    plt = _pyplot()
    run, model, r = sr.run, sr.model, sr.report
    t = run.t[:-1]
    n_u = model.n_u
    fig, axes = plt.subplots(n_u + 3, 1, figsize=(8, 2.0 * (n_u + 3)), sharex=True)
    for i in range(n_u):
        ax = axes[i]
        ax.plot(t, run.u_operator[:, i], label="operator", color="tab:gray")
        ax.plot(t, run.u_safe[:, i], label="filtered", color="tab:blue")
        for lim in (model.u_min[i], model.u_max[i]):
            ax.axhline(lim, color="tab:red", linestyle=":", linewidth=1)
        ax.set_ylabel(model.input_names[i])
        if i == 0:
            ax.legend(loc="upper right", fontsize="small")
    ax = axes[n_u]
    for k, name in enumerate("xyz"):
        ax.plot(run.t, run.x[:, k], label=name)
    ax.set_ylabel("position (m)")
    ax.legend(loc="upper right", fontsize="small")
    ax = axes[n_u + 1]
    radius = float(r["radius_m"])  # type: ignore[arg-type]
    centre = run.clearance + radius
    ax.plot(run.t, centre, color="tab:blue", label="centre to nearest obstacle")
    ax.axhline(radius, color="black", label="real wall (touching)")
    ax.axhline(sr.clearance_m, color="tab:orange", linestyle="--", label="offset wall")
    ax.set_ylim(0.0, max(1.5, float(np.percentile(centre, 20)) + 0.2))
    ax.set_ylabel("distance (m)")
    ax.legend(loc="upper right", fontsize="small")
    ax = axes[n_u + 2]
    span = model.u_max - model.u_min
    step = np.abs(np.diff(run.u_safe, axis=0)) / span
    for i in range(n_u):
        ax.plot(t[1:], step[:, i], label=model.input_names[i], linewidth=1)
    ax.axhline(0.25, color="tab:red", linestyle=":", linewidth=1, label="25 % of the range")
    ax.set_ylim(0.0, 1.0)
    ax.set_ylabel("input step")
    ax.set_xlabel("time (s)")
    ax.legend(loc="upper right", fontsize="small")
    fig.suptitle(
        f"{r['scenario']} ({r['figure']}): filter {r['filter']}, tau {r['tau_s']} s, {r['vehicle']}"
    )
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
