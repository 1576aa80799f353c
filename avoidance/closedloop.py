"""A pure closed loop: the filter in the loop with a model as the plant (no I/O, no clock).

The plant is integrated by RK4 with the same kernels as the prediction; it may be a different
model (or the same model with other gains) from the one the filter predicts with.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from avoidance.filter import FilterStatus, SafetyFilter
from avoidance.models import VehicleModel

FloatArray = np.ndarray
Operator = Callable[[float, FloatArray], FloatArray]  # (t, state) -> operator input


@dataclass(frozen=True)
class ClosedLoopRun:
    """t (T,) s; x (T, n_x) states; u_operator, u_safe (T, n_u); status (T,) FilterStatus
    values as strings; clearance (T,): distance from the centre to the nearest triangle minus
    the vehicle's radius (negative when touching)."""

    t: FloatArray
    x: FloatArray
    u_operator: FloatArray
    u_safe: FloatArray
    status: tuple[str, ...]
    clearance: FloatArray

    @property
    def min_clearance_m(self) -> float:
        return float(np.min(self.clearance))

    @property
    def collided(self) -> bool:
        return self.min_clearance_m < 0.0


def run_closed_loop(
    flt: SafetyFilter,
    x0: FloatArray,
    operator: Operator,
    duration_s: float,
    *,
    control_dt_s: float = 0.02,
    plant: VehicleModel | None = None,
    substeps: int = 4,
    filter_on: bool = True,
) -> ClosedLoopRun:
    """Fly for duration_s: each tick the operator's input goes through the filter (unless
    filter_on is False) and is held for control_dt_s while the plant integrates."""
    plant_model = plant or flt.model
    x = np.array(x0, dtype=float)
    n = round(duration_s / control_dt_s)
    xs = np.empty((n + 1, len(x)))
    uo = np.empty((n, flt.model.n_u))
    us = np.empty((n, flt.model.n_u))
    status: list[str] = []
    clear = np.empty(n + 1)
    radius = flt.config.radius_m
    far = 10.0 * flt.config.clearance_m
    xs[0] = x
    clear[0] = flt.world.distance(x[:3], far) - radius
    for i in range(n):
        t = i * control_dt_s
        u = np.asarray(operator(t, x), dtype=float)
        if filter_on:
            d = flt(x, u)
            u_cmd = d.u_safe
            status.append(d.status.value)
        else:
            u_cmd = np.clip(u, flt.model.u_min, flt.model.u_max)
            status.append(FilterStatus.FREE.value)
        uo[i] = u
        us[i] = u_cmd
        x = plant_model.advance(x, u_cmd, control_dt_s, substeps)
        xs[i + 1] = x
        clear[i + 1] = flt.world.distance(x[:3], far) - radius
    return ClosedLoopRun(np.arange(n + 1) * control_dt_s, xs, uo, us, tuple(status), clear)
