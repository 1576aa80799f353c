"""The simulated vehicle, the project's one simulator: a pure core (`SimVehicle`) that
integrates a plant's true dynamics with the imperfections of a real flight, and its flight
modes (`SimFlight`), used by the `sim://` driver, the emulators, the scenarios and the
campaign."""

from drivers.sim.core import Plant, Sample, SimConfig, SimVehicle
from drivers.sim.flight import SimFlight

__all__ = ["Plant", "Sample", "SimConfig", "SimFlight", "SimVehicle"]
