"""The state each vehicle model needs, assembled from the sources a flight has, predicted to
the moment the command is computed.

- Position and velocity (6 states, the velocity vehicle's whole state): the kinematic Kalman
  filter (estimation.kinematic) fusing the pose's positions and the vehicle's velocities,
  each with its own capture time.
- Attitude (the AR.Drone's 12 states add r, the attitude as a rotation vector relative to the
  heading frame, and w = dr/dt, as avoidance.models.ArDroneModel has them): from the
  attitudes measured (mocap's rigid body, the AR.Drone's navdata, MAVLink's ATTITUDE), each a
  body (FLU) to world (ENU) quaternion [x, y, z, w] with its capture time. w is the rate of
  change of r between successive attitudes, smoothed with the time constant
  `rate_smoothing_s` (mocap's attitude noise differentiated at 120 Hz is otherwise a few
  tenths of a rad/s); r is predicted forward to the moment asked for by w times the
  attitude's age, as the model's own r' = w. The heading (yaw) is predicted the same way
  with the yaw rate.
- An attitude that is not finite or not a unit quaternion is counted (`attitude_nonfinite`)
  and dropped; one older than the newest is counted `attitude_late` and dropped (an attitude
  is a fact about its moment: the newest is the best basis for prediction); one that turns
  faster than `max_rate_rad_s` from the last is an outlier (`attitude_gated`), until
  `reset_after` in a row say it is real.

Pure: time is an argument.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from estimation.kinematic import EstimatorConfig, EstimatorError, KinematicEstimator

FloatArray = np.ndarray


@dataclass(frozen=True)
class AttitudeConfig:
    rate_smoothing_s: float = 0.04
    max_rate_rad_s: float = 20.0
    reset_after: int = 5
    max_prediction_s: float = 0.3

    def __post_init__(self) -> None:
        for name in ("rate_smoothing_s", "max_rate_rad_s", "max_prediction_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise EstimatorError(f"attitude config: {name} must be a number > 0, got {v!r}")


@dataclass(frozen=True)
class StateEstimate:
    """x: the model's state at t_s, world ENU position and velocity first, then (12 states)
    r and w in the heading frame; yaw_rad the heading; covariance (6, 6) of position and
    velocity; the ages of the newest position, velocity and attitude used (None: none)."""

    t_s: float
    x: FloatArray
    yaw_rad: float
    covariance: FloatArray
    position_age_s: float
    velocity_age_s: float | None
    attitude_age_s: float | None


def heading_relative(q_xyzw: FloatArray) -> tuple[float, FloatArray]:
    """(yaw, r) with q = Rz(yaw) exp(r) and r_z = 0: the heading, and the attitude relative
    to the frame turned by it as a rotation vector (the AR.Drone model's r and the
    simulator's split of its attitude). Found by Newton's method from the heading of the
    body's x axis (r_z changes by about -1 per radian of yaw)."""
    rot = Rotation.from_quat(q_xyzw)
    fwd = rot.apply([1.0, 0.0, 0.0])
    if math.hypot(fwd[0], fwd[1]) < 1e-6:  # pointing straight up or down: take the y axis
        left = rot.apply([0.0, 1.0, 0.0])
        yaw = math.atan2(-left[0], left[1])
    else:
        yaw = math.atan2(fwd[1], fwd[0])
    r = (Rotation.from_euler("z", -yaw) * rot).as_rotvec()
    for _ in range(6):
        if abs(r[2]) < 1e-12:
            break
        yaw += float(r[2])
        r = (Rotation.from_euler("z", -yaw) * rot).as_rotvec()
    return math.remainder(yaw, math.tau), r


class StateAssembler:
    """n_x: 6 (position, velocity) or 12 (with attitude and its rate, the AR.Drone's)."""

    def __init__(
        self,
        n_x: int,
        config: EstimatorConfig | None = None,
        attitude: AttitudeConfig | None = None,
    ) -> None:
        if n_x not in (6, 12):
            raise EstimatorError(f"a state of {n_x} values: this assembles 6 or 12")
        self.n_x = n_x
        self.kinematic = KinematicEstimator(config)
        self.attitude_config = attitude or AttitudeConfig()
        self.counts: Counter[str] = self.kinematic.counts
        self._att_t: float | None = None
        self._yaw = 0.0
        self._r = np.zeros(3)
        self._w = np.zeros(3)
        self._yaw_rate = 0.0
        self._outliers = 0
        self._first_rate = True

    def add_position(self, t_s: float, position: object) -> bool:
        return self.kinematic.add(t_s, position=position)

    def add_velocity(self, t_s: float, velocity: object) -> bool:
        return self.kinematic.add(t_s, velocity=velocity)

    def add_attitude(self, t_s: float, q_xyzw: object) -> bool:
        """An attitude measured at t_s; whether it was used."""
        try:
            q = np.asarray(q_xyzw, dtype=float)
        except (TypeError, ValueError):
            q = np.full(4, np.nan)
        if q.shape != (4,) or not np.isfinite(q).all() or not math.isfinite(t_s):
            self.counts["attitude_nonfinite"] += 1
            return False
        n = float(np.linalg.norm(q))
        if abs(n - 1.0) > 0.05:
            self.counts["attitude_nonfinite"] += 1
            return False
        yaw, r = heading_relative(q / n)
        if self._att_t is None:
            self._att_t, self._yaw, self._r = t_s, yaw, r
            self.counts["attitude_fused"] += 1
            return True
        dt = t_s - self._att_t
        if dt <= 0.0:
            self.counts["attitude_late"] += 1
            return False
        cfg = self.attitude_config
        dyaw = math.remainder(yaw - self._yaw, math.tau)
        dr = r - self._r
        turn = math.sqrt(dyaw * dyaw + float(dr @ dr)) / dt
        if turn > cfg.max_rate_rad_s and self._outliers + 1 < cfg.reset_after:
            self._outliers += 1
            self.counts["attitude_gated"] += 1
            return False
        if turn > cfg.max_rate_rad_s:
            self.counts["attitude_resets"] += 1
            self._first_rate = True
        self._outliers = 0
        if self._first_rate and turn <= cfg.max_rate_rad_s:
            self._w, self._yaw_rate = dr / dt, dyaw / dt
            self._first_rate = False
        elif turn <= cfg.max_rate_rad_s:
            a = dt / (dt + cfg.rate_smoothing_s)
            self._w = (1 - a) * self._w + a * (dr / dt)
            self._yaw_rate = (1 - a) * self._yaw_rate + a * (dyaw / dt)
        else:  # a reset: the new attitude, no rate yet
            self._w = np.zeros(3)
            self._yaw_rate = 0.0
        self._att_t, self._yaw, self._r = t_s, yaw, r
        self.counts["attitude_fused"] += 1
        return True

    def estimate(self, now_s: float) -> StateEstimate | None:
        """The state at now_s; None before the first position (or, for 12 states, the first
        attitude)."""
        e = self.kinematic.estimate(now_s)
        if e is None:
            return None
        att_age: float | None = None
        ahead = 0.0
        yaw = self._yaw
        if self._att_t is not None:
            att_age = now_s - self._att_t
            ahead = min(max(att_age, 0.0), self.attitude_config.max_prediction_s)
            yaw = math.remainder(self._yaw + self._yaw_rate * ahead, math.tau)
        if self.n_x == 12:
            if self._att_t is None:
                return None
            r = self._r + self._w * ahead
            x = np.concatenate([e.position, e.velocity, r, self._w])
        else:
            x = np.concatenate([e.position, e.velocity])
        return StateEstimate(
            now_s, x, yaw, e.covariance, e.position_age_s, e.velocity_age_s, att_age
        )
