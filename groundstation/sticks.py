"""From the operator's sticks to the filter's input, for each kind of vehicle.

Sticks are normalised to [-1, 1]: `roll` right positive, `pitch` pushed forward positive,
`throttle` up positive (centre = hold height, as ArduPilot's Loiter and AltHold centre it),
`yaw` right positive. The gamepad driver (a later issue) produces them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from avoidance.models import VelocityParams

FloatArray = np.ndarray


@dataclass(frozen=True)
class Sticks:
    roll: float = 0.0
    pitch: float = 0.0
    throttle: float = 0.0
    yaw: float = 0.0

    def __post_init__(self) -> None:
        for name in ("roll", "pitch", "throttle", "yaw"):
            v = getattr(self, name)
            if not (math.isfinite(v) and -1.0 <= v <= 1.0):
                raise ValueError(f"stick {name} must be in [-1, 1], got {v}")


def _deadband(v: float, band: float) -> float:
    """0 inside the band, then linear to 1 at full stick (ArduPilot's THR_DZ shape)."""
    if abs(v) <= band:
        return 0.0
    return math.copysign((abs(v) - band) / (1.0 - band), v)


@dataclass(frozen=True)
class LoiterMapping:
    """ArduCopter Loiter's shape: full roll/pitch stick is max_speed_xy_m_s (LOIT_SPEED) in the
    direction the stick points, the roll-pitch pair limited as a vector as Loiter limits it (a
    full diagonal is max_speed_xy_m_s along the diagonal, not sqrt(2) times it), throttle
    outside the dead band climbs at up to max_climb_m_s
    (PILOT_SPEED_UP) or descends at up to max_descent_m_s (PILOT_SPEED_DN), full yaw is
    max_yaw_rate_rad_s clockwise."""

    max_speed_xy_m_s: float = 2.0
    max_climb_m_s: float = 1.0
    max_descent_m_s: float = 1.0
    max_yaw_rate_rad_s: float = 1.0
    deadband: float = 0.1

    @classmethod
    def for_profile(cls, profile: VelocityParams, deadband: float = 0.1) -> LoiterMapping:
        """The mapping whose full stick is the vehicle profile's: the filter's model and the
        driver read the same profile, so full stick is the edge of the filter's input box."""
        return cls(
            profile.max_speed_xy_m_s,
            profile.max_speed_z_m_s,
            profile.max_speed_z_m_s,
            profile.max_yaw_rate_rad_s,
            deadband,
        )

    def __call__(self, s: Sticks) -> tuple[FloatArray, float]:
        """(velocity setpoint (forward, left, up) m/s in the heading frame, yaw rate rad/s
        counter-clockwise) for the velocity model."""
        db = self.deadband
        thr = _deadband(s.throttle, db)
        vz = thr * (self.max_climb_m_s if thr > 0 else self.max_descent_m_s)
        fwd, left = _deadband(s.pitch, db), -_deadband(s.roll, db)
        scale = self.max_speed_xy_m_s / max(1.0, math.hypot(fwd, left))
        u = np.array([fwd * scale, left * scale, vz])
        return u, -_deadband(s.yaw, db) * self.max_yaw_rate_rad_s


@dataclass(frozen=True)
class TiltMapping:
    """The AR.Drone's own shape: full roll/pitch stick is max_tilt_rad of bank or nose-down,
    throttle is the vertical speed up to max_vz_m_s."""

    max_tilt_rad: float = 0.35
    max_vz_m_s: float = 0.7
    max_yaw_rate_rad_s: float = 1.0
    deadband: float = 0.05

    def __call__(self, s: Sticks) -> tuple[FloatArray, float]:
        """((vertical speed m/s, roll rad, pitch rad), yaw rate rad/s counter-clockwise) for
        the AR.Drone model: positive roll banks right, positive pitch noses down."""
        db = self.deadband
        u = np.array(
            [
                _deadband(s.throttle, db) * self.max_vz_m_s,
                _deadband(s.roll, db) * self.max_tilt_rad,
                _deadband(s.pitch, db) * self.max_tilt_rad,
            ]
        )
        return u, -_deadband(s.yaw, db) * self.max_yaw_rate_rad_s
