"""The drivers' one base exception and its kinds."""

from __future__ import annotations


class DriverError(Exception):
    """Base of every error a driver raises."""


class UriError(DriverError, ValueError):
    """A URI that names no known driver or has a bad part; the message says which."""


class CommandRejected(DriverError):
    """A vehicle refused or did not confirm a command; `result` says how."""

    def __init__(self, command: str, result: str) -> None:
        super().__init__(f"{command}: {result}")
        self.command = command
        self.result = result


class LinkLost(DriverError):
    """The vehicle stopped answering."""
