"""What the filter answers: a Decision per call, its status, and the halfspaces it used."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

FloatArray = np.ndarray


class FilterStatus(enum.Enum):
    """How a decision came about."""

    FREE = "free"  # the operator's own path is clear: the input goes out unchanged
    CONSTRAINED = "constrained"  # the input was changed and the new path is clear
    INFEASIBLE = "infeasible"  # no bounded input meets every constraint: least violation
    UNRESOLVED = "unresolved"  # the iteration limit came with a contact still on the path
    # a predicted path or its sensitivities held a NaN or an inf: nothing could be cleared,
    # and u_safe is the hover input (the caller's policy decides what flies)
    NONFINITE = "nonfinite"

    @property
    def cleared(self) -> bool:
        """Whether u_safe's path was checked clear (FREE or CONSTRAINED)."""
        return self in (FilterStatus.FREE, FilterStatus.CONSTRAINED)


@dataclass(frozen=True)
class Constraint:
    """One halfspace a^T du >= b on the change of input (eq. 3.10), and where it came from.

    kind: "position" (eq. 3.9: n^T p(t_eval) >= c) or "velocity" (n^T v(tau) >= 0);
    point: the touched point on the obstacle (3,) m; normal: unit (3,) into free space;
    offset_m: c, the plane n^T p = c at the clearance; contact_time_s: when the path touched;
    eval_time_s: the time the constraint applies to; a (m,), b: the halfspace.
    """

    kind: str
    point: FloatArray
    normal: FloatArray
    offset_m: float
    contact_time_s: float
    eval_time_s: float
    a: FloatArray
    b: float


@dataclass(frozen=True)
class Decision:
    """The filter's answer for one tick.

    u_operator: the input as given; u_safe: the input to send; changed: u_safe differs;
    clipped: the operator's input was outside the bounds; status: see FilterStatus;
    constraints: every halfspace used; times (K+1,); nominal_path, safe_path (K+1, 3): the
    predicted positions for the operator's input and for u_safe, world frame (p(t, 0) and
    p(t, du), Fig. 4.5); iterations: solves made; max_violation_m: the largest violation left
    (0 unless INFEASIBLE); searched: the answer came from a search on real paths rather than
    the halfspaces' solve; smoothed: the correction was eased toward the last call's
    (FilterConfig.smooth_step), and u_safe is that eased input, its path clear (or, where no
    input within the step is, within FilterConfig.smooth_tolerance_m of the clearance, or no
    deeper than the brake it replaced: the status is then CONSTRAINED).
    """

    u_operator: FloatArray
    u_safe: FloatArray
    changed: bool
    clipped: bool
    status: FilterStatus
    constraints: tuple[Constraint, ...]
    times: FloatArray
    nominal_path: FloatArray
    safe_path: FloatArray
    iterations: int
    max_violation_m: float
    searched: bool = False
    smoothed: bool = False

    @property
    def delta_u(self) -> FloatArray:
        return np.asarray(self.u_safe - self.u_operator)
