"""The simulated vehicle: a pure core (`SimVehicle`) that integrates a plant's true dynamics
with the imperfections of a real flight, used by the emulators and the closed-loop tools."""

from drivers.sim.core import Plant, SimConfig, SimVehicle

__all__ = ["Plant", "SimConfig", "SimVehicle"]
