"""SDL's own virtual joystick (SDL_JoystickAttachVirtualEx) dressed as an Xbox 360 pad: a
real device to SDL, headless, for tests and for trying the ground station without a pad.
Its axes and buttons follow SDL's GameController order; rumble requests are recorded."""

from __future__ import annotations

import ctypes
from typing import Any

from drivers.errors import DriverError
from drivers.gamepad.mapping import AXES, BUTTONS
from drivers.gamepad.sdl import load_sdl, release_sdl

XBOX360_VENDOR = 0x045E
XBOX360_PRODUCT = 0x028E


class VirtualPad:
    def __init__(self, name: str = "Virtual Xbox 360 pad", rumble: bool = True) -> None:
        self.name = name
        self.rumbles: list[tuple[int, int]] = []
        self._sdl: Any = None
        self._joy: Any = None
        self.device_index: int | None = None
        self._want_rumble = rumble
        self._callback: Any = None

    def attach(self) -> VirtualPad:
        sdl2 = self._sdl = load_sdl()
        desc = sdl2.SDL_VirtualJoystickDesc()
        desc.version = sdl2.SDL_VIRTUAL_JOYSTICK_DESC_VERSION
        desc.type = sdl2.SDL_JOYSTICK_TYPE_GAMECONTROLLER
        desc.naxes = len(AXES)
        desc.nbuttons = len(BUTTONS)
        desc.nhats = 0
        desc.vendor_id = XBOX360_VENDOR
        desc.product_id = XBOX360_PRODUCT
        desc.name = self.name.encode()
        if self._want_rumble:
            rumble_type = dict(sdl2.SDL_VirtualJoystickDesc._fields_)["Rumble"]

            def on_rumble(_userdata: object, low: int, high: int) -> int:
                self.rumbles.append((int(low), int(high)))
                return 0

            self._callback = rumble_type(on_rumble)  # kept: SDL holds only the pointer
            desc.Rumble = self._callback
        index = sdl2.SDL_JoystickAttachVirtualEx(ctypes.byref(desc))
        if index < 0:
            raise DriverError(f"SDL cannot attach a virtual pad: {sdl2.SDL_GetError().decode()}")
        self.device_index = int(index)
        self._joy = sdl2.SDL_JoystickOpen(index)
        return self

    def axis(self, name: str, value: float) -> None:
        """Set an axis, value in [-1, 1] (SDL's convention: y positive down)."""
        raw = int(max(-32768, min(32767, round(value * 32767))))
        self._sdl.SDL_JoystickSetVirtualAxis(self._joy, AXES.index(name), raw)

    def button(self, name: str, down: bool) -> None:
        self._sdl.SDL_JoystickSetVirtualButton(self._joy, BUTTONS.index(name), 1 if down else 0)

    def detach(self) -> None:
        """Unplug it."""
        if self._joy is not None:
            self._sdl.SDL_JoystickClose(self._joy)
            self._joy = None
        if self.device_index is not None:
            # the virtual device's index is where it was attached; find it by name again
            for i in range(self._sdl.SDL_NumJoysticks()):
                if self._sdl.SDL_JoystickIsVirtual(i):
                    name = (self._sdl.SDL_JoystickNameForIndex(i) or b"").decode()
                    if name == self.name:
                        self._sdl.SDL_JoystickDetachVirtual(i)
                        break
            self.device_index = None
            release_sdl(self._sdl)
