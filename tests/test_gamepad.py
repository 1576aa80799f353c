"""The gamepad: the mapping's shapes and buttons (pure), then SDL2 itself with its virtual
joystick dressed as an Xbox 360 pad (headless, SDL_VIDEODRIVER=dummy): axes, buttons,
unplug and plug again, rumble, a missing pad."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from drivers.errors import DriverError, UriError
from drivers.gamepad.mapping import (
    AxisMap,
    ButtonLogic,
    GamepadMapping,
    MappingError,
    load_mapping,
    rumble_strength,
)

# --- pure --------------------------------------------------------------------------------------


def test_dead_zone_and_expo() -> None:
    a = AxisMap("leftx", deadzone=0.1, expo=0.0)
    assert a.shape(0.05) == 0.0 and a.shape(-0.1) == 0.0
    assert a.shape(0.55) == pytest.approx(0.5)
    assert a.shape(1.0) == 1.0 and a.shape(-1.0) == -1.0
    e = AxisMap("leftx", deadzone=0.0, expo=1.0)
    assert e.shape(0.5) == pytest.approx(0.125)  # cubic
    assert e.shape(1.0) == 1.0
    assert AxisMap("lefty", invert=True, deadzone=0.0).shape(-1.0) == 1.0
    assert AxisMap("leftx", deadzone=0.0).shape(1.7) == 1.0  # clipped


def test_mode_2_by_default() -> None:
    m = GamepadMapping()
    # right stick pushed forward (SDL: y negative) and right: pitch and roll; left up: climb
    s = m.sticks({"rightx": 1.0, "righty": -1.0, "lefty": -1.0, "leftx": -1.0})
    assert s == {"roll": 1.0, "pitch": 1.0, "throttle": 1.0, "yaw": -1.0}
    assert m.sticks({}) == {"roll": 0.0, "pitch": 0.0, "throttle": 0.0, "yaw": 0.0}


def test_mapping_from_toml(tmp_path: Path) -> None:
    f = tmp_path / "pad.toml"
    f.write_text(
        "[gamepad]\ntakeoff = 'start'\navoidance_hold_s = 2.0\n"
        "[gamepad.throttle]\naxis = 'righty'\ninvert = true\n"
        "[gamepad.pitch]\naxis = 'lefty'\ninvert = true\nexpo = 0.4\n"
    )
    m = load_mapping(f)
    assert (m.takeoff, m.avoidance_hold_s) == ("start", 2.0)
    assert m.throttle == AxisMap("righty", True, 0.08, 0.0)
    assert m.pitch.expo == 0.4 and m.roll == GamepadMapping().roll


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[gamepad]\ntakeof = 'a'\n", "unknown key gamepad.takeof"),
        ("[gamepad]\nland = 'z'\n", "gamepad.land 'z' is not a button"),
        ("[gamepad.roll]\naxis = 'wheel'\n", "gamepad.roll.axis 'wheel'"),
        ("[gamepad.roll]\naxis = 'rightx'\ndeadzone = 0.9\n", r"gamepad.roll.deadzone must be"),
        ("[gamepad.yaw]\nsign = -1\n", "unknown key gamepad.yaw.sign"),
        ("[gamepad]\nland = 'a'\n", "four different buttons"),
        ("[gamepad]\navoidance_off = ['back']\n", "must not include the emergency"),
        ("[gamepad]\navoidance_hold_s = 0\n", "avoidance_hold_s must be"),
        ("[gamepad\n", "not TOML"),
    ],
)
def test_a_bad_mapping_names_the_file_and_the_key(tmp_path: Path, text: str, message: str) -> None:
    f = tmp_path / "pad.toml"
    f.write_text(text)
    with pytest.raises(MappingError, match=message) as e:
        load_mapping(f)
    assert str(f) in str(e.value)


def test_buttons_give_events_on_the_press_and_avoidance_off_needs_a_held_chord() -> None:
    b = ButtonLogic(GamepadMapping(avoidance_hold_s=1.0))
    assert [e.kind for e in b.update(frozenset({"a"}), 0.0)] == ["takeoff"]
    assert b.update(frozenset({"a"}), 0.1) == []  # held: no repeat
    assert [e.kind for e in b.update(frozenset({"b", "back"}), 0.2)] == ["emergency", "land"]
    both = frozenset({"leftshoulder", "rightshoulder"})
    assert b.update(both, 1.0) == []
    assert b.update(both, 1.9) == []
    assert [e.kind for e in b.update(both, 2.0)] == ["avoidance_off"]
    assert b.update(both, 5.0) == []  # once per hold
    # a quick press of the chord, released, pressed again: the hold starts over
    assert b.update(frozenset({"leftshoulder"}), 5.1) == []
    assert b.update(both, 5.2) == [] and b.update(both, 6.1) == []
    assert [e.kind for e in b.update(both, 6.2)] == ["avoidance_off"]
    assert [e.kind for e in b.update(frozenset({"y"}), 7.0)] == ["avoidance_on"]


def test_rumble_is_proportional_to_the_override() -> None:
    assert rumble_strength(0.0) == 0.0 and rumble_strength(0.02) == 0.0
    assert rumble_strength(0.26) == pytest.approx(0.5)
    assert rumble_strength(0.5) == 1.0 and rumble_strength(3.0) == 1.0
    assert rumble_strength(float("nan")) == 0.0


# --- SDL, with its virtual joystick ------------------------------------------------------------


async def _pumps(pad: object, n: int = 3) -> None:
    """Until the pad's event pump has run n more times (bounded: 2 s)."""
    counts = pad.counts  # type: ignore[attr-defined]
    start = counts["pumps"]
    loop = asyncio.get_running_loop()
    deadline = loop.time() + 2.0
    # (SDL has no event for "my pump ran": its counter is what is watched, bounded)
    while counts["pumps"] < start + n and loop.time() < deadline:  # noqa: ASYNC110
        await asyncio.sleep(0.005)
    assert counts["pumps"] >= start + n, "the gamepad's pump did not run"


@pytest.mark.asyncio
async def test_a_virtual_xbox_pad_read_through_sdl() -> None:
    from drivers.gamepad.sdl import Gamepad
    from drivers.gamepad.virtual import VirtualPad

    vp = VirtualPad().attach()
    pad = Gamepad("gamepad://xbox")
    try:
        await pad.open()
        assert pad.connected and pad.name == "Virtual Xbox 360 pad"
        vp.axis("righty", -1.0)  # right stick forward
        vp.axis("rightx", 0.5)
        vp.axis("lefty", -0.3)
        await _pumps(pad)
        r = pad.latest
        assert r is not None
        assert r.pitch == pytest.approx(1.0, abs=1e-4)
        assert r.roll == pytest.approx((0.5 - 0.08) / 0.92, abs=1e-3)
        assert r.throttle == pytest.approx((0.3 - 0.08) / 0.92, abs=1e-3)
        assert r.yaw == 0.0
        vp.button("a", True)
        await _pumps(pad)
        vp.button("a", False)
        await _pumps(pad)
        assert [e.kind for e in pad.events()] == ["takeoff"]
        # rumble as the filter overrides: the pad's own rumble callback is called
        pad.feedback(0.5)
        pad.feedback(0.0)
        assert vp.rumbles[0] == (0xFFFF, 0xFFFF) and vp.rumbles[-1] == (0, 0)
        assert pad.status()["connected"] is True
    finally:
        await pad.close()
        vp.detach()


@pytest.mark.asyncio
async def test_a_pad_unplugged_is_reported_at_once_and_found_again() -> None:
    from drivers.gamepad.sdl import Gamepad
    from drivers.gamepad.virtual import VirtualPad

    vp = VirtualPad("Virtual pad one").attach()
    pad = Gamepad("gamepad://virtual pad one")
    try:
        await pad.open()
        vp.axis("righty", -1.0)
        await _pumps(pad)
        assert pad.latest is not None and pad.latest.pitch > 0.99
        vp.detach()
        await _pumps(pad, 2)
        assert not pad.connected
        assert pad.latest is None  # never the last sticks of a pad that is gone
        assert [e.kind for e in pad.events()] == ["lost"]
        vp = VirtualPad("Virtual pad one").attach()
        await _pumps(pad, 3)
        assert pad.connected
        assert [e.kind for e in pad.events()] == ["connected"]
        assert pad.counts["lost"] == 1 and pad.counts["reconnected"] == 1
    finally:
        await pad.close()
        vp.detach()


@pytest.mark.asyncio
async def test_a_chord_held_turns_avoidance_off_through_sdl() -> None:
    from drivers.gamepad.sdl import Gamepad
    from drivers.gamepad.virtual import VirtualPad

    vp = VirtualPad().attach()
    pad = Gamepad("gamepad://0", GamepadMapping(avoidance_hold_s=0.2))
    try:
        await pad.open()
        vp.button("leftshoulder", True)
        vp.button("rightshoulder", True)
        await _pumps(pad, 2)
        assert pad.events() == []  # pressed, not yet held
        events = await pad.next_events(2.0)
        assert [e.kind for e in events] == ["avoidance_off"]
    finally:
        await pad.close()
        vp.detach()


@pytest.mark.asyncio
async def test_no_pad_is_a_one_line_error() -> None:
    from drivers.gamepad.sdl import Gamepad

    with pytest.raises(DriverError, match=r"gamepad://7: no such gamepad connected \(SDL sees"):
        await Gamepad("gamepad://7").open()
    with pytest.raises(UriError, match="no pad named"):
        Gamepad("gamepad://")
    with pytest.raises(UriError, match="rate"):
        Gamepad("gamepad://0?rate=5")
