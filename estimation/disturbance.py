"""What the filter's model does not know, measured in flight: a disturbance observer.

The safety filter predicts with its model. Where the air pushes steadily (a draught, a gust
that lasts) or the vehicle's gains differ from the model's, every prediction is wrong the same
way, and a vehicle held against a wall creeps into the margin a few centimetres a second while
every tick's prediction says it stops in time (issue 12: 6 cm into the 10 cm margin in the
campaigns). The observer compares the acceleration the state estimator sees (its dv/dt,
estimation.kinematic's Estimate.acceleration) with the one the model gives for the same
state and the command in force (VehicleModel.world_acceleration), low-passes the difference
with `time_constant_s` (the estimator's acceleration is noisy) and bounds its norm by
`max_m_s2`. The filter then predicts with it (avoidance.SafetyFilter.set_disturbance): the
model plus a constant acceleration, so the creep is seen in the prediction before it is seen
in the position.

Pure: time is an argument; the same inputs give the same output.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from estimation.kinematic import EstimatorError

FloatArray = np.ndarray


@dataclass(frozen=True)
class DisturbanceConfig:
    """time_constant_s: the low-pass of the measured difference (s); max_m_s2: the largest
    norm the output takes (m/s^2): a wrong estimate cannot ask more of the filter than that;
    warmup_s: the output is zero until the observer has run this long (the estimator's first
    accelerations are its prior, not a measurement)."""

    time_constant_s: float = 1.0
    max_m_s2: float = 1.0
    warmup_s: float = 0.5

    def __post_init__(self) -> None:
        for name in ("time_constant_s", "max_m_s2"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise EstimatorError(f"disturbance config: {name} must be a number > 0, got {v!r}")
        v = self.warmup_s
        if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
            raise EstimatorError(f"disturbance config: warmup_s must be a number >= 0, got {v!r}")


def _finite(a: FloatArray) -> bool:
    """Whether every element of the small float array a is finite: one Python sum (a NaN or
    an inf, or an overflow, makes it not finite; then element by element)."""
    return math.isfinite(sum(a.ravel().tolist())) or bool(np.isfinite(a).all())


class DisturbanceObserver:
    """update() each tick with the estimate and the command in force; the output is the
    acceleration (3,), world ENU, that the model lacks. `skipped` counts updates whose inputs
    were not finite (they change nothing)."""

    def __init__(self, model: Any, config: DisturbanceConfig | None = None) -> None:
        self.model = model
        self.config = config or DisturbanceConfig()
        self.skipped = 0
        self.reset()

    def reset(self) -> None:
        self._d = [0.0, 0.0, 0.0]  # (plain floats: three numbers a tick, no array calls)
        self._t: float | None = None
        self._t0: float | None = None

    @property
    def value(self) -> FloatArray:
        """The current output (a copy); zero before warmup_s."""
        if self._t is None or self._t0 is None or self._t - self._t0 < self.config.warmup_s:
            return np.zeros(3)
        return np.array(self._d)

    def update(
        self,
        t_s: float,
        x: FloatArray,
        acceleration: FloatArray | None,
        u: FloatArray,
        heading_rad: float,
    ) -> FloatArray:
        """Fold in the difference at t_s between the estimated acceleration and the model's at
        the estimated state x under the command u in force, at yaw heading_rad; the output."""
        if acceleration is None:
            self.skipped += 1
            return self.value
        a = np.asarray(acceleration, dtype=float)
        xa = np.asarray(x, dtype=float)
        ua = np.asarray(u, dtype=float)
        if not (
            math.isfinite(t_s)
            and math.isfinite(heading_rad)
            and _finite(a)
            and _finite(xa)
            and _finite(ua)
        ):
            self.skipped += 1
            return self.value
        r = (a - self.model.world_acceleration(xa, ua, heading_rad)).tolist()
        if len(r) != 3 or (not math.isfinite(sum(r)) and not all(map(math.isfinite, r))):
            self.skipped += 1
            return self.value
        if self._t is None:
            self._t0 = t_s
            self._d = [0.0, 0.0, 0.0]
        else:
            dt = t_s - self._t
            if dt <= 0.0:  # the same moment again (or an older one): nothing new
                return self.value
            k = 1.0 - math.exp(-dt / self.config.time_constant_s)
            d = [di + k * (ri - di) for di, ri in zip(self._d, r, strict=True)]
            top = self.config.max_m_s2
            # the bound: numpy's norm (its own rounding) only where it can matter
            if d[0] * d[0] + d[1] * d[1] + d[2] * d[2] > top * top * (1.0 - 1e-9):
                n = float(np.linalg.norm(np.array(d)))
                if n > top:
                    scale = top / n
                    d = [di * scale for di in d]
            self._d = d
        self._t = t_s
        return self.value
