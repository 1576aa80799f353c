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
from typing import Any

import numpy as np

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
    velocity; the ages of the newest position, velocity and attitude used (None: none);
    acceleration: the kinematic filter's estimate of dv/dt (3,), world ENU, m/s^2 (what a
    disturbance observer compares with the model's: estimation.DisturbanceObserver)."""

    t_s: float
    x: FloatArray
    yaw_rad: float
    covariance: FloatArray
    position_age_s: float
    velocity_age_s: float | None
    attitude_age_s: float | None
    acceleration: FloatArray | None = None


def _qmul(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float, float]:
    """The Hamilton product a b of quaternions [x, y, z, w]."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def _rotvec(q: tuple[float, ...]) -> tuple[float, float, float]:
    x, y, z, w = q
    if w < 0.0:  # the shorter way round
        x, y, z, w = -x, -y, -z, -w
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return (2.0 * x, 2.0 * y, 2.0 * z)
    k = 2.0 * math.atan2(s, w) / s
    return (k * x, k * y, k * z)


def quaternion_from(r: FloatArray, yaw_rad: float) -> FloatArray:
    """[x, y, z, w] of Rz(yaw) exp(r): the attitude whose heading is yaw and whose attitude
    relative to the heading frame is the rotation vector r."""
    rx, ry, rz = (float(v) for v in r)
    th = math.sqrt(rx * rx + ry * ry + rz * rz)
    k = 0.5 - th * th / 48.0 if th < 1e-4 else math.sin(th / 2.0) / th
    qr = (k * rx, k * ry, k * rz, math.cos(th / 2.0))
    qz = (0.0, 0.0, math.sin(yaw_rad / 2.0), math.cos(yaw_rad / 2.0))
    return np.array(_qmul(qz, qr))


def heading_relative(q_xyzw: FloatArray) -> tuple[float, FloatArray]:
    """(yaw, r) with q = Rz(yaw) exp(r) and r_z = 0 (see _heading_relative)."""
    yaw, r = _heading_relative(*(float(c) for c in q_xyzw))
    return yaw, np.array(r)


def _heading_relative(
    x: float, y: float, z: float, w: float
) -> tuple[float, tuple[float, float, float]]:
    """(yaw, r) with q = Rz(yaw) exp(r) and r_z = 0: the heading, and the attitude relative
    to the frame turned by it as a rotation vector (the AR.Drone model's r and the
    simulator's split of its attitude). The twist about z, in closed form: Rz(-a) q has no z
    part exactly where tan(a / 2) = z / w, so yaw = 2 atan2(z, w) (one answer, modulo a
    turn); r is then the rotation vector of the rest. Where z and w both vanish (the body
    upside down, turned about a level axis: no heading to speak of) the heading of the body's
    x axis, refined by secant steps on r_z. Plain arithmetic: it runs at every pose."""
    q = (x, y, z, w)
    if z * z + w * w > 1e-12:
        yaw = 2.0 * math.atan2(z, w)
        r = _rotvec(_qmul((0.0, 0.0, -math.sin(0.5 * yaw), math.cos(0.5 * yaw)), q))
        return math.remainder(yaw, math.tau), (r[0], r[1], 0.0)
    fx, fy = 1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z)
    if math.hypot(fx, fy) < 1e-6:  # pointing straight up or down: take the y axis
        lx, ly = 2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z)
        yaw = math.atan2(-lx, ly)
    else:
        yaw = math.atan2(fy, fx)

    def rel(a: float) -> tuple[float, float, float]:
        return _rotvec(_qmul((0.0, 0.0, -math.sin(a / 2.0), math.cos(a / 2.0)), q))

    r = rel(yaw)
    prev: tuple[float, float] | None = None
    for _ in range(12):  # Newton's first step, then secant steps
        if abs(r[2]) < 1e-13:
            break
        step = r[2]
        if prev is not None and prev[1] != r[2]:
            step = -r[2] * (yaw - prev[0]) / (r[2] - prev[1])
        prev = (yaw, r[2])
        yaw += step
        r = rel(yaw)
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
        self._r = (0.0, 0.0, 0.0)
        self._w = (0.0, 0.0, 0.0)
        self._yaw_rate = 0.0
        self._outliers = 0
        self._first_rate = True

    def add(self, t_s: float, position: object = None, velocity: object = None) -> bool:
        """A position and/or a velocity measured at the same instant, fused as one."""
        return self.kinematic.add(t_s, position=position, velocity=velocity)

    def add_position(self, t_s: float, position: object) -> bool:
        return self.kinematic.add(t_s, position=position)

    def add_velocity(self, t_s: float, velocity: object) -> bool:
        return self.kinematic.add(t_s, velocity=velocity)

    @property
    def takes_commands(self) -> bool:
        """Whether add_acceleration is fused (EstimatorConfig.use_commands): a loop need not
        work out a command's acceleration otherwise."""
        return self.kinematic.config.use_commands

    def add_acceleration(self, t_s: float, acceleration: object) -> bool:
        """The acceleration (3,) m/s^2, world ENU, that the command sent at t_s asks of the
        vehicle (KinematicEstimator.add_acceleration)."""
        return self.kinematic.add_acceleration(t_s, acceleration)

    def add_telemetry(self, tel: Any) -> None:
        """A vehicle's own state report (drivers.types.Telemetry, read by its fields): its
        position and velocity (one fusion when they show the same instant, as a mocap
        system's or a simulator's sample does), stamped with the times they show (else the
        report's), and its attitude (or, without one, its heading alone). The one way
        `groundstation fly` and the campaign's closed loop feed a vehicle's reports in."""
        t = tel.t_s
        pos, vel = tel.position_m, tel.velocity_m_s
        t_p = tel.position_t_s if tel.position_t_s is not None else t
        t_v = tel.velocity_t_s if tel.velocity_t_s is not None else t
        if pos is not None and vel is not None and t_p == t_v:
            self.kinematic.add(t_p, position=pos, velocity=vel)
        else:
            if pos is not None:
                self.kinematic.add(t_p, position=pos)
            if vel is not None:
                self.kinematic.add(t_v, velocity=vel)
        if tel.attitude_xyzw is not None:
            self.add_attitude(t_p if pos is not None else t, tel.attitude_xyzw)
        elif tel.yaw_rad is not None:
            half = 0.5 * tel.yaw_rad
            self.add_attitude(t, (0.0, 0.0, math.sin(half), math.cos(half)))

    def add_attitude(self, t_s: float, q_xyzw: object) -> bool:
        """An attitude measured at t_s; whether it was used."""
        try:
            if type(q_xyzw) is np.ndarray and q_xyzw.shape == (4,):
                qx, qy, qz, qw = (float(c) for c in q_xyzw.tolist())
            else:
                qx, qy, qz, qw = (float(c) for c in np.asarray(q_xyzw, dtype=float).reshape(4))
        except (TypeError, ValueError):
            qx = qy = qz = qw = math.nan
        n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        if not (math.isfinite(n) and math.isfinite(t_s)) or abs(n - 1.0) > 0.05:
            self.counts["attitude_nonfinite"] += 1
            return False
        yaw, r = _heading_relative(qx / n, qy / n, qz / n, qw / n)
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
        dr = (r[0] - self._r[0], r[1] - self._r[1], r[2] - self._r[2])
        turn = math.sqrt(dyaw * dyaw + dr[0] * dr[0] + dr[1] * dr[1] + dr[2] * dr[2]) / dt
        if turn > cfg.max_rate_rad_s and self._outliers + 1 < cfg.reset_after:
            self._outliers += 1
            self.counts["attitude_gated"] += 1
            return False
        if turn > cfg.max_rate_rad_s:
            self.counts["attitude_resets"] += 1
            self._first_rate = True
        self._outliers = 0
        if self._first_rate and turn <= cfg.max_rate_rad_s:
            self._w, self._yaw_rate = (dr[0] / dt, dr[1] / dt, dr[2] / dt), dyaw / dt
            self._first_rate = False
        elif turn <= cfg.max_rate_rad_s:
            a = dt / (dt + cfg.rate_smoothing_s)
            b, w0 = a / dt, self._w
            self._w = (
                (1 - a) * w0[0] + b * dr[0],
                (1 - a) * w0[1] + b * dr[1],
                (1 - a) * w0[2] + b * dr[2],
            )
            self._yaw_rate = (1 - a) * self._yaw_rate + a * (dyaw / dt)
        else:  # a reset: the new attitude, no rate yet
            self._w = (0.0, 0.0, 0.0)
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
            r, w_ = self._r, self._w
            r_ahead = (r[0] + w_[0] * ahead, r[1] + w_[1] * ahead, r[2] + w_[2] * ahead)
            x = np.array([*e.position.tolist(), *e.velocity.tolist(), *r_ahead, *w_])
        else:
            x = np.array([*e.position.tolist(), *e.velocity.tolist()])
        return StateEstimate(
            now_s, x, yaw, e.covariance, e.position_age_s, e.velocity_age_s, att_age, e.acceleration
        )
