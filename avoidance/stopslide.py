"""The baseline the field uses: ArduPilot's AC_Avoid velocity limiting ("stop and slide").

After `AC_Avoid::adjust_velocity` / `limit_velocity_2D` (libraries/AC_Avoidance/AC_Avoid.cpp):
for each obstacle in turn, with d the distance beyond the margin, the speed allowed toward it is
kP d where d <= a / kP^2, else sqrt(2 a (d - a / (2 kP^2))); any velocity component toward it
above that is removed, one obstacle after another, not jointly. Here an obstacle is each
triangle within reach (nearest first), in 3D (ArduPilot limits the vertical separately, with
the same rule). It applies to a vehicle flown by velocity setpoints, as ArduPilot applies it in
Loiter; it predicts nothing.
"""

from __future__ import annotations

import math

import numpy as np

from avoidance.errors import InvalidInputError
from avoidance.filter import Decision, FilterConfig, FilterStatus
from avoidance.models import VehicleModel
from avoidance.world import World

FloatArray = np.ndarray


def max_speed_toward(distance_m: float, accel_m_s2: float, kp_1_s: float) -> float:
    """AC_Avoid's speed limit toward an obstacle distance_m beyond the margin (0 inside it)."""
    if distance_m <= 0.0:
        return 0.0
    linear = accel_m_s2 / (kp_1_s * kp_1_s)
    if distance_m <= linear:
        return kp_1_s * distance_m
    return math.sqrt(2.0 * accel_m_s2 * (distance_m - linear / 2.0))


class StopSlideFilter:
    """Velocity limiting toward each nearby obstacle; same call and Decision as SafetyFilter.

    accel_m_s2: the braking the limit assumes (AC_Avoid caps it at 1 m/s^2 here); kp_1_s: the
    position gain of the linear part; reach_m: how far beyond the margin obstacles count;
    max_obstacles: the nearest this many triangles are taken, one after another."""

    def __init__(
        self,
        model: VehicleModel,
        world: World,
        config: FilterConfig | None = None,
        *,
        accel_m_s2: float = 1.0,
        kp_1_s: float = 1.0,
        reach_m: float = 3.0,
        max_obstacles: int = 64,
    ) -> None:
        if model.input_names[:2] != ("vx_cmd_m_s", "vy_cmd_m_s"):
            raise InvalidInputError(
                f"stop-slide limits velocity setpoints; model {model.name!r} takes "
                f"{', '.join(model.input_names)} (use the velocity vehicle)"
            )
        if not (0 < accel_m_s2 <= 1.0) or not kp_1_s > 0:
            raise InvalidInputError("stop-slide: need 0 < accel <= 1 m/s^2 and kP > 0")
        self.model = model
        self.world = world
        self.config = config or FilterConfig()
        self.accel_m_s2 = accel_m_s2
        self.kp_1_s = kp_1_s
        self.reach_m = reach_m
        self.max_obstacles = max_obstacles
        self.weight = model.default_weight()

    def reset(self) -> None:
        """Nothing to forget: each call stands alone."""

    def __call__(self, x: object, u: object, heading_rad: float = 0.0) -> Decision:
        model = self.model
        xa = model.check_state(x)
        u_op = model.check_input(u)
        if not math.isfinite(heading_rad):
            raise InvalidInputError(f"heading is not finite: {heading_rad}")
        u0 = np.clip(u_op, model.u_min, model.u_max)
        c, s = math.cos(heading_rad), math.sin(heading_rad)
        v = np.array([c * u0[0] - s * u0[1], s * u0[0] + c * u0[1], u0[2]])  # world frame
        p = xa[0:3]
        rho = self.config.clearance_m
        _, dist, points = self.world.near(p, rho + self.reach_m, self.max_obstacles)
        for d_i, q in zip(dist, points, strict=True):
            if d_i <= 1e-9:
                continue
            n = (q - p) / d_i  # toward the obstacle
            toward = float(v @ n)
            limit = max_speed_toward(float(d_i) - rho, self.accel_m_s2, self.kp_1_s)
            if toward > limit:
                v = v - (toward - limit) * n
        u_safe = np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]])
        u_safe = np.clip(u_safe, model.u_min, model.u_max)
        changed = bool(np.any(np.abs(u_safe - u0) > 1e-12))
        empty = np.zeros((1, 3))
        return Decision(
            u_operator=u_op,
            u_safe=u_safe if changed else u0,
            changed=changed or bool(np.any(u0 != u_op)),
            clipped=bool(np.any(u0 != u_op)),
            status=FilterStatus.CONSTRAINED if changed else FilterStatus.FREE,
            constraints=(),
            times=np.zeros(1),
            nominal_path=empty + p,
            safe_path=empty + p,
            iterations=0,
            max_violation_m=0.0,
        )
