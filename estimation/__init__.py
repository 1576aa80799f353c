"""Pure state estimation (no I/O, time is an argument): the vehicle's position and velocity
from noisy, late measurements (estimation.kinematic)."""

from estimation.kinematic import Estimate, EstimatorConfig, EstimatorError, KinematicEstimator

__all__ = ["Estimate", "EstimatorConfig", "EstimatorError", "KinematicEstimator"]
