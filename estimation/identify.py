"""Identify a velocity-flown vehicle's response from a logged flight (pure: arrays in).

The filter's velocity model says dv/dt = (u - v) / T with the norm of the acceleration
clipped to a_max, where u is the commanded velocity. fit_velocity_response finds the time
constant T, the acceleration limit a_max and a pure command delay d that best reproduce the
measured horizontal velocity from the commands sent (least squares on the velocity, the model
integrated from the first measured velocity), and says how well they do: the residual's RMS,
and the share of the response the model explains.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # (scipy.optimize is imported where a fit runs: 0.3 s of every start)
    from scipy.optimize import OptimizeResult

FloatArray = np.ndarray
STEP_S = 0.005  # the integration step of the model
MAX_DELAY_S = 0.8  # the longest command delay searched (ArduCopter's shaping looks like 0.3 s)


class IdentificationError(ValueError):
    """A log that cannot identify the response; the message says why."""


@dataclass(frozen=True)
class VelocityFit:
    """time_constant_s, max_accel_m_s2, delay_s: the fitted model; rms_m_s: the RMS of the
    measured minus the modelled velocity; explained: 1 - residual variance / the measured
    velocity's variance; samples: how many measurements were fitted."""

    time_constant_s: float
    max_accel_m_s2: float
    delay_s: float
    rms_m_s: float
    explained: float
    samples: int


def simulate_velocity(
    t: FloatArray,
    u: FloatArray,
    v0: FloatArray,
    time_constant_s: float,
    max_accel_m_s2: float,
    delay_s: float = 0.0,
) -> FloatArray:
    """The model's horizontal velocity (N, 2) at the times t (N,), from v0 (2,), under the
    commands u (N, 2) held from each time to the next and applied delay_s late."""
    t = np.asarray(t, dtype=float)
    u = np.asarray(u, dtype=float)
    v0 = np.asarray(v0, dtype=float)
    # the integration steps: each sample interval cut into steps of at most STEP_S
    cuts = np.maximum(1, np.ceil(np.diff(t) / STEP_S).astype(int))
    starts = np.repeat(t[:-1], cuts) + np.concatenate(
        [np.arange(c) * (d / c) for c, d in zip(cuts, np.diff(t), strict=True)]
    )
    widths = np.repeat(np.diff(t) / cuts, cuts)
    j = np.searchsorted(t, starts - delay_s, side="right") - 1
    cmds = np.where((j >= 0)[:, None], u[np.maximum(j, 0)], v0)  # before the delay: v0 held
    ends = np.cumsum(cuts)
    out = np.empty((len(t), 2))
    out[0] = v0
    vx, vy = float(v0[0]), float(v0[1])
    inv_t = 1.0 / time_constant_s
    k = 0
    for i in range(len(widths)):
        ax = (cmds[i, 0] - vx) * inv_t
        ay = (cmds[i, 1] - vy) * inv_t
        n = math.hypot(ax, ay)
        if n > max_accel_m_s2:
            ax *= max_accel_m_s2 / n
            ay *= max_accel_m_s2 / n
        vx += widths[i] * ax
        vy += widths[i] * ay
        if i + 1 == ends[k]:
            k += 1
            out[k] = (vx, vy)
    return out


def fit_velocity_response(t: object, u: object, v: object) -> VelocityFit:
    """Fit T, a_max and the delay to a log: times t (N,) s, commanded velocity u (N, 2+) and
    measured velocity v (N, 2+) in one world frame (only x and y are used)."""
    ta = np.asarray(t, dtype=float)
    ua = np.asarray(u, dtype=float)
    va = np.asarray(v, dtype=float)
    if ta.ndim != 1 or ua.ndim != 2 or va.ndim != 2 or not (len(ta) == len(ua) == len(va)):
        raise IdentificationError(
            f"t (N,), u (N, 2) and v (N, 2) must have one row per sample, got {ta.shape}, "
            f"{ua.shape}, {va.shape}"
        )
    ua, va = ua[:, :2], va[:, :2]
    keep = np.isfinite(ta) & np.isfinite(ua).all(axis=1) & np.isfinite(va).all(axis=1)
    ta, ua, va = ta[keep], ua[keep], va[keep]
    if len(ta) < 20:
        raise IdentificationError(f"{len(ta)} finite samples: at least 20 are needed")
    if np.any(np.diff(ta) <= 0):
        raise IdentificationError("the times must increase")
    if float(np.max(np.linalg.norm(ua - va, axis=1))) < 0.5:
        raise IdentificationError(
            "the commands never differ from the velocity by 0.5 m/s: fly a step to identify"
        )

    from scipy.optimize import least_squares

    def fit_at(delay: float, start: FloatArray) -> OptimizeResult:
        # T and a_max by least squares at a given delay (the cost is a step function of the
        # delay, which moves the command by whole integration steps: it is searched instead)
        def residual(p: FloatArray) -> FloatArray:
            return (simulate_velocity(ta, ua, va[0], p[0], p[1], delay) - va).ravel()

        return least_squares(
            residual, start, bounds=([0.03, 0.2], [5.0, 30.0]), diff_step=1e-3, max_nfev=200
        )

    start = np.array([0.5, 2.5])
    fits: dict[float, OptimizeResult] = {}
    for delay in np.arange(0.0, MAX_DELAY_S + 1e-9, 0.04):
        fits[round(float(delay), 6)] = fit_at(float(delay), start)
    d0 = min(fits, key=lambda d: float(fits[d].cost))
    for delay in np.arange(max(0.0, d0 - 0.035), d0 + 0.0351, 0.005):
        key = round(float(delay), 6)
        if key not in fits:
            fits[key] = fit_at(key, fits[d0].x)
    delay_s = min(fits, key=lambda d: float(fits[d].cost))
    best = fits[delay_s]
    r = best.fun
    rms = float(np.sqrt(np.mean(r**2)))
    var = float(np.var(va, axis=0).sum())
    explained = 1.0 - float(np.mean(r.reshape(-1, 2) ** 2, axis=0).sum()) / var if var > 0 else 0.0
    return VelocityFit(float(best.x[0]), float(best.x[1]), delay_s, rms, explained, len(ta))
