"""The vehicle's position and velocity from noisy, late measurements: a Kalman filter.

The safety filter predicts from the state it is given, so that state must be where the vehicle
is at the moment the command is computed, not where a sensor saw it some tens of milliseconds
ago, and without the white velocity noise that makes every answer twitch (issue 17). This
estimator fuses position measurements (mocap, a UDP pose, the vehicle's own estimate) and
velocity measurements (AR.Drone navdata, MAVLink LOCAL_POSITION_NED), each with its own capture
time, and predicts the fused state forward to any moment asked for.

The model, per world axis (ENU): position, velocity and acceleration, the acceleration a random
walk (white jerk of spectral density `jerk_psd`): the acceleration state takes up what the
commands, drag and a steady wind do. A loop that knows what its commands ask of the vehicle
(the filter's model: avoidance.models.VehicleModel.world_acceleration) adds it with
`add_acceleration`; the prediction then carries it (piecewise constant, integrated exactly),
the random walk is left only the model's error and the air (`commanded_jerk_psd`), and the
velocity follows a manoeuvre as it is commanded instead of after a few noisy measurements
(issue 17: the velocity's noise is what moved the filter's answers from tick to tick). The
estimator itself knows no vehicle model: it is given accelerations. Measurements:

- late ones are fused in the order of their capture times: the filter keeps a snapshot after
  each measurement of the last `history_s`, and one older than the newest is fused from the
  snapshot before it, the later ones fused again after it (so two sources with different
  latencies interleave correctly); older than `history_s`: counted as `late` and dropped;
- an outlier (a jump beyond what the model allows: a Mahalanobis distance whose chance for a
  good measurement is below `gate_probability`) is counted as `gated` and dropped; after
  `reset_after` such positions in a row the filter restarts at the new position (`resets`),
  since a jump that persists is real (mocap re-acquiring the body, a hard knock);
- a measurement that is not finite, or misshapen, is counted as `nonfinite` and dropped.

Pure: time is an argument, nothing is read from a clock; the same measurements give the same
estimates.
"""

from __future__ import annotations

import bisect
import math
from collections import Counter
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

FloatArray = np.ndarray
Vec3 = tuple[float, float, float]
# The model is the same on each axis and so is the measurement noise, so the 9-state filter's
# covariance is always kron(P1, I3) for a 3 x 3 P1 over one axis's (p, v, a): the filter runs on
# P1 (its 6 distinct entries) and the 9 values (p, v, a) x 3 axes, in plain floats (the same
# estimate as the 9-state filter, checked against filterpy's in the tests, at a tenth of its
# cost: a fusion and an estimate take about 15 us, against 240 us; issue 16)
_I3 = np.eye(3)


class EstimatorError(ValueError):
    """A bad estimator configuration (the field is named)."""


@dataclass(frozen=True)
class EstimatorConfig:
    """position_noise_m, velocity_noise_m_s: the standard deviation of one measurement per axis;
    jerk_psd: the spectral density of the white jerk that drives the acceleration, m^2/s^5
    (larger follows manoeuvres faster, smooths less); commanded_jerk_psd: the same once the
    commands' accelerations are known (add_acceleration): the jerk left to the random walk is
    then the model's error and the air's, not the manoeuvres (chosen on campaign flights: see
    the README); use_commands: add_acceleration is taken only when this is True (the default
    since 2026-12-20: the velocity's error falls by 40 % in the campaigns; leaning on the
    model's accelerations, the estimate hides the model's own error from the filter, so flown
    with a disturbance observer that measures it: alone it collided once in a 10,000-run
    campaign where the kinematic estimate did not, the README's "The commands in the
    prediction"; False: the kinematic estimate); gate_probability: the
    chance that a good measurement is rejected as an outlier; reset_after: outlying positions
    in a row after which the filter restarts at the newest; history_s: how late a measurement
    may arrive and still be fused in order; initial_velocity_m_s, initial_accel_m_s2: the
    standard deviations of the first estimate's velocity and acceleration (before any
    velocity is measured)."""

    position_noise_m: float = 0.01
    velocity_noise_m_s: float = 0.1
    jerk_psd: float = 3.0
    commanded_jerk_psd: float = 0.3
    use_commands: bool = True
    gate_probability: float = 1e-6
    reset_after: int = 5
    history_s: float = 0.5
    initial_velocity_m_s: float = 2.0
    initial_accel_m_s2: float = 5.0

    def __post_init__(self) -> None:
        for name in (
            "position_noise_m",
            "velocity_noise_m_s",
            "jerk_psd",
            "commanded_jerk_psd",
            "history_s",
            "initial_velocity_m_s",
            "initial_accel_m_s2",
        ):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise EstimatorError(f"estimator config: {name} must be a number > 0, got {v!r}")
        if not 0.0 < self.gate_probability < 1.0:
            raise EstimatorError(
                "estimator config: gate_probability must be in (0, 1), "
                f"got {self.gate_probability!r}"
            )
        if not isinstance(self.use_commands, bool):
            raise EstimatorError(
                f"estimator config: use_commands must be true or false, got {self.use_commands!r}"
            )
        if not (isinstance(self.reset_after, int) and self.reset_after >= 1):
            raise EstimatorError(
                f"estimator config: reset_after must be an integer >= 1, got {self.reset_after!r}"
            )


class Estimate(NamedTuple):
    """The state predicted to t_s: position, velocity, acceleration (3,) each, world ENU (the
    acceleration is dv/dt: the random walk's state plus the acceleration of the command in
    force, add_acceleration, when the estimator is told them); covariance (6, 6) of
    (position, velocity); position_age_s and velocity_age_s: how long before t_s the newest
    fused position (velocity) was captured (None: none yet)."""

    t_s: float
    position: FloatArray
    velocity: FloatArray
    acceleration: FloatArray
    covariance: FloatArray
    position_age_s: float
    velocity_age_s: float | None


class _Snapshot(NamedTuple):
    """x: position, velocity, acceleration (3 each, world axes); p: the covariance of one
    axis's (p, v, a), the same on every axis, as (pp, pv, pa, vv, va, aa)."""

    t_s: float
    x: tuple[float, ...]
    p: tuple[float, float, float, float, float, float]
    outliers: int
    last_position_t: float
    last_velocity_t: float | None


def _predict(
    x: tuple[float, ...], p: tuple[float, ...], dt: float, q: tuple[float, ...]
) -> tuple[tuple[float, ...], tuple[float, float, float, float, float, float]]:
    """x and p over dt (F p F' + q, F the constant-acceleration transition of one axis)."""
    h = 0.5 * dt * dt
    p0, p1, p2, v0, v1, v2, a0, a1, a2 = x
    xn = (
        p0 + dt * v0 + h * a0,
        p1 + dt * v1 + h * a1,
        p2 + dt * v2 + h * a2,
        v0 + dt * a0,
        v1 + dt * a1,
        v2 + dt * a2,
        a0,
        a1,
        a2,
    )
    pp, pv, pa, vv, va, aa = p
    # rows of F p: (r0, r1, r2) and (s0, s1, s2); the third is (pa, va, aa)
    r0, r1, r2 = pp + dt * pv + h * pa, pv + dt * vv + h * va, pa + dt * va + h * aa
    s1, s2 = vv + dt * va, va + dt * aa
    pn = (
        r0 + dt * r1 + h * r2 + q[0],
        r1 + dt * r2 + q[1],
        r2 + q[2],
        s1 + dt * s2 + q[3],
        s2 + q[4],
        aa + q[5],
    )
    return xn, pn


def _update(
    x: tuple[float, ...], p: tuple[float, ...], row: int, z: Vec3, r: float
) -> tuple[tuple[float, ...], tuple[float, float, float, float, float, float]]:
    """The Kalman update with one row of the state (0 position, 1 velocity) measured on each
    axis as z, of noise variance r."""
    pp, pv, pa, vv, va, aa = p
    c0, c1, c2 = (pp, pv, pa) if row == 0 else (pv, vv, va)  # the measured row's column
    sv = (c0 if row == 0 else c1) + r
    k0, k1, k2 = c0 / sv, c1 / sv, c2 / sv
    o = 3 * row
    y0, y1, y2 = z[0] - x[o], z[1] - x[o + 1], z[2] - x[o + 2]
    xn = (
        x[0] + k0 * y0,
        x[1] + k0 * y1,
        x[2] + k0 * y2,
        x[3] + k1 * y0,
        x[4] + k1 * y1,
        x[5] + k1 * y2,
        x[6] + k2 * y0,
        x[7] + k2 * y1,
        x[8] + k2 * y2,
    )
    pn = (
        pp - k0 * c0,
        pv - k0 * c1,
        pa - k0 * c2,
        vv - k1 * c1,
        va - k1 * c2,
        aa - k2 * c2,
    )
    return xn, pn


def chi2_sf(x: float, k: int) -> float:
    """P(X > x) for X chi-squared with k (a whole number >= 1) degrees of freedom, in closed
    form: Q(k/2, x/2), the regularized upper incomplete gamma function, summed term by term
    (for odd k from erfc). What the gate needs of scipy.stats.chi2, without importing it: it
    added 0.6 s to the start of every process that estimates (README, "State estimation")."""
    if x <= 0.0:
        return 1.0
    y = 0.5 * x
    if k % 2 == 0:
        term, total = 1.0, 1.0  # y^i / i!, i = 0 .. k/2 - 1
        for i in range(1, k // 2):
            term *= y / i
            total += term
        return math.exp(-y) * total
    root = math.sqrt(y)
    term = root / math.gamma(1.5)  # y^(i - 1/2) / Gamma(i + 1/2), i = 1 .. (k - 1) / 2
    total = 0.0
    for i in range(1, (k + 1) // 2):
        if i > 1:
            term *= y / (i - 0.5)
        total += term
    return math.erfc(root) + math.exp(-y) * total


def chi2_isf(p: float, k: int) -> float:
    """The x with chi2_sf(x, k) = p (0 < p < 1): bisected to adjacent floats (chi2_sf falls
    strictly in x)."""
    if not 0.0 < p < 1.0 or k < 1 or int(k) != k:
        raise ValueError(f"chi2_isf needs 0 < p < 1 and a whole k >= 1, got p={p!r}, k={k!r}")
    lo, hi = 0.0, float(k)
    while chi2_sf(hi, k) > p:
        lo, hi = hi, 2.0 * hi
    while True:
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            return hi
        if chi2_sf(mid, k) > p:
            lo = mid
        else:
            hi = mid


class KinematicEstimator:
    """Fuses position and velocity measurements into an estimate predicted to any time (see the
    module). `counts` holds what was fused and what was dropped, by reason."""

    def __init__(self, config: EstimatorConfig | None = None) -> None:
        self.config = config or EstimatorConfig()
        cfg = self.config
        self._r_p, self._r_v = cfg.position_noise_m**2, cfg.velocity_noise_m_s**2
        self._gate = {k: chi2_isf(cfg.gate_probability, k) for k in (3, 6)}
        self.counts: Counter[str] = Counter()
        # the measurements of the last history_s in capture order, and the state after each
        self._times: list[float] = []
        self._meas: list[tuple[Vec3 | None, Vec3 | None]] = []
        self._after: list[_Snapshot] = []
        self._state: _Snapshot | None = None  # None until the first position
        self._base: _Snapshot | None = None  # the state before the oldest measurement kept
        self._pending_velocity: tuple[float, Vec3] | None = None
        # the commands' accelerations (add_acceleration): from each time on, until the next
        self._acc_t: list[float] = []
        self._acc: list[Vec3] = []

    # ---- input -------------------------------------------------------------------------

    def add(
        self,
        t_s: float,
        position: object | None = None,
        velocity: object | None = None,
    ) -> bool:
        """Fuse a measurement captured at t_s: a position (3,) m, a velocity (3,) m/s, or both
        (taken at the same instant). Returns whether it was fused (see `counts` for why not)."""
        pos = self._vector(position)
        vel = self._vector(velocity)
        bad = (position is not None and pos is None) or (velocity is not None and vel is None)
        if bad or (pos is None and vel is None) or not math.isfinite(t_s):
            self.counts["nonfinite"] += 1
            return False
        if self._state is None:
            if pos is None:  # a velocity before any position: it seeds the first estimate
                assert vel is not None
                self._pending_velocity = (t_s, vel)
                self.counts["before_position"] += 1
                return False
            self._start(t_s, pos, vel)
            return True
        newest = self._times[-1] if self._times else self._state.t_s
        if t_s < newest - self.config.history_s:
            self.counts["late"] += 1
            return False
        i = bisect.bisect_right(self._times, t_s)
        if i == len(self._times):  # in order: the usual case
            ok = self._fuse(t_s, pos, vel)
            self._record(t_s, pos, vel)
            return ok
        # late: fuse it from the state before it, then the later ones again
        self.counts["reordered"] += 1
        later_t = self._times[i:]
        later_m = self._meas[i:]
        # (older than everything kept: from the state before the oldest kept)
        base = self._after[i - 1] if i > 0 else self._base
        assert base is not None
        self._state = base
        del self._times[i:], self._meas[i:], self._after[i:]
        ok = self._fuse(t_s, pos, vel)
        self._record(t_s, pos, vel)
        for tm, (pm, vm) in zip(later_t, later_m, strict=True):
            self._fuse(tm, pm, vm, recount=False)
            self._record(tm, pm, vm)
        return ok

    def add_acceleration(self, t_s: float, acceleration: object) -> bool:
        """From t_s on (until the next one) the vehicle accelerates by this much (3,) m/s^2,
        world ENU, on top of what the random walk finds: the acceleration the last command
        asks of the vehicle's model (VehicleModel.world_acceleration), so that the estimate
        follows a manoeuvre as it is commanded rather than a few measurements after it, and
        its velocity needs less of the jerk that makes it noisy (commanded_jerk_psd from then
        on). Not before the newest fused measurement: a command does not change what was
        already measured (an earlier t_s counts from that measurement). Returns whether it
        was taken (not: a value that is not finite, counted `nonfinite`; or use_commands is
        off)."""
        if not self.config.use_commands:
            return False
        a = self._vector(acceleration)
        if a is None or not math.isfinite(t_s):
            self.counts["nonfinite"] += 1
            return False
        if self._state is not None:
            t_s = max(t_s, self._state.t_s)
        if self._acc_t and t_s <= self._acc_t[-1]:
            i = bisect.bisect_left(self._acc_t, t_s)
            del self._acc_t[i:], self._acc[i:]
        self._acc_t.append(float(t_s))
        self._acc.append(a)
        return True

    # ---- output ------------------------------------------------------------------------

    def estimate(self, now_s: float) -> Estimate | None:
        """The state predicted to now_s (None before the first position); nothing is changed."""
        s = self._state
        if s is None:
            return None
        x, p = s.x, s.p
        if now_s > s.t_s:
            x, p = self._advance(x, p, s.t_s, now_s)
        pp, pv, _, vv, _, _ = p
        acc = x[6:9]
        acc_t = self._acc_t
        if acc_t and now_s >= acc_t[0] and s.t_s >= acc_t[0]:
            # dv/dt: the random walk's part plus the command's in force at now_s
            k = self._acc[bisect.bisect_right(acc_t, now_s) - 1]
            acc = (acc[0] + k[0], acc[1] + k[1], acc[2] + k[2])
        cov = np.zeros((6, 6))
        for i in range(3):
            cov[i, i], cov[i + 3, i + 3] = pp, vv
            cov[i, i + 3] = cov[i + 3, i] = pv
        return Estimate(
            float(now_s),
            np.array(x[0:3]),
            np.array(x[3:6]),
            np.array(acc),
            cov,
            float(now_s - s.last_position_t),
            None if s.last_velocity_t is None else float(now_s - s.last_velocity_t),
        )

    # ---- inside ------------------------------------------------------------------------

    def _advance(
        self, x: tuple[float, ...], p: tuple[float, ...], t0: float, t1: float
    ) -> tuple[tuple[float, ...], tuple[float, float, float, float, float, float]]:
        """x and p predicted from t0 to t1 > t0: the random walk's prediction, plus what the
        commands' accelerations (add_acceleration) add to the position and the velocity over
        the interval (piecewise constant, integrated exactly)."""
        dt = t1 - t0
        acc_t = self._acc_t
        if not acc_t or t0 < acc_t[0]:  # no command known at t0 (nothing is added after it)
            return _predict(x, p, dt, self._process_noise(dt))
        x, p = _predict(x, p, dt, self._process_noise(dt, self.config.commanded_jerk_psd))
        i = bisect.bisect_right(acc_t, t0) - 1
        dv = [0.0, 0.0, 0.0]
        dp = [0.0, 0.0, 0.0]
        n = len(acc_t)
        start = t0
        while i < n and start < t1:
            end = acc_t[i + 1] if i + 1 < n and acc_t[i + 1] < t1 else t1
            span = end - start
            k = self._acc[i]
            rest = t1 - end
            for j in range(3):
                dv[j] += k[j] * span
                dp[j] += k[j] * (span * rest + 0.5 * span * span)
            start = end
            i += 1
        xl = list(x)
        for j in range(3):
            xl[j] += dp[j]
            xl[3 + j] += dv[j]
        return tuple(xl), p

    def _process_noise(self, dt: float, q: float | None = None) -> tuple[float, ...]:
        """One axis's process noise over dt, as (pp, pv, pa, vv, va, aa): white jerk of
        spectral density q integrated over dt, q (dt^5/20, dt^4/8, dt^3/6, dt^3/3, dt^2/2,
        dt). The same operations as filterpy's Q_continuous_white_noise(3, dt, q), so the
        same bits (tests/test_estimation.py), at a microsecond instead of 150: a live pose
        stream's intervals never repeat exactly, so keeping its answers per interval missed
        every time."""
        dt = float(dt)
        if q is None:
            q = self.config.jerk_psd
        return (
            (dt**5) / 20.0 * q,
            (dt**4) / 8.0 * q,
            (dt**3) / 6.0 * q,
            (dt**3) / 3.0 * q,
            (dt**2) / 2.0 * q,
            dt * q,
        )

    @staticmethod
    def _vector(v: object | None) -> Vec3 | None:
        if v is None:
            return None
        if type(v) is np.ndarray and v.shape == (3,):  # the usual case, without conversions
            a, b, c = v.tolist()
        else:
            try:
                arr = np.asarray(v, dtype=float).reshape(-1)
            except (TypeError, ValueError):
                return None
            if arr.shape != (3,):
                return None
            a, b, c = arr.tolist()
        try:
            a, b, c = float(a), float(b), float(c)
        except (TypeError, ValueError):
            return None
        if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(c)):
            return None
        return a, b, c

    def _initial(self, t_s: float, pos: Vec3, vel: Vec3 | None) -> _Snapshot:
        """The first state: at a position, with a velocity if one is known (measured with it,
        or before it), and an acceleration of zero, uncertain."""
        cfg = self.config
        sv = cfg.initial_velocity_m_s
        last_v: float | None = None
        if vel is None and self._pending_velocity is not None:
            last_v, vel = self._pending_velocity
        elif vel is not None:
            last_v = t_s
        self._pending_velocity = None
        if vel is not None:
            sv = cfg.velocity_noise_m_s
        x = (*pos, *(vel if vel is not None else (0.0, 0.0, 0.0)), 0.0, 0.0, 0.0)
        p = (cfg.position_noise_m**2, 0.0, 0.0, sv**2, 0.0, cfg.initial_accel_m_s2**2)
        return _Snapshot(t_s, x, p, 0, t_s, last_v)

    def _start(self, t_s: float, pos: Vec3, vel: Vec3 | None) -> None:
        self._state = self._base = self._initial(t_s, pos, vel)
        self._times, self._meas, self._after = [t_s], [(pos, vel)], [self._state]
        self.counts["fused"] += 1

    def _record(self, t_s: float, pos: Vec3 | None, vel: Vec3 | None) -> None:
        assert self._state is not None
        self._times.append(t_s)
        self._meas.append((pos, vel))
        self._after.append(self._state)
        # forget what is older than the history (keeping the state before the oldest kept)
        horizon = t_s - self.config.history_s
        drop = bisect.bisect_left(self._times, horizon)
        if drop > 0:
            self._base = self._after[drop - 1]
            del self._times[:drop], self._meas[:drop], self._after[:drop]
            # the commands before the oldest state a prediction can start from, but the one
            # in effect at it
            keep = bisect.bisect_right(self._acc_t, self._base.t_s) - 1
            if keep > 0:
                del self._acc_t[:keep], self._acc[:keep]

    def _fuse(
        self,
        t_s: float,
        pos: Vec3 | None,
        vel: Vec3 | None,
        recount: bool = True,
    ) -> bool:
        """Predict the state to t_s (not before it) and fuse the measurement, unless it is an
        outlier. The new state replaces self._state."""
        s = self._state
        assert s is not None
        x, p = s.x, s.p
        t_new = s.t_s
        if t_s > s.t_s:
            x, p = self._advance(x, p, s.t_s, t_s)
            t_new = t_s
        last_p, last_v = s.last_position_t, s.last_velocity_t
        both = pos is not None and vel is not None
        # the gate: the innovations' Mahalanobis distance, summed over the axes
        if pos is not None:
            e0 = (pos[0] - x[0], pos[1] - x[1], pos[2] - x[2])
            n00 = e0[0] * e0[0] + e0[1] * e0[1] + e0[2] * e0[2]
        if vel is not None:
            e1 = (vel[0] - x[3], vel[1] - x[4], vel[2] - x[5])
            n11 = e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2]
        if both:  # position and velocity together: the 2 x 2 innovation covariance per axis
            a, b, d = p[0] + self._r_p, p[1], p[3] + self._r_v
            n01 = e0[0] * e1[0] + e0[1] * e1[1] + e0[2] * e1[2]
            d2 = (d * n00 - 2.0 * b * n01 + a * n11) / (a * d - b * b)
        elif pos is not None:
            d2 = n00 / (p[0] + self._r_p)
        else:
            d2 = n11 / (p[3] + self._r_v)
        if d2 > self._gate[6 if both else 3]:
            if recount:
                self.counts["gated"] += 1
            outliers = s.outliers + (1 if pos is not None else 0)
            if pos is not None and outliers >= self.config.reset_after:
                if recount:
                    self.counts["resets"] += 1
                self._state = self._initial(t_s, pos, vel)
                return True
            self._state = _Snapshot(t_new, x, p, outliers, last_p, last_v)
            return False
        # a position and a velocity with independent noise fused one after the other: the
        # same as the joint update
        if pos is not None:
            x, p = _update(x, p, 0, pos, self._r_p)
            last_p = max(last_p, t_s)
        if vel is not None:
            x, p = _update(x, p, 1, vel, self._r_v)
            last_v = t_s if last_v is None else max(last_v, t_s)
        self._state = _Snapshot(t_new, x, p, 0, last_p, last_v)
        if recount:
            self.counts["fused"] += 1
        return True
