"""A fast exact test that an array holds only finite numbers (the checks of every tick)."""

from __future__ import annotations

import math

import numpy as np


def all_finite(a: np.ndarray) -> bool:
    """Whether every element of the float array a is finite. For the few numbers of a state
    or an input, one Python sum proves it (a NaN or an inf makes the sum one; Python floats
    overflow to inf without a warning), a quarter of np.isfinite(a).all()'s time; a sum that
    is not finite (an overflow of finite numbers included) is settled element by element."""
    if a.size <= 32 and math.isfinite(sum(a.ravel().tolist())):
        return True
    return bool(np.isfinite(a).all())
