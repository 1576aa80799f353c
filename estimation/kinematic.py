"""The vehicle's position and velocity from noisy, late measurements: a Kalman filter (filterpy).

The safety filter predicts from the state it is given, so that state must be where the vehicle
is at the moment the command is computed, not where a sensor saw it some tens of milliseconds
ago, and without the white velocity noise that makes every answer twitch (issue 17). This
estimator fuses position measurements (mocap, a UDP pose, the vehicle's own estimate) and
velocity measurements (AR.Drone navdata, MAVLink LOCAL_POSITION_NED), each with its own capture
time, and predicts the fused state forward to any moment asked for.

The model, per world axis (ENU): position, velocity and acceleration, the acceleration a random
walk (white jerk of spectral density `jerk_psd`): the acceleration state takes up what the
commands, drag and a steady wind do, without a vehicle model (estimation depends on nothing of
the avoidance core). Measurements:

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
from filterpy.kalman import KalmanFilter
from scipy.stats import chi2

FloatArray = np.ndarray
_I3 = np.eye(3)
# measurement rows of the state (p, v, a): position, velocity, both
_H_POS = np.hstack([_I3, np.zeros((3, 6))])
_H_VEL = np.hstack([np.zeros((3, 3)), _I3, np.zeros((3, 3))])
_H_BOTH = np.vstack([_H_POS, _H_VEL])


class EstimatorError(ValueError):
    """A bad estimator configuration (the field is named)."""


@dataclass(frozen=True)
class EstimatorConfig:
    """position_noise_m, velocity_noise_m_s: the standard deviation of one measurement per axis;
    jerk_psd: the spectral density of the white jerk that drives the acceleration, m^2/s^5
    (larger follows manoeuvres faster, smooths less); gate_probability: the chance that a good
    measurement is rejected as an outlier; reset_after: outlying positions in a row after which
    the filter restarts at the newest; history_s: how late a measurement may arrive and still
    be fused in order; initial_velocity_m_s, initial_accel_m_s2: the standard deviations of the
    first estimate's velocity and acceleration (before any velocity is measured)."""

    position_noise_m: float = 0.01
    velocity_noise_m_s: float = 0.1
    jerk_psd: float = 3.0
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
        if not (isinstance(self.reset_after, int) and self.reset_after >= 1):
            raise EstimatorError(
                f"estimator config: reset_after must be an integer >= 1, got {self.reset_after!r}"
            )


class Estimate(NamedTuple):
    """The state predicted to t_s: position, velocity, acceleration (3,) each, world ENU;
    covariance (6, 6) of (position, velocity); position_age_s and velocity_age_s: how long
    before t_s the newest fused position (velocity) was captured (None: none yet)."""

    t_s: float
    position: FloatArray
    velocity: FloatArray
    acceleration: FloatArray
    covariance: FloatArray
    position_age_s: float
    velocity_age_s: float | None


class _Snapshot(NamedTuple):
    t_s: float
    x: FloatArray
    p: FloatArray
    outliers: int
    last_position_t: float
    last_velocity_t: float | None


def _transition(dt: float) -> FloatArray:
    f1 = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    return np.kron(f1, _I3)


def _process_noise(dt: float, q: float) -> FloatArray:
    d2, d3, d4, d5 = dt * dt, dt**3, dt**4, dt**5
    q1 = q * np.array(
        [[d5 / 20.0, d4 / 8.0, d3 / 6.0], [d4 / 8.0, d3 / 3.0, d2 / 2.0], [d3 / 6.0, d2 / 2.0, dt]]
    )
    return np.kron(q1, _I3)


class KinematicEstimator:
    """Fuses position and velocity measurements into an estimate predicted to any time (see the
    module). `counts` holds what was fused and what was dropped, by reason."""

    def __init__(self, config: EstimatorConfig | None = None) -> None:
        self.config = config or EstimatorConfig()
        cfg = self.config
        self._kf = KalmanFilter(dim_x=9, dim_z=3)
        self._r_pos = cfg.position_noise_m**2 * _I3
        self._r_vel = cfg.velocity_noise_m_s**2 * _I3
        self._r_both = np.diag([cfg.position_noise_m**2] * 3 + [cfg.velocity_noise_m_s**2] * 3)
        self._gate = {k: float(chi2.isf(cfg.gate_probability, k)) for k in (3, 6)}
        self.counts: Counter[str] = Counter()
        # the measurements of the last history_s in capture order, and the state after each
        self._times: list[float] = []
        self._meas: list[tuple[FloatArray | None, FloatArray | None]] = []
        self._after: list[_Snapshot] = []
        self._state: _Snapshot | None = None  # None until the first position
        self._base: _Snapshot | None = None  # the state before the oldest measurement kept
        self._pending_velocity: tuple[float, FloatArray] | None = None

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

    # ---- output ------------------------------------------------------------------------

    def estimate(self, now_s: float) -> Estimate | None:
        """The state predicted to now_s (None before the first position); nothing is changed."""
        s = self._state
        if s is None:
            return None
        dt = max(0.0, now_s - s.t_s)
        x, p = s.x, s.p
        if dt > 0.0:
            f = _transition(dt)
            x = f @ x
            p = f @ p @ f.T + _process_noise(dt, self.config.jerk_psd)
        return Estimate(
            float(now_s),
            x[0:3].copy(),
            x[3:6].copy(),
            x[6:9].copy(),
            p[0:6, 0:6].copy(),
            float(now_s - s.last_position_t),
            None if s.last_velocity_t is None else float(now_s - s.last_velocity_t),
        )

    # ---- inside ------------------------------------------------------------------------

    @staticmethod
    def _vector(v: object | None) -> FloatArray | None:
        if v is None:
            return None
        try:
            a = np.asarray(v, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            return None
        if a.shape != (3,) or not np.isfinite(a).all():
            return None
        return a

    def _initial(self, t_s: float, pos: FloatArray, vel: FloatArray | None) -> _Snapshot:
        """The first state: at a position, with a velocity if one is known (measured with it,
        or before it), and an acceleration of zero, uncertain."""
        cfg = self.config
        x = np.zeros(9)
        x[0:3] = pos
        sv = cfg.initial_velocity_m_s
        last_v: float | None = None
        if vel is None and self._pending_velocity is not None:
            last_v, vel = self._pending_velocity
        elif vel is not None:
            last_v = t_s
        self._pending_velocity = None
        if vel is not None:
            x[3:6] = vel
            sv = cfg.velocity_noise_m_s
        p = np.diag([cfg.position_noise_m**2] * 3 + [sv**2] * 3 + [cfg.initial_accel_m_s2**2] * 3)
        return _Snapshot(t_s, x, p, 0, t_s, last_v)

    def _start(self, t_s: float, pos: FloatArray, vel: FloatArray | None) -> None:
        self._state = self._base = self._initial(t_s, pos, vel)
        self._times, self._meas, self._after = [t_s], [(pos, vel)], [self._state]
        self.counts["fused"] += 1

    def _record(self, t_s: float, pos: FloatArray | None, vel: FloatArray | None) -> None:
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

    def _fuse(
        self,
        t_s: float,
        pos: FloatArray | None,
        vel: FloatArray | None,
        recount: bool = True,
    ) -> bool:
        """Predict the state to t_s (not before it) and fuse the measurement, unless it is an
        outlier. The new state replaces self._state."""
        s = self._state
        assert s is not None
        kf = self._kf
        kf.x = s.x.copy()
        kf.P = s.p.copy()
        dt = t_s - s.t_s
        t_new = s.t_s
        if dt > 0.0:
            kf.predict(F=_transition(dt), Q=_process_noise(dt, self.config.jerk_psd))
            t_new = t_s
        if pos is not None and vel is not None:
            z, h, r = np.concatenate([pos, vel]), _H_BOTH, self._r_both
        elif pos is not None:
            z, h, r = pos, _H_POS, self._r_pos
        else:
            assert vel is not None
            z, h, r = vel, _H_VEL, self._r_vel
        y = z - h @ kf.x
        s_mat = h @ kf.P @ h.T + r
        d2 = float(y @ np.linalg.solve(s_mat, y))
        last_p, last_v = s.last_position_t, s.last_velocity_t
        if d2 > self._gate[len(z)]:
            if recount:
                self.counts["gated"] += 1
            outliers = s.outliers + (1 if pos is not None else 0)
            if pos is not None and outliers >= self.config.reset_after:
                if recount:
                    self.counts["resets"] += 1
                self._state = self._initial(t_s, pos, vel)
                return True
            self._state = _Snapshot(t_new, kf.x.copy(), kf.P.copy(), outliers, last_p, last_v)
            return False
        kf.update(z, R=r, H=h)
        if pos is not None:
            last_p = max(last_p, t_s)
        if vel is not None:
            last_v = t_s if last_v is None else max(last_v, t_s)
        self._state = _Snapshot(t_new, kf.x.copy(), kf.P.copy(), 0, last_p, last_v)
        if recount:
            self.counts["fused"] += 1
        return True
