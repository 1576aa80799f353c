"""The ground-station application: CLI, configuration and the wiring of the control loop."""

__version__ = "0.1.0"
