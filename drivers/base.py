"""The contract every vehicle driver keeps, whatever it talks to.

A driver takes the filter's input in the units of the vehicle's model (`input_names`, within
[`u_min`, `u_max`]) and its own wire format stays inside it. `send()` only records the latest
command: the driver's own loop streams it at the rate its vehicle needs, and sends hover when
nothing newer came for `command_timeout_s`. `close()` sends neutral, then lands.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from types import TracebackType
from typing import Self

import numpy as np

from drivers.errors import DriverError
from drivers.types import Telemetry

FloatArray = np.ndarray


@dataclass(frozen=True)
class Command:
    """A command for the vehicle: u (n_u,) in the model's units, a yaw rate (rad/s,
    counter-clockwise seen from above), and the time it was made (caller's clock)."""

    u: FloatArray
    yaw_rate_rad_s: float
    t_s: float


class VehicleDriver(ABC):
    """A vehicle behind some link. Subclasses set the class attributes and the methods."""

    scheme: str
    input_names: tuple[str, ...]
    u_min: FloatArray
    u_max: FloatArray
    max_yaw_rate_rad_s: float = 1.0

    def checked(self, u: object, yaw_rate_rad_s: float, now: float) -> Command:
        """u as a Command, or DriverError when it is not finite or out of bounds: NaN or
        out-of-range inputs never reach a vehicle."""
        arr = np.asarray(u, dtype=float)
        if arr.shape != self.u_min.shape:
            raise DriverError(
                f"{self.scheme}: command must have {self.u_min.size} values "
                f"({', '.join(self.input_names)}), got shape {arr.shape}"
            )
        if not np.all(np.isfinite(arr)) or not math.isfinite(yaw_rate_rad_s):
            raise DriverError(f"{self.scheme}: command is not finite: {arr.tolist()}")
        tol = 1e-9
        if np.any(arr < self.u_min - tol) or np.any(arr > self.u_max + tol):
            raise DriverError(
                f"{self.scheme}: command {arr.tolist()} outside [{self.u_min.tolist()}, "
                f"{self.u_max.tolist()}]"
            )
        if abs(yaw_rate_rad_s) > self.max_yaw_rate_rad_s + tol:
            raise DriverError(
                f"{self.scheme}: yaw rate {yaw_rate_rad_s} beyond {self.max_yaw_rate_rad_s} rad/s"
            )
        return Command(np.clip(arr, self.u_min, self.u_max), float(yaw_rate_rad_s), now)

    @abstractmethod
    async def open(self) -> None:
        """Connect and configure; raises DriverError when the vehicle does not answer."""

    @abstractmethod
    async def close(self) -> None:
        """Neutral, then land (when airborne), then release the link."""

    @abstractmethod
    async def takeoff(self) -> None: ...

    @abstractmethod
    async def land(self) -> None: ...

    @abstractmethod
    async def emergency(self) -> None:
        """Cut the motors now."""

    @abstractmethod
    def send(self, u: object, yaw_rate_rad_s: float = 0.0) -> None:
        """Make u (checked) the command the driver streams from now on."""

    @abstractmethod
    def hover(self) -> None:
        """Stream the hover command from now on."""

    @property
    @abstractmethod
    def telemetry(self) -> Telemetry | None:
        """The latest state report, None before the first."""

    @abstractmethod
    async def next_telemetry(self, timeout_s: float) -> Telemetry:
        """Wait for the next state report; DriverError after timeout_s."""

    async def __aenter__(self) -> Self:
        await self.open()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        """Leaving the block, on an error or a cancellation too: close() (hover, then land)."""
        await self.close()
