"""Pure state estimation (no I/O, time is an argument): the vehicle's position and velocity
from noisy, late measurements (estimation.kinematic), and its velocity response identified
from a logged flight (estimation.identify)."""

from estimation.identify import IdentificationError, VelocityFit, fit_velocity_response
from estimation.kinematic import Estimate, EstimatorConfig, EstimatorError, KinematicEstimator

__all__ = [
    "Estimate",
    "EstimatorConfig",
    "EstimatorError",
    "IdentificationError",
    "KinematicEstimator",
    "VelocityFit",
    "fit_velocity_response",
]
