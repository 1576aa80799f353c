"""The one exception family of the avoidance core."""


class AvoidanceError(Exception):
    """Base class of every error the avoidance core raises."""


class InvalidInputError(AvoidanceError, ValueError):
    """A state, input or parameter is not finite, has the wrong shape, or is out of range."""


class WorldError(AvoidanceError, ValueError):
    """An obstacle description cannot be used (wrong shape, non-finite coordinates)."""
