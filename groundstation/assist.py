"""Assisted flight over any vehicle driver: telemetry -> state -> safety filter -> driver.

The loop that `groundstation fly` will run with a gamepad, here with a scripted operator. It
keeps the safety rules through avoidance.policy, the same policy the simulator and the campaign
fly: an input that passed the filter is sent, an infeasible one brakes, and a stale position or
velocity, a filter error or a path that is not finite sends hover instead.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from avoidance import SafetyFilter
from avoidance.policy import Action, CommandPolicy, Health, PolicyConfig
from drivers.base import VehicleDriver
from drivers.types import Telemetry
from groundstation.warmup import WarmUp, warm_up

FloatArray = np.ndarray
Operator = Callable[[float, Telemetry], FloatArray]  # (seconds since start, telemetry) -> u


@dataclass(frozen=True)
class AssistedFlight:
    """One row per control tick: t_s (T,), position_m (T, 3) as reported, u_operator and
    u_sent (T, n_u; hover rows are NaN in u_sent), status (T,) (the policy's reason for what
    was sent: "free", "constrained", "infeasible: brake", "filter off", or "hover: <why>",
    "land: <why>"); skipped_ticks: ticks a stall made the loop skip; warmup: how long loading
    the filter's kernels took before the first tick, and whether the cache was cold;
    ended_early: the policy's reason when a failsafe landed the vehicle before duration_s
    (a stale position or velocity), None when the flight ran its whole duration."""

    t_s: FloatArray
    position_m: FloatArray
    u_operator: FloatArray
    u_sent: FloatArray
    status: tuple[str, ...]
    skipped_ticks: int = 0
    warmup: WarmUp | None = None  # the kernels' warm-up before the first tick (filtered only)
    decide_ms: FloatArray | None = None  # (T,) the time each tick's decision took (filter in)
    velocity_m_s: FloatArray | None = None  # (T, 3) as reported
    yaw_rad: FloatArray | None = None  # (T,) the heading the tick's input was turned by

    @property
    def hovered(self) -> int:
        return sum(s.startswith("hover") for s in self.status)

    @property
    def ended_early(self) -> str | None:
        """The policy's LAND that ended the flight before its duration (a LAND is always the
        last tick: the loop lands and stops on it), None when it flew the whole duration."""
        return self.status[-1] if self.status and self.status[-1].startswith("land:") else None


async def next_tick(tick: float, period: float) -> tuple[float, int]:
    """Sleep until the tick after `tick` (event-loop time) and return it, with the number of
    ticks skipped: after a stall the schedule resumes from now, without a burst."""
    loop = asyncio.get_running_loop()
    tick += period
    late = loop.time() - tick
    missed = math.floor(late / period) if late > period else 0
    tick += missed * period
    await asyncio.sleep(max(0.0, tick - loop.time()))
    return tick, missed


async def fly_assisted(
    driver: VehicleDriver,
    flt: SafetyFilter | None,
    operator: Operator,
    duration_s: float,
    *,
    rate_hz: float = 20.0,
    stale_s: float = 0.5,
    policy: PolicyConfig | None = None,
    warmup: WarmUp | None = None,
) -> AssistedFlight:
    """Fly for duration_s at rate_hz. flt None flies the operator's input unfiltered (for
    comparison only). The filter's model must have the state (position, velocity) that
    telemetry gives: the velocity model for MAVLink vehicles. What is sent each tick is
    avoidance.policy's decision, from the filter's answer and the age of the position and the
    velocity (each its own: a live link does not make a frozen position fresh); stale_s is the
    bound beyond which the vehicle hovers (policy, if given, overrides it). A LAND from the
    policy lands the vehicle and ends the flight. After a stall the loop skips the ticks it
    missed instead of firing them back to back (AssistedFlight.skipped_ticks counts them).
    warmup: the filter's kernels warmed up by the caller before take-off (warm_up(flt)); None:
    warmed up here, before the first tick, which on a cold cache blocks the event loop for
    tens of seconds with the vehicle in the air and its link unread (so warm up first)."""
    if flt is not None and flt.model.n_x != 6:
        raise ValueError(
            f"assisted flight needs a model with state (position, velocity); {flt.model.name} "
            f"has {flt.model.n_x} states"
        )
    if flt is not None and not (
        np.allclose(flt.model.u_max, driver.u_max) and np.allclose(flt.model.u_min, driver.u_min)
    ):
        raise ValueError(
            f"the filter's model ({flt.model.name}, inputs {flt.model.u_min.tolist()} to "
            f"{flt.model.u_max.tolist()}) and the vehicle ({driver.u_min.tolist()} to "
            f"{driver.u_max.tolist()}) disagree on full stick: make both from one profile "
            "(groundstation.vehicles.filter_model and open_vehicle of the same URI)"
        )
    warm = warmup
    if flt is not None:
        # every kernel the flight can reach, loaded (or compiled) before the first tick
        warm = warm_up(flt) if warm is None else warm
        flt.reset()  # a new flight: nothing carried over from an earlier one
    cfg = policy or PolicyConfig(stale_s=stale_s, land_after_s=max(3.0, stale_s))
    u_hover = np.zeros(len(driver.input_names))
    decide = CommandPolicy(driver.u_min, driver.u_max, u_hover, cfg)
    loop = asyncio.get_running_loop()
    start = loop.time()
    period = 1.0 / rate_hz
    n_u = len(driver.input_names)
    ts: list[float] = []
    ps: list[FloatArray] = []
    uo: list[FloatArray] = []
    us: list[FloatArray] = []
    status: list[str] = []
    dms: list[float] = []
    vs: list[FloatArray] = []
    yaws: list[float] = []
    skipped = 0
    tick = start
    while (now := loop.time()) - start < duration_s:
        t = driver.telemetry
        u_op = np.full(n_u, np.nan)
        x = None
        heading = 0.0
        if t is None:
            health = Health(None, None, 0.0)
        else:
            health = Health(t.position_age_s(now), t.velocity_age_s(now), 0.0)
            if t.position_m is not None and t.velocity_m_s is not None:
                u_op = np.asarray(operator(now - start, t), dtype=float)
                x = np.concatenate([t.position_m, t.velocity_m_s])
                heading = t.yaw_rad or 0.0
        t0 = time.perf_counter()
        cmd = decide.tick(flt, x, u_op, heading, health, now).command
        dms.append(1e3 * (time.perf_counter() - t0))
        u_out = np.full(n_u, np.nan)
        if cmd.action is Action.SEND:
            driver.send(cmd.u)
            u_out = cmd.u
            status.append(cmd.reason)
        else:
            driver.hover()
            status.append(f"{cmd.action.value}: {cmd.reason}")
        ts.append(now - start)
        ps.append(np.full(3, np.nan) if t is None or t.position_m is None else t.position_m)
        vs.append(np.full(3, np.nan) if t is None or t.velocity_m_s is None else t.velocity_m_s)
        yaws.append(heading)
        uo.append(u_op)
        us.append(u_out)
        if cmd.action is Action.LAND:
            await driver.land()
            break
        tick, missed = await next_tick(tick, period)
        skipped += missed
    return AssistedFlight(
        np.array(ts),
        np.array(ps),
        np.array(uo),
        np.array(us),
        tuple(status),
        skipped,
        warm,
        np.array(dms),
        np.array(vs).reshape(-1, 3),
        np.array(yaws),
    )
