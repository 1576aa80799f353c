"""A predicted path in the world frame, with its input sensitivities computed on demand."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

FloatArray = np.ndarray


class WorldPrediction:
    """A prediction turned into the world frame.

    times (K+1,); positions, velocities (K+1, 3) world ENU; the input sensitivities are kept in
    the heading frame and turned on demand by gp(k) and gv(k) (3, m), which the filter needs
    at one or two steps only. They are computed on first use: most paths the filter predicts
    are only checked for contact (the operator's clear path, the last iterate).
    """

    __slots__ = ("_gp", "_gv", "_load", "positions", "rotation", "times", "velocities")

    def __init__(
        self,
        times: FloatArray,
        positions: FloatArray,
        velocities: FloatArray,
        rotation: FloatArray,
        load: Callable[[], tuple[FloatArray, FloatArray]],
    ) -> None:
        self.times = times
        self.positions = positions
        self.velocities = velocities
        self.rotation = rotation
        self._gp: FloatArray | None = None
        self._gv: FloatArray | None = None
        self._load = load

    @property
    def heading_gp(self) -> FloatArray:
        """d p(t_k) / d u for every k, heading frame (K+1, 3, m)."""
        if self._gp is None:
            self._gp, self._gv = self._load()
        return self._gp

    @property
    def heading_gv(self) -> FloatArray:
        """d v(t_k) / d u for every k, heading frame (K+1, 3, m)."""
        if self._gv is None:
            self._gp, self._gv = self._load()
        return self._gv

    def gp(self, k: int) -> FloatArray:
        """d p(t_k) / d u in the world frame (G(t_k) of eq. 3.7), (3, m)."""
        return np.asarray(self.rotation @ self.heading_gp[k])

    def gv(self, k: int) -> FloatArray:
        """d v(t_k) / d u in the world frame, (3, m)."""
        return np.asarray(self.rotation @ self.heading_gv[k])
