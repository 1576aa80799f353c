"""The operator's gamepad: a pure mapping (drivers.gamepad.mapping) and SDL2's GameController
API behind it (drivers.gamepad.sdl)."""

from drivers.gamepad.mapping import (
    GamepadEvent,
    GamepadMapping,
    GamepadReading,
    MappingError,
    load_mapping,
    rumble_strength,
)

__all__ = [
    "GamepadEvent",
    "GamepadMapping",
    "GamepadReading",
    "MappingError",
    "load_mapping",
    "rumble_strength",
]
