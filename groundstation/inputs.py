"""The operator's inputs and the pose sources, chosen by URI, and `groundstation inputs URI`,
which opens one and prints what it reads.

Operator inputs: `gamepad://INDEX|NAME` (drivers.gamepad.sdl), `script://NAME[?seed=N]`,
scripted sticks that stand in for a pad (below), and `virtual://NAME`, the same script played
on SDL's virtual joystick and read back as a gamepad. Pose sources: `natnet://`, `udp://`,
`zenoh://` (drivers.registry) and `vehicle://`, the vehicle's own position estimate (a
MAVLink vehicle's LOCAL_POSITION_NED, the simulator's), read from its driver.
"""

from __future__ import annotations

import asyncio
import json
import math
import sys
from collections.abc import Callable
from typing import Any

import numpy as np

from drivers.base import VehicleDriver
from drivers.errors import DriverError, UriError
from drivers.gamepad.mapping import GamepadEvent, GamepadMapping, GamepadReading
from drivers.pose import PoseSource
from drivers.registry import pose_source, register_pose
from drivers.types import PoseSample
from drivers.uri import Query
from estimation import StateAssembler, StateEstimate

# --- scripted operators ------------------------------------------------------------------------


def _forward(t: float, _rng: np.random.Generator) -> tuple[float, float, float, float]:
    return (0.0, 1.0, 0.0, 0.0)


def _diagonal(t: float, _rng: np.random.Generator) -> tuple[float, float, float, float]:
    return (1.0, 1.0, 0.0, 0.0)


def _circle(t: float, _rng: np.random.Generator) -> tuple[float, float, float, float]:
    a = 2 * math.pi * t / 8.0
    return (math.cos(a), math.sin(a), 0.0, 0.0)


def _hover(t: float, _rng: np.random.Generator) -> tuple[float, float, float, float]:
    return (0.0, 0.0, 0.0, 0.0)


SCRIPTS: dict[str, tuple[str, Callable[[float, np.random.Generator], tuple[float, ...]]]] = {
    "forward": ("full pitch forward, for ever", _forward),
    "diagonal": ("full pitch and full roll, for ever", _diagonal),
    "circle": ("the right stick round its rim once every 8 s", _circle),
    "hover": ("sticks centred", _hover),
    "wander": (
        "full stick towards a new random direction every 0.5-2 s, climbing and "
        "descending too: an operator trying to fly into the walls",
        _hover,
    ),
}


class ScriptedInput:
    """Sticks from a script, read like a gamepad (`latest`, `events`, `connected`); the time
    is the loop's since open(). `wander` draws its moves from `seed`."""

    scheme = "script"

    def __init__(self, uri: str) -> None:
        q = Query(uri, "script", {"seed"})
        self.uri = uri
        self.name = (q.parts.netloc + q.parts.path).strip("/")
        if self.name not in SCRIPTS:
            raise UriError(f"{uri}: no script {self.name!r}; known: {', '.join(sorted(SCRIPTS))}")
        self.seed = int(q.number("seed", 0, 0, 2**32 - 1))
        self.rng = np.random.default_rng(self.seed)
        self.connected = False
        self.counts: dict[str, int] = {"readings": 0}
        self._t0 = 0.0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._next_move = 0.0
        self._move = (0.0, 0.0, 0.0, 0.0)
        self._events: list[GamepadEvent] = []

    async def open(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._t0 = self._loop.time()
        self.connected = True
        self._events.append(GamepadEvent("connected", self._t0))

    def sticks_at(self, t: float) -> tuple[float, float, float, float]:
        if self.name != "wander":
            return SCRIPTS[self.name][1](t, self.rng)  # type: ignore[return-value]
        while t >= self._next_move:
            a = self.rng.uniform(-math.pi, math.pi)
            self._move = (
                math.cos(a),
                math.sin(a),
                float(self.rng.choice([-1.0, 0.0, 1.0])),
                float(self.rng.uniform(-0.3, 0.3)),
            )
            self._next_move += float(self.rng.uniform(0.5, 2.0))
        return self._move

    @property
    def latest(self) -> GamepadReading | None:
        if not self.connected or self._loop is None:
            return None
        now = self._loop.time()
        roll, pitch, throttle, yaw = self.sticks_at(now - self._t0)
        self.counts["readings"] += 1
        return GamepadReading(now, roll, pitch, throttle, yaw)

    def events(self) -> list[GamepadEvent]:
        out, self._events = self._events, []
        return out

    def feedback(self, override: float) -> None:
        """A script feels nothing."""

    async def close(self) -> None:
        self.connected = False

    def status(self) -> dict[str, object]:
        return {
            "uri": self.uri,
            "script": self.name,
            "about": SCRIPTS[self.name][0],
            "seed": self.seed,
            "connected": self.connected,
        }


class VirtualGamepadInput:
    """`virtual://SCRIPT[?seed=N&unplug_at=S&replug_at=S&buttons=B[+B]@T0-T1,...]`: a
    script's sticks played on SDL's virtual joystick (an Xbox 360 pad to SDL) and read back
    through the real gamepad input, mapping, dead zones and hot-plug included: the whole
    gamepad path without a pad. unplug_at / replug_at (seconds after open) pull the pad out
    and put it back; buttons holds buttons down from T0 to T1 (seconds after open), e.g.
    `leftshoulder+rightshoulder@2-3.5` (the avoidance-off chord) or `b@6-6.2` (land)."""

    scheme = "virtual"

    def __init__(self, uri: str, mapping: GamepadMapping | None = None) -> None:
        from drivers.gamepad.sdl import Gamepad

        q = Query(uri, "virtual", {"seed", "unplug_at", "replug_at", "buttons"})
        name = (q.parts.netloc + q.parts.path).strip("/")
        seed = int(q.number("seed", 0, 0, 2**32 - 1))
        self.presses = _presses(uri, q.text("buttons"))
        self.script = ScriptedInput(f"script://{name}?seed={seed}")
        self.unplug_at = q.number("unplug_at", math.inf, 0.0, 1e9)
        self.replug_at = q.number("replug_at", math.inf, 0.0, 1e9)
        self.uri = uri
        self.pad_name = f"Virtual pad {id(self):x}"
        self.pad: Any = None
        self.gamepad = Gamepad(f"gamepad://{self.pad_name}", mapping)
        self._timer: asyncio.TimerHandle | None = None
        self._t0 = 0.0
        self._plugged = False

    @property
    def counts(self) -> dict[str, int]:
        return self.gamepad.counts

    @property
    def latest(self) -> GamepadReading | None:
        return self.gamepad.latest

    @property
    def connected(self) -> bool:
        return self.gamepad.connected

    def events(self) -> list[GamepadEvent]:
        return self.gamepad.events()

    def feedback(self, override: float) -> None:
        self.gamepad.feedback(override)

    def _plug(self) -> None:
        from drivers.gamepad.virtual import VirtualPad

        self.pad = VirtualPad(self.pad_name).attach()
        self._plugged = True

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        self._plug()
        await self.script.open()
        self.script.events()
        self._t0 = loop.time()
        self._drive()
        await self.gamepad.open()

    def _drive(self) -> None:
        """Move the virtual sticks to the script's (SDL's y axes are positive down)."""
        loop = asyncio.get_running_loop()
        t = loop.time() - self._t0
        if self._plugged and self.unplug_at <= t < self.replug_at:
            self.pad.detach()
            self._plugged = False
        elif not self._plugged and t >= self.replug_at:
            self._plug()
        if self._plugged:
            for names, t_on, t_off in self.presses:
                for b in names:
                    self.pad.button(b, t_on <= t < t_off)
            roll, pitch, throttle, yaw = self.script.sticks_at(t)
            m = self.gamepad.mapping
            for stick, v in (
                ("roll", roll),
                ("pitch", pitch),
                ("throttle", throttle),
                ("yaw", yaw),
            ):
                axis = getattr(m, stick)
                # the raw value whose shaped stick is v: invert the dead zone (expo 0 here)
                raw = (
                    0.0
                    if v == 0
                    else math.copysign(axis.deadzone + abs(v) * (1 - axis.deadzone), v)
                )
                self.pad.axis(axis.axis, -raw if axis.invert else raw)
        self._timer = loop.call_later(0.01, self._drive)

    async def close(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
        await self.gamepad.close()
        if self._plugged:
            self.pad.detach()
            self._plugged = False

    def status(self) -> dict[str, object]:
        out = self.gamepad.status()
        out.update({"uri": self.uri, "script": self.script.name})
        return out


def _presses(uri: str, text: str | None) -> list[tuple[tuple[str, ...], float, float]]:
    from drivers.gamepad.mapping import BUTTONS

    out = []
    for part in (text or "").split(","):
        if not part:
            continue
        names, _, span = part.partition("@")
        t0, _, t1 = span.partition("-")
        try:
            on, off = float(t0), float(t1)
        except ValueError:
            raise UriError(f"{uri}: buttons {part!r} is not NAME[+NAME]@START-END") from None
        # (a '+' in a URI's query reads as a space: both separate the chord's buttons)
        chord = tuple(b for b in names.replace("+", " ").split(" ") if b)
        bad = [b for b in chord if b not in BUTTONS]
        if bad or not on < off:
            raise UriError(f"{uri}: buttons {part!r}: unknown button or empty time span")
        out.append((chord, on, off))
    return out


def operator_input(uri: str, mapping: GamepadMapping | None = None) -> Any:
    """The operator input for `uri` (not yet open): a Gamepad, a ScriptedInput, or a
    VirtualGamepadInput; mapping: the stick mapping of a gamepad."""
    scheme = uri.partition(":")[0].lower()
    if scheme == "gamepad" and "://" in uri:
        from drivers.gamepad.sdl import Gamepad

        return Gamepad(uri, mapping)
    if scheme == "script" and "://" in uri:
        return ScriptedInput(uri)
    if scheme == "virtual" and "://" in uri:
        return VirtualGamepadInput(uri, mapping)
    raise UriError(
        f"unknown input URI {uri!r}: known schemes are gamepad://, script://, virtual://"
    )


# --- the vehicle's own pose ----------------------------------------------------------------------


class VehiclePoseSource(PoseSource):
    """`vehicle://`: the position the vehicle's driver reports, as poses. A telemetry whose
    position did not change its measurement time (a live link, a frozen estimate) is not a
    new pose (`repeated`)."""

    scheme = "vehicle"

    def __init__(self, uri: str, driver: VehicleDriver | None = None) -> None:
        super().__init__(uri)
        Query(uri, "vehicle", set())
        self.driver = driver
        self._task: asyncio.Task[None] | None = None
        self._last_t: float | None = None
        self._seq = 0

    async def open(self) -> None:
        if self.driver is None:
            raise DriverError(
                f"{self.uri}: the vehicle's own pose needs the vehicle (--vehicle URI)"
            )
        self._task = asyncio.create_task(self._run(), name="vehicle pose")

    async def _run(self) -> None:
        assert self.driver is not None
        while True:
            try:
                tel = await self.driver.next_telemetry(1.0)
            except DriverError:
                self.counts["telemetry_timeouts"] += 1
                continue
            self.counts["packets"] += 1
            if tel.position_m is None:
                self.counts["no_position"] += 1
                continue
            t_meas = tel.position_t_s if tel.position_t_s is not None else tel.t_s
            if self._last_t is not None and t_meas <= self._last_t:
                self.counts["repeated"] += 1
                continue
            self._last_t = t_meas
            self._seq += 1
            self._deliver(
                PoseSample(
                    t_s=tel.t_s,
                    capture_t_s=t_meas,
                    position_m=np.asarray(tel.position_m, dtype=float),
                    attitude_xyzw=None
                    if tel.attitude_xyzw is None
                    else np.asarray(tel.attitude_xyzw, dtype=float),
                    source="vehicle",
                    seq=self._seq,
                    latency_s=tel.t_s - t_meas,
                )
            )

    async def close(self) -> None:
        from drivers.aio import stop_task

        await stop_task(self._task)
        self._task = None


def open_pose(uri: str, driver: VehicleDriver | None = None) -> PoseSource:
    """The pose source for any pose URI (not yet open); `vehicle://` reads `driver`."""
    register_pose("vehicle", lambda u: VehiclePoseSource(u, driver))
    return pose_source(uri)


# --- `groundstation inputs URI` ----------------------------------------------------------------


def _pose_line(s: PoseSample, t: float) -> str:
    p = s.position_m
    yaw = s.yaw_rad
    lat = "" if s.latency_s is None else f" latency {s.latency_s * 1e3:.1f} ms"
    return (
        f"{t:7.2f} s  {s.source} #{s.seq}  x {p[0]:+.3f}  y {p[1]:+.3f}  z {p[2]:+.3f} m"
        + ("" if yaw is None else f"  yaw {math.degrees(yaw):+6.1f} deg")
        + lat
    )


def _pose_json(s: PoseSample, t: float) -> dict[str, object]:
    return {
        "t_s": round(t, 4),
        "source": s.source,
        "seq": s.seq,
        "position_m": [round(float(v), 5) for v in s.position_m],
        "attitude_xyzw": None
        if s.attitude_xyzw is None
        else [round(float(v), 6) for v in s.attitude_xyzw],
        "yaw_rad": None if s.yaw_rad is None else round(s.yaw_rad, 5),
        "latency_s": s.latency_s,
    }


def _attach_estimator(src: PoseSource, driver: VehicleDriver | None) -> StateAssembler:
    """An estimator fed every pose the source delivers (position and attitude, at their
    capture times) and, with a vehicle, the velocity of each telemetry."""
    assembler = StateAssembler(6)

    def on_pose(s: PoseSample) -> None:
        assembler.add_position(s.capture_t_s, s.position_m)
        if s.attitude_xyzw is not None:
            assembler.add_attitude(s.capture_t_s, s.attitude_xyzw)
        if driver is not None:
            tel = driver.telemetry
            if tel is not None and tel.velocity_m_s is not None:
                v_t = tel.velocity_t_s if tel.velocity_t_s is not None else tel.t_s
                assembler.add_velocity(v_t, tel.velocity_m_s)

    src.listeners.append(on_pose)
    return assembler


def _estimate_json(e: StateEstimate) -> dict[str, object]:
    sd = np.sqrt(np.diag(e.covariance))
    return {
        "position_m": [round(float(v), 5) for v in e.x[0:3]],
        "velocity_m_s": [round(float(v), 5) for v in e.x[3:6]],
        "yaw_rad": round(e.yaw_rad, 5),
        "position_sd_m": [round(float(v), 5) for v in sd[0:3]],
        "velocity_sd_m_s": [round(float(v), 5) for v in sd[3:6]],
        "position_age_s": round(e.position_age_s, 5),
        "velocity_age_s": None if e.velocity_age_s is None else round(e.velocity_age_s, 5),
    }


def _estimate_line(e: StateEstimate) -> str:
    sd = np.sqrt(np.diag(e.covariance))
    p, v = e.x[0:3], e.x[3:6]
    return (
        f"estimate x {p[0]:+.3f}  y {p[1]:+.3f}  z {p[2]:+.3f} m  "
        f"v ({v[0]:+.2f}, {v[1]:+.2f}, {v[2]:+.2f}) m/s  "
        f"sd {1e3 * float(np.max(sd[0:3])):.1f} mm, {float(np.max(sd[3:6])):.2f} m/s  "
        f"age {1e3 * e.position_age_s:.0f} ms"
    )


def _stick_line(r: GamepadReading, t: float, events: list[GamepadEvent]) -> str:
    ev = f"  events {','.join(e.kind for e in events)}" if events else ""
    held = f"  held {'+'.join(sorted(r.buttons))}" if r.buttons else ""
    return (
        f"{t:7.2f} s  roll {r.roll:+.2f}  pitch {r.pitch:+.2f}  throttle {r.throttle:+.2f}  "
        f"yaw {r.yaw:+.2f}{held}{ev}"
    )


async def run_inputs(
    uri: str,
    *,
    vehicle: str | None = None,
    duration_s: float | None = None,
    rate_hz: float = 10.0,
    as_json: bool = False,
    estimate: bool = False,
    out: Any = None,
) -> int:
    """Open the input or pose source `uri`, print what it reads `rate_hz` times a second
    until duration_s (or Ctrl-C), then its status. estimate: for a pose source, also the
    state estimator's estimate from every pose (and, with a vehicle, its velocity), predicted
    to the moment printed. Exit status 0, or 2 with one line on stderr when it cannot be
    opened."""
    out = out or sys.stdout
    scheme = uri.partition(":")[0].lower()
    driver: VehicleDriver | None = None
    try:
        if scheme in ("gamepad", "script", "virtual"):
            src: Any = operator_input(uri)
        else:
            if scheme == "vehicle" and vehicle is not None:
                from groundstation.vehicles import open_vehicle

                driver = open_vehicle(vehicle)
                await driver.open()
            src = open_pose(uri, driver)
        await src.open()
    except (DriverError, ValueError, OSError) as exc:
        if driver is not None:
            await driver.close()
        print(f"groundstation inputs: {exc}", file=sys.stderr)
        return 2
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    period = 1.0 / rate_hz
    printed = 0
    assembler = None
    if estimate and isinstance(src, PoseSource):
        assembler = _attach_estimator(src, driver)
    try:
        while duration_s is None or loop.time() - t0 < duration_s:
            await asyncio.sleep(period)
            t = loop.time() - t0
            if isinstance(src, PoseSource):
                s = src.latest
                if s is None:
                    continue
                line: object = _pose_json(s, t) if as_json else _pose_line(s, t)
                if assembler is not None:
                    e = assembler.estimate(loop.time())
                    if e is not None:
                        if as_json:
                            line["estimate"] = _estimate_json(e)  # type: ignore[index]
                        else:
                            line = f"{line}\n{'':9} {_estimate_line(e)}"
            else:
                events = src.events()
                r = src.latest
                if r is None:
                    if events:
                        line = (
                            {"t_s": round(t, 4), "events": [e.kind for e in events]}
                            if as_json
                            else f"{t:7.2f} s  events " + ",".join(e.kind for e in events)
                        )
                    else:
                        continue
                elif as_json:
                    line = {
                        "t_s": round(t, 4),
                        "roll": r.roll,
                        "pitch": r.pitch,
                        "throttle": r.throttle,
                        "yaw": r.yaw,
                        "buttons": sorted(r.buttons),
                        "events": [e.kind for e in events],
                    }
                else:
                    line = _stick_line(r, t, events)
            print(json.dumps(line) if as_json else line, file=out, flush=True)
            printed += 1
    except (asyncio.CancelledError, KeyboardInterrupt):
        pass
    finally:
        status = src.status()
        await src.close()
        if driver is not None:
            await driver.close()
    status["lines"] = printed
    if as_json:
        print(json.dumps({"status": status}, default=str), file=out, flush=True)
    else:
        print("status: " + json.dumps(status, default=str), file=out, flush=True)
        if printed == 0:
            print(
                f"groundstation inputs: nothing read from {uri} ({_nothing_why(src)})",
                file=sys.stderr,
            )
    return 0


def _nothing_why(src: Any) -> str:
    if isinstance(src, PoseSource):
        return src.describe_drops()
    return "no reading"
