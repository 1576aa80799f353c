"""The one exception family of the avoidance core."""


class AvoidanceError(Exception):
    """Base class of every error the avoidance core raises."""


class InvalidInputError(AvoidanceError, ValueError):
    """A state, input or parameter is not finite, has the wrong shape, or is out of range."""


class WorldError(AvoidanceError, ValueError):
    """An obstacle description cannot be used (wrong shape, non-finite coordinates)."""


class NonFinitePathError(AvoidanceError):
    """A predicted path holds a NaN or an inf before any contact: it cannot be called clear.

    first_index: the first point that is not finite."""

    def __init__(self, first_index: int) -> None:
        super().__init__(f"the path is not finite from point {first_index} on")
        self.first_index = first_index
