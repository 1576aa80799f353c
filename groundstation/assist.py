"""Assisted flight over any vehicle driver: telemetry -> state -> safety filter -> driver.

The loop that `groundstation fly` will run with a gamepad, here with a scripted operator. It
keeps the safety rules: only an input that passed the filter (status free or constrained) is
sent; stale or missing telemetry, a filter error, or a path the filter could not clear sends
hover instead.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from avoidance import FilterStatus, SafetyFilter
from avoidance.errors import AvoidanceError
from drivers.base import VehicleDriver
from drivers.types import Telemetry

FloatArray = np.ndarray
Operator = Callable[[float, Telemetry], FloatArray]  # (seconds since start, telemetry) -> u


@dataclass(frozen=True)
class AssistedFlight:
    """One row per control tick: t_s (T,), position_m (T, 3) as reported, u_operator and
    u_sent (T, n_u; hover rows are NaN in u_sent), status (T,) (a FilterStatus value, or
    'hover: <why>')."""

    t_s: FloatArray
    position_m: FloatArray
    u_operator: FloatArray
    u_sent: FloatArray
    status: tuple[str, ...]

    @property
    def hovered(self) -> int:
        return sum(s.startswith("hover") for s in self.status)


async def fly_assisted(
    driver: VehicleDriver,
    flt: SafetyFilter | None,
    operator: Operator,
    duration_s: float,
    *,
    rate_hz: float = 20.0,
    stale_s: float = 0.5,
) -> AssistedFlight:
    """Fly for duration_s at rate_hz. flt None flies the operator's input unfiltered (for
    comparison only). The filter's model must have the state (position, velocity) that
    telemetry gives: the velocity model for MAVLink vehicles."""
    if flt is not None and flt.model.n_x != 6:
        raise ValueError(
            f"assisted flight needs a model with state (position, velocity); {flt.model.name} "
            f"has {flt.model.n_x} states"
        )
    if flt is not None:
        flt.reset()  # a new flight: nothing carried over from an earlier one
    loop = asyncio.get_running_loop()
    start = loop.time()
    period = 1.0 / rate_hz
    n_u = len(driver.input_names)
    ts: list[float] = []
    ps: list[FloatArray] = []
    uo: list[FloatArray] = []
    us: list[FloatArray] = []
    status: list[str] = []
    tick = start
    while (now := loop.time()) - start < duration_s:
        t = driver.telemetry
        why = None
        u_op = np.full(n_u, np.nan)
        u_out = np.full(n_u, np.nan)
        if t is None or t.position_m is None or t.velocity_m_s is None:
            why = "hover: no position"
        elif now - t.t_s > stale_s:
            why = "hover: stale telemetry"
        else:
            u_op = np.asarray(operator(now - start, t), dtype=float)
            if flt is None:
                u_out = np.clip(u_op, driver.u_min, driver.u_max)
                status.append("unfiltered")
            else:
                x = np.concatenate([t.position_m, t.velocity_m_s])
                try:
                    d = flt(x, u_op, t.yaw_rad or 0.0)
                except AvoidanceError as exc:
                    why = f"hover: filter error {exc}"
                else:
                    if d.status in (FilterStatus.FREE, FilterStatus.CONSTRAINED):
                        u_out = np.clip(d.u_safe, driver.u_min, driver.u_max)
                        status.append(d.status.value)
                    else:
                        why = f"hover: {d.status.value}"
        if why is None:
            driver.send(u_out)
        else:
            driver.hover()
            status.append(why)
            u_out = np.full(n_u, np.nan)
        ts.append(now - start)
        ps.append(np.full(3, np.nan) if t is None or t.position_m is None else t.position_m)
        uo.append(u_op)
        us.append(u_out)
        tick += period
        await asyncio.sleep(max(0.0, tick - loop.time()))
    return AssistedFlight(np.array(ts), np.array(ps), np.array(uo), np.array(us), tuple(status))
