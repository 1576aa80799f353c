"""Value types that cross the drivers' boundary.

Frames and units follow ARCHITECTURE.md: world ENU, body FLU, SI units, quaternions
[x, y, z, w] (scipy order), time a monotonic float in seconds passed in by the caller.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

FloatArray = np.ndarray


class FlightState(enum.Enum):
    """What the vehicle says it is doing."""

    LANDED = "landed"
    TAKING_OFF = "taking_off"
    FLYING = "flying"
    HOVERING = "hovering"
    LANDING = "landing"
    EMERGENCY = "emergency"
    UNKNOWN = "unknown"

    @property
    def airborne(self) -> bool:
        return self in (
            FlightState.TAKING_OFF,
            FlightState.FLYING,
            FlightState.HOVERING,
            FlightState.LANDING,
        )


@dataclass(frozen=True)
class Telemetry:
    """One state report from a vehicle, as its driver understood it.

    t_s: when it was received (the caller's monotonic clock); position_m (3,) world ENU, None
    when the vehicle does not know it (an AR.Drone does not: mocap gives it); velocity_m_s (3,)
    world ENU; attitude_xyzw (4,) the body (FLU) to world (ENU) rotation, [x, y, z, w];
    yaw_rad the heading about world z, counter-clockwise from east; altitude_m above the
    ground under the vehicle; battery_pct 0-100; armed and mode where the vehicle has them
    (MAVLink: the autopilot's flight mode by name). position_t_s and velocity_t_s: when the
    position and the velocity were last measured (the same clock), which a live link does not
    refresh: t_s moves with every message, a frozen position keeps its own time. A telemetry
    made without them dates its position and velocity by t_s.
    """

    t_s: float
    flight_state: FlightState
    position_m: FloatArray | None = None
    velocity_m_s: FloatArray | None = None
    attitude_xyzw: FloatArray | None = None
    yaw_rad: float | None = None
    altitude_m: float | None = None
    battery_pct: float | None = None
    armed: bool | None = None
    mode: str | None = None
    position_t_s: float | None = None
    velocity_t_s: float | None = None

    def position_age_s(self, now: float) -> float | None:
        """Seconds since the position was measured; None when there is none."""
        if self.position_m is None:
            return None
        return now - (self.position_t_s if self.position_t_s is not None else self.t_s)

    def velocity_age_s(self, now: float) -> float | None:
        """Seconds since the velocity was measured; None when there is none."""
        if self.velocity_m_s is None:
            return None
        return now - (self.velocity_t_s if self.velocity_t_s is not None else self.t_s)


@dataclass(frozen=True)
class PoseSample:
    """One pose of the vehicle from a pose source (mocap, a UDP stream, zenoh, the vehicle).

    t_s: when it was received (the caller's monotonic clock); capture_t_s: when it was
    measured, on the same clock: t_s less the latency the source reports (t_s where it reports
    none); position_m (3,) world ENU; attitude_xyzw (4,) the body (FLU) to world (ENU)
    rotation [x, y, z, w], None where the source has none; source: the scheme it came from;
    seq: the source's frame or sequence number; latency_s: the latency the source reported.
    """

    t_s: float
    capture_t_s: float
    position_m: FloatArray
    attitude_xyzw: FloatArray | None = None
    source: str = ""
    seq: int | None = None
    latency_s: float | None = None

    def age_s(self, now: float) -> float:
        """Seconds since it was measured."""
        return now - self.capture_t_s

    @property
    def yaw_rad(self) -> float | None:
        """The heading about world z (counter-clockwise from east), from the attitude."""
        if self.attitude_xyzw is None:
            return None
        x, y, z, w = (float(c) for c in self.attitude_xyzw)
        return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quaternion_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> FloatArray:
    """[x, y, z, w] of the body-to-world rotation R = Rz(yaw) Ry(pitch) Rx(roll) (FLU/ENU)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return np.array(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ]
    )


def rotate_z(v: FloatArray, angle_rad: float) -> FloatArray:
    """v (3,) turned counter-clockwise about z by angle_rad."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])


def all_finite(a: FloatArray) -> bool:
    """Whether every element of the float array a is finite: for a few numbers one Python sum
    proves it (a NaN or an inf makes the sum one), else, or when the sum is not finite (an
    overflow included), element by element. (The avoidance core has its own: drivers and the
    core import nothing of each other.)"""
    if a.size <= 32 and math.isfinite(sum(a.ravel().tolist())):
        return True
    return bool(np.isfinite(a).all())
