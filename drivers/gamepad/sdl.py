"""The gamepad on SDL2's GameController API (pysdl2, with the library from pysdl2-dll):
``gamepad://INDEX`` or ``gamepad://NAME[?mapping=FILE.toml&rate=HZ]``.

- INDEX: the n-th game controller SDL sees (0 the first); NAME: the first whose name contains
  it, case-insensitively (`gamepad://xbox`).
- mapping: a TOML file with a `[gamepad]` table (drivers.gamepad.mapping); default mode 2.
- rate: how often SDL's events are pumped on the event loop (default 200 Hz): a timer on the
  loop, no thread; each pump takes microseconds.

Hot-plug: a pad unplugged is reported at once (`connected` False, a `lost` event, `latest`
None: the ground station must not keep flying on the last sticks); when a pad of the same
kind (the same SDL GUID) or, for a NAME, any matching one comes back, it is opened again
(`connected` event). Rumble, where the pad has it, is set from how much the filter overrides
(`feedback`), for 200 ms at a time, so it stops by itself if the ground station stops.
"""

from __future__ import annotations

import asyncio
import ctypes
import os
import warnings
from collections import deque
from typing import Any

from drivers.errors import DriverError, UriError
from drivers.gamepad.mapping import (
    AXES,
    BUTTONS,
    ButtonLogic,
    GamepadEvent,
    GamepadMapping,
    GamepadReading,
    MappingError,
    load_mapping,
    rumble_strength,
)
from drivers.uri import Query

RUMBLE_MS = 200
_sdl_users = 0


def load_sdl() -> Any:
    """The sdl2 module, with SDL's subsystems for game controllers started (once a process).
    No window is opened; SDL_VIDEODRIVER defaults to `dummy` so it runs headless."""
    global _sdl_users
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # pysdl2 says where its library came from
            import sdl2
    except ImportError as exc:
        raise DriverError(
            f"the gamepad needs pysdl2 and pysdl2-dll (pip install pysdl2 pysdl2-dll): {exc}"
        ) from None
    if _sdl_users == 0:
        sdl2.SDL_SetHint(sdl2.SDL_HINT_JOYSTICK_ALLOW_BACKGROUND_EVENTS, b"1")
        flags = sdl2.SDL_INIT_GAMECONTROLLER | sdl2.SDL_INIT_JOYSTICK | sdl2.SDL_INIT_EVENTS
        if sdl2.SDL_Init(flags) != 0:
            raise DriverError(f"SDL could not start: {sdl2.SDL_GetError().decode()}")
    _sdl_users += 1
    return sdl2


def release_sdl(sdl2: Any) -> None:
    global _sdl_users
    _sdl_users -= 1
    if _sdl_users == 0:
        sdl2.SDL_QuitSubSystem(sdl2.SDL_INIT_GAMECONTROLLER | sdl2.SDL_INIT_JOYSTICK)


def controllers(sdl2: Any) -> list[tuple[int, str, str]]:
    """(device index, name, GUID) of every game controller SDL sees now."""
    sdl2.SDL_PumpEvents()
    out = []
    for i in range(sdl2.SDL_NumJoysticks()):
        if not sdl2.SDL_IsGameController(i):
            continue
        name = (sdl2.SDL_GameControllerNameForIndex(i) or b"?").decode("utf-8", "replace")
        out.append((i, name, _guid(sdl2, i)))
    return out


def _guid(sdl2: Any, index: int) -> str:
    guid = sdl2.SDL_JoystickGetDeviceGUID(index)
    buf = ctypes.create_string_buffer(33)
    sdl2.SDL_JoystickGetGUIDString(guid, buf, 33)
    return buf.value.decode()


class Gamepad:
    scheme = "gamepad"

    def __init__(self, uri: str, mapping: GamepadMapping | None = None) -> None:
        q = Query(uri, "gamepad", {"mapping", "rate"})
        sel = (q.parts.netloc + q.parts.path).strip("/")
        if not sel:
            raise UriError(f"{uri}: no pad named (gamepad://0 for the first, or a name)")
        self.uri = uri
        self.index: int | None = int(sel) if sel.isdigit() else None
        self.name_part: str | None = None if sel.isdigit() else sel.lower()
        path = q.text("mapping")
        if mapping is None and path is not None:
            try:
                mapping = load_mapping(path)
            except MappingError as exc:
                raise UriError(f"{uri}: {exc}") from None
        self.mapping = mapping or GamepadMapping()
        self.period_s = 1.0 / q.number("rate", 200.0, 10.0, 1000.0)
        self.buttons = ButtonLogic(self.mapping)
        self.name: str | None = None
        self.guid: str | None = None
        self.has_rumble = False
        self.latest: GamepadReading | None = None
        self.counts: dict[str, int] = {"pumps": 0, "lost": 0, "reconnected": 0, "rumbles": 0}
        self._events: deque[GamepadEvent] = deque(maxlen=256)
        self._event_waiters = asyncio.Event()
        self._sdl: Any = None
        self._gc: Any = None
        self._instance: int | None = None
        self._timer: asyncio.TimerHandle | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._rumble: tuple[float, float] = (0.0, -1.0)  # strength, when last sent

    @property
    def connected(self) -> bool:
        return self._gc is not None

    async def open(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._sdl = load_sdl()
        found = controllers(self._sdl)
        pick = self._select(found)
        if pick is None:
            release_sdl(self._sdl)
            self._sdl = None
            seen = "; ".join(f"{i}: {n}" for i, n, _ in found) or "none"
            raise DriverError(f"{self.uri}: no such gamepad connected (SDL sees: {seen})")
        self._attach(pick)
        self._pump()

    def _select(self, found: list[tuple[int, str, str]]) -> int | None:
        if self.guid is not None:  # a reconnect: the same kind of pad
            same = [i for i, _, g in found if g == self.guid]
            if same:
                return same[0]
            if self.name_part is None:
                return None
        if self.name_part is not None:
            named = [i for i, n, _ in found if self.name_part in n.lower()]
            return named[0] if named else None
        assert self.index is not None
        return found[self.index][0] if self.index < len(found) else None

    def _attach(self, device_index: int) -> None:
        sdl2 = self._sdl
        gc = sdl2.SDL_GameControllerOpen(device_index)
        if not gc:
            raise DriverError(f"{self.uri}: SDL cannot open it: {sdl2.SDL_GetError().decode()}")
        self._gc = gc
        joy = sdl2.SDL_GameControllerGetJoystick(gc)
        self._instance = int(sdl2.SDL_JoystickInstanceID(joy))
        self.name = (sdl2.SDL_GameControllerName(gc) or b"?").decode("utf-8", "replace")
        self.guid = _guid(sdl2, device_index)
        has = getattr(sdl2, "SDL_GameControllerHasRumble", None)
        self.has_rumble = bool(has(gc)) if has is not None else True

    def _detach(self, now: float) -> None:
        if self._gc is not None:
            self._sdl.SDL_GameControllerClose(self._gc)
        self._gc = None
        self._instance = None
        self.latest = None
        self.buttons.reset()
        self.counts["lost"] += 1
        self._emit(GamepadEvent("lost", now))

    def _emit(self, event: GamepadEvent) -> None:
        self._events.append(event)
        self._event_waiters.set()

    def _pump(self) -> None:
        """One pass of SDL's events, then the pad's state; rescheduled on the loop."""
        assert self._loop is not None
        sdl2 = self._sdl
        now = self._loop.time()
        self.counts["pumps"] += 1
        ev = sdl2.SDL_Event()
        while sdl2.SDL_PollEvent(ctypes.byref(ev)):
            if ev.type == sdl2.SDL_CONTROLLERDEVICEREMOVED:
                if self._instance is not None and ev.cdevice.which == self._instance:
                    self._detach(now)
            elif ev.type == sdl2.SDL_CONTROLLERDEVICEADDED and self._gc is None:
                pick = self._select(controllers(sdl2))
                if pick is not None:
                    self._attach(pick)
                    self.counts["reconnected"] += 1
                    self._emit(GamepadEvent("connected", now))
        if self._gc is not None:
            if not sdl2.SDL_GameControllerGetAttached(self._gc):
                self._detach(now)
            else:
                self._read(now)
        self._timer = self._loop.call_later(self.period_s, self._pump)

    def _read(self, now: float) -> None:
        sdl2, gc = self._sdl, self._gc
        axes = {}
        for i, name in enumerate(AXES):
            raw = sdl2.SDL_GameControllerGetAxis(gc, i)
            axes[name] = max(-1.0, min(1.0, raw / 32767.0))
        down = frozenset(
            name for i, name in enumerate(BUTTONS) if sdl2.SDL_GameControllerGetButton(gc, i)
        )
        s = self.mapping.sticks(axes)
        self.latest = GamepadReading(now, s["roll"], s["pitch"], s["throttle"], s["yaw"], down)
        for e in self.buttons.update(down, now):
            self._emit(e)

    def events(self) -> list[GamepadEvent]:
        """The events since the last call, oldest first."""
        out = list(self._events)
        self._events.clear()
        self._event_waiters.clear()
        return out

    async def next_events(self, timeout_s: float) -> list[GamepadEvent]:
        """Wait up to timeout_s for events; [] when none came."""
        if not self._events:
            try:
                async with asyncio.timeout(timeout_s):  # (not wait_for: see drivers.aio)
                    await self._event_waiters.wait()
            except TimeoutError:
                return []
        return self.events()

    def feedback(self, override: float) -> None:
        """Rumble for how much the filter changed the command (|Δu| / range, 0 to 1): see
        mapping.rumble_strength. Sent when it changes or every 100 ms while it lasts."""
        if self._gc is None or not self.has_rumble:
            return
        assert self._loop is not None
        strength = rumble_strength(override)
        last, when = self._rumble
        now = self._loop.time()
        if abs(strength - last) < 0.05 and (strength == 0.0 or now - when < 0.1):
            return
        lo = int(0xFFFF * strength)
        hi = int(0xFFFF * strength * strength)  # the small motor joins as it gets hard
        self._sdl.SDL_GameControllerRumble(self._gc, lo, hi, RUMBLE_MS)
        self.counts["rumbles"] += 1
        self._rumble = (strength, now)

    async def close(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        if self._sdl is not None:
            if self._gc is not None:
                if self.has_rumble:
                    self._sdl.SDL_GameControllerRumble(self._gc, 0, 0, 0)
                self._sdl.SDL_GameControllerClose(self._gc)
                self._gc = None
            release_sdl(self._sdl)
            self._sdl = None

    def status(self) -> dict[str, object]:
        r = self.latest
        return {
            "uri": self.uri,
            "name": self.name,
            "guid": self.guid,
            "connected": self.connected,
            "rumble": self.has_rumble,
            "sticks": None
            if r is None
            else {k: round(getattr(r, k), 3) for k in ("roll", "pitch", "throttle", "yaw")},
            "buttons": sorted(r.buttons) if r else [],
            "counts": dict(self.counts),
        }
