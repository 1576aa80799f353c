"""From a gamepad's axes and buttons to the operator's sticks and commands: pure.

Axes and buttons carry SDL's GameController names (`leftx`, `lefty`, `rightx`, `righty`,
`lefttrigger`, `righttrigger`; `a`, `b`, `x`, `y`, `back`, `guide`, `start`, `leftstick`,
`rightstick`, `leftshoulder`, `rightshoulder`, `dpup`, `dpdown`, `dpleft`, `dpright`), so an
Xbox 360 pad and every pad in SDL's mapping database read alike. SDL's stick y axes are
positive down; an axis map's `invert` turns a stick pushed forward or up into +1.

The default is mode 2, as most pilots fly: the left stick is throttle (up/down) and yaw, the
right stick pitch (forward/back) and roll. Each axis has a dead zone (inside it the stick is
0; outside, it rises linearly from 0 to 1 at full stick) and an expo (0 linear, 1 cubic:
finer control near centre, the same full stick).

Buttons (defaults): `a` take off, `b` land, `back` emergency (motors off at once); avoidance
off needs both shoulder buttons held together for `avoidance_hold_s` (a single press never
turns it off), `y` turns it back on. The mapping is read from TOML:

```toml
[gamepad]
avoidance_hold_s = 1.0
takeoff = "a"
[gamepad.roll]
axis = "rightx"
invert = false
deadzone = 0.08
expo = 0.3
```
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

AXES = ("leftx", "lefty", "rightx", "righty", "lefttrigger", "righttrigger")
BUTTONS = (
    "a",
    "b",
    "x",
    "y",
    "back",
    "guide",
    "start",
    "leftstick",
    "rightstick",
    "leftshoulder",
    "rightshoulder",
    "dpup",
    "dpdown",
    "dpleft",
    "dpright",
)
STICKS = ("roll", "pitch", "throttle", "yaw")


class MappingError(ValueError):
    """A bad gamepad mapping; the message names the file and the key."""


@dataclass(frozen=True)
class AxisMap:
    axis: str
    invert: bool = False
    deadzone: float = 0.08
    expo: float = 0.0

    def shape(self, raw: float) -> float:
        """The stick's value in [-1, 1] from the axis's raw value in [-1, 1]."""
        v = -raw if self.invert else raw
        v = max(-1.0, min(1.0, v))
        a = abs(v)
        if a <= self.deadzone:
            return 0.0
        x = (a - self.deadzone) / (1.0 - self.deadzone)
        x = (1.0 - self.expo) * x + self.expo * x**3
        return math.copysign(min(1.0, x), v)


@dataclass(frozen=True)
class GamepadMapping:
    roll: AxisMap = field(default_factory=lambda: AxisMap("rightx"))
    pitch: AxisMap = field(default_factory=lambda: AxisMap("righty", invert=True))
    throttle: AxisMap = field(default_factory=lambda: AxisMap("lefty", invert=True))
    yaw: AxisMap = field(default_factory=lambda: AxisMap("leftx"))
    takeoff: str = "a"
    land: str = "b"
    emergency: str = "back"
    avoidance_off: tuple[str, ...] = ("leftshoulder", "rightshoulder")
    avoidance_on: str = "y"
    avoidance_hold_s: float = 1.0

    def sticks(self, axes: Mapping[str, float]) -> dict[str, float]:
        return {
            name: getattr(self, name).shape(axes.get(getattr(self, name).axis, 0.0))
            for name in STICKS
        }


def _where(path: Path | None) -> str:
    return str(path) if path is not None else "the gamepad mapping"


def _axis_map(raw: object, key: str, path: Path | None, base: AxisMap) -> AxisMap:
    where = _where(path)
    if not isinstance(raw, dict):
        raise MappingError(f"{where}: gamepad.{key} must be a table (axis, invert, ...)")
    known = {f.name for f in fields(AxisMap)}
    for k in raw:
        if k not in known:
            raise MappingError(
                f"{where}: unknown key gamepad.{key}.{k}; known: {', '.join(sorted(known))}"
            )
    m = replace(base, **raw)
    if m.axis not in AXES:
        raise MappingError(
            f"{where}: gamepad.{key}.axis {m.axis!r} is not one of {', '.join(AXES)}"
        )
    if not isinstance(m.invert, bool):
        raise MappingError(f"{where}: gamepad.{key}.invert must be true or false")
    for name, lo, hi in (("deadzone", 0.0, 0.5), ("expo", 0.0, 1.0)):
        v = getattr(m, name)
        if isinstance(v, bool) or not isinstance(v, int | float) or not lo <= v <= hi:
            raise MappingError(f"{where}: gamepad.{key}.{name} must be in [{lo}, {hi}], got {v!r}")
    return replace(m, deadzone=float(m.deadzone), expo=float(m.expo))


def _button(raw: object, key: str, path: Path | None) -> str:
    if raw not in BUTTONS:
        raise MappingError(
            f"{_where(path)}: gamepad.{key} {raw!r} is not a button: {', '.join(BUTTONS)}"
        )
    return str(raw)


def mapping_from_dict(table: Mapping[str, object], path: Path | None = None) -> GamepadMapping:
    """The mapping from the `[gamepad]` table's contents; MappingError naming the key."""
    m = GamepadMapping()
    known = {f.name for f in fields(GamepadMapping)}
    changes: dict[str, object] = {}
    for key, raw in table.items():
        if key not in known:
            raise MappingError(
                f"{_where(path)}: unknown key gamepad.{key}; known: {', '.join(sorted(known))}"
            )
        if key in STICKS:
            changes[key] = _axis_map(raw, key, path, getattr(m, key))
        elif key == "avoidance_off":
            if not isinstance(raw, list) or not 1 <= len(raw) <= 4:
                raise MappingError(f"{_where(path)}: gamepad.avoidance_off is a list of buttons")
            chord = tuple(_button(b, "avoidance_off", path) for b in raw)
            changes[key] = chord
        elif key == "avoidance_hold_s":
            if isinstance(raw, bool) or not isinstance(raw, int | float) or not 0.2 <= raw <= 5:
                raise MappingError(
                    f"{_where(path)}: gamepad.avoidance_hold_s must be 0.2 to 5 s, got {raw!r}"
                )
            changes[key] = float(raw)
        else:
            changes[key] = _button(raw, key, path)
    m = replace(m, **changes)  # type: ignore[arg-type]
    used = [m.takeoff, m.land, m.emergency, m.avoidance_on]
    if len(set(used)) != len(used):
        raise MappingError(
            f"{_where(path)}: gamepad buttons take off, land, emergency and "
            "avoidance on must be four different buttons"
        )
    if m.emergency in m.avoidance_off or m.takeoff in m.avoidance_off:
        raise MappingError(
            f"{_where(path)}: gamepad.avoidance_off must not include the "
            "emergency or take-off button"
        )
    return m


def load_mapping(path: str | Path) -> GamepadMapping:
    """The `[gamepad]` table of a TOML file (the whole file when it has no such table)."""
    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text())
    except OSError as exc:
        raise MappingError(f"{p}: cannot read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise MappingError(f"{p}: not TOML: {exc}") from None
    table = doc.get("gamepad", doc)
    if not isinstance(table, dict):
        raise MappingError(f"{p}: gamepad must be a table")
    return mapping_from_dict(table, p)


@dataclass(frozen=True)
class GamepadEvent:
    """What the operator asked for with a button: takeoff, land, emergency, avoidance_off,
    avoidance_on; or what happened to the pad: connected, lost."""

    kind: str
    t_s: float


class ButtonLogic:
    """Press edges and held chords to events, with the time passed in."""

    def __init__(self, mapping: GamepadMapping) -> None:
        self.mapping = mapping
        self._down: frozenset[str] = frozenset()
        self._chord_since: float | None = None
        self._chord_fired = False

    def update(self, down: frozenset[str], now: float) -> list[GamepadEvent]:
        m = self.mapping
        pressed = down - self._down
        self._down = down
        out = [
            GamepadEvent(kind, now)
            for kind in ("emergency", "takeoff", "land")
            if getattr(m, kind) in pressed
        ]
        if m.avoidance_on in pressed:
            out.append(GamepadEvent("avoidance_on", now))
        if all(b in down for b in m.avoidance_off):
            if self._chord_since is None:
                self._chord_since = now
            if not self._chord_fired and now - self._chord_since >= m.avoidance_hold_s:
                self._chord_fired = True
                out.append(GamepadEvent("avoidance_off", now))
        else:
            self._chord_since = None
            self._chord_fired = False
        return out

    def reset(self) -> None:
        """The pad went away: nothing is held any more."""
        self._down = frozenset()
        self._chord_since = None
        self._chord_fired = False


@dataclass(frozen=True)
class GamepadReading:
    """The sticks in [-1, 1] (roll right, pitch forward, throttle up, yaw right positive),
    the buttons held, when it was read (the caller's clock)."""

    t_s: float
    roll: float
    pitch: float
    throttle: float
    yaw: float
    buttons: frozenset[str] = frozenset()


RUMBLE_DEADBAND = 0.02
RUMBLE_FULL = 0.5


def rumble_strength(override: float) -> float:
    """How hard to rumble, 0 to 1, for how much the filter changed the operator's command
    (|Δu| over the input's range, 0 to 1): nothing below 2 %, then proportional, full at
    50 %. The haptic feedback the thesis names as future work: the operator feels the wall
    before seeing the vehicle stop."""
    if not math.isfinite(override) or override <= RUMBLE_DEADBAND:
        return 0.0
    return min(1.0, (override - RUMBLE_DEADBAND) / (RUMBLE_FULL - RUMBLE_DEADBAND))
