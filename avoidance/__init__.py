"""The avoidance core: models, prediction, world, collision query, solver and filter.

Pure numpy/scipy (with numba kernels): no I/O, no clocks, no sockets.
"""

from avoidance.errors import AvoidanceError, InvalidInputError, WorldError
from avoidance.filter import (
    Constraint,
    Decision,
    FilterConfig,
    FilterStatus,
    SafetyFilter,
    WorldPrediction,
)
from avoidance.models import (
    ArDroneModel,
    ArDroneParams,
    LinearModel,
    Prediction,
    RK4Model,
    VehicleModel,
    VelocityModel,
    VelocityParams,
    linear_ardrone_model,
    make_model,
)
from avoidance.qp import MinNormSolver, QPResult
from avoidance.world import (
    Contact,
    LabLayout,
    World,
    box,
    lab,
    plane,
    prism,
    rectangle,
    room,
)

__all__ = [
    "ArDroneModel",
    "ArDroneParams",
    "AvoidanceError",
    "Constraint",
    "Contact",
    "Decision",
    "FilterConfig",
    "FilterStatus",
    "InvalidInputError",
    "LabLayout",
    "LinearModel",
    "MinNormSolver",
    "Prediction",
    "QPResult",
    "RK4Model",
    "SafetyFilter",
    "VehicleModel",
    "VelocityModel",
    "VelocityParams",
    "World",
    "WorldError",
    "WorldPrediction",
    "box",
    "lab",
    "linear_ardrone_model",
    "make_model",
    "plane",
    "prism",
    "rectangle",
    "room",
]
