"""Pure state estimation (no I/O, time is an argument): the vehicle's position and velocity
from noisy, late measurements (estimation.kinematic), the state each vehicle model needs
with the attitude predicted to the tick (estimation.state), and its velocity response identified
from a logged flight (estimation.identify)."""

from estimation.disturbance import DisturbanceConfig, DisturbanceObserver
from estimation.identify import IdentificationError, VelocityFit, fit_velocity_response
from estimation.kinematic import Estimate, EstimatorConfig, EstimatorError, KinematicEstimator
from estimation.state import (
    AttitudeConfig,
    StateAssembler,
    StateEstimate,
    heading_relative,
    quaternion_from,
)

__all__ = [
    "AttitudeConfig",
    "DisturbanceConfig",
    "DisturbanceObserver",
    "Estimate",
    "EstimatorConfig",
    "EstimatorError",
    "IdentificationError",
    "KinematicEstimator",
    "StateAssembler",
    "StateEstimate",
    "VelocityFit",
    "fit_velocity_response",
    "heading_relative",
    "quaternion_from",
]
