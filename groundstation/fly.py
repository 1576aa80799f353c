"""`groundstation fly`: the live ground station.

The operator's input and the pose in, the state estimated, the command filtered at a fixed
rate through the one command policy (avoidance.policy: the same the simulator and the
campaign use), sent through the vehicle's driver, shown on the terminal (or as JSON lines)
and published on zenoh.

One asyncio TaskGroup holds the flight's tasks: the control loop, the telemetry feed, the
display and the publisher; every task is referenced, cancellation is re-raised. The filter
call is the only computation on the loop and is bounded; every kernel a flight can reach is
loaded (or compiled) before take-off, and the world is built before the loop starts.

Failsafes (each an event): a pose older than `pose_stale_s` → hover, older than
`pose_land_s` → land; the operator's input lost (a gamepad unplugged) likewise with
`input_stale_s` and `input_land_s`; a filter error, a non-finite path or a filter call that
overran a whole period → hover that tick, never the raw input; the vehicle's telemetry
silent for a second → "link lost" reported (the driver keeps trying; the vehicle's own
failsafe acts meanwhile); avoidance turned off deliberately (the pad's held chord) → shown
and reported for as long as it is off; Ctrl-C or SIGTERM → hover, land, exit 130.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import gc
import json
import math
import signal
import sys
import time
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from avoidance import ArDroneModel, ArDroneParams, VelocityModel
from avoidance.filter import SafetyFilter
from avoidance.finite import all_finite
from avoidance.models import VehicleModel
from avoidance.policy import (
    Action,
    CommandPolicy,
    Health,
    PolicyConfig,
    commanded_acceleration,
    sent_input,
)
from drivers.aio import sleep_until
from drivers.base import VehicleDriver
from drivers.errors import DriverError, LinkLost
from drivers.gamepad.mapping import GamepadMapping, MappingError, mapping_from_dict
from drivers.pose import PoseSource
from drivers.sim.driver import SimDriver
from drivers.types import PoseSample, Telemetry
from estimation import EstimatorConfig, StateAssembler, quaternion_from
from estimation.disturbance import DisturbanceConfig, DisturbanceObserver
from groundstation import virtualtime
from groundstation.closedloop import (
    default_disturbance,
    observe_disturbance,
    takes_disturbance,
    told_commands,
)
from groundstation.sticks import LoiterMapping, Sticks, TiltMapping
from logs.foxglove import frame_transform, vehicle_scene

FloatArray = np.ndarray


# the 3D scene (the vehicle and its predicted paths) is recorded every this many ticks (10 Hz
# at 50 Hz): every tick would be 150 kB a second of log
SCENE_EVERY = 5
# the loop wakes this early on asyncio's timer and sleeps the rest precisely (blocking)
PRECISE_WAKE_S = 0.0015
# a rehearsal (FlyConfig.rehearse) is given the longest of its last this many durations,
# plus REHEARSAL_SPARE_S, before the precise wake; one that takes longer than
# REHEARSAL_MAX_S is slow: left out of that window (a preemption or a collection, not the
# call's own cost), and REHEARSAL_STRIKES slow ones in a row end the rehearsals
REHEARSAL_WINDOW = 50
REHEARSAL_SPARE_S = 0.0003
REHEARSAL_MAX_S = 0.005
REHEARSAL_STRIKES = 3
# at the flight's end a vehicle still airborne brakes (hovers) until slower than this, at
# most SETTLE_S, then lands, given LAND_TIMEOUT_S to be on the ground
SETTLE_SPEED_M_S = 0.2
SETTLE_S = 2.0
LAND_TIMEOUT_S = 45.0
# before a --tick pose tick the rehearsal is woken on asyncio's timer this much before its
# lead (epoll counts whole milliseconds: up to one late), so that it ends before the pose
POSE_WAKE_S = 0.001


class TickCollector:
    """Python's cyclic garbage collector run between ticks, not wherever an allocation trips
    it (FlyConfig.collect). Left automatic it runs inside a tick as likely as not: rarely in
    steady flight (3 collections in a 20 s flight here, the longest 1.4 ms), but a full
    collection over the process's heap (numba, numpy, the world: 15-95 ms measured in `fly`)
    comes whenever enough objects have survived, and costs whole ticks. Before arming:
    one full collection (`first_ms`), everything alive then frozen (gc.freeze: not scanned
    again during the flight), automatic collection off; after each tick's command, the
    generation Python's own thresholds call for, timed (`ms`; `counts` per generation).
    stop() gives Python its collector back as it was (the frozen objects collectable again).
    """

    _active = 0  # the collectors running in this process (their flights may overlap)

    def __init__(self) -> None:
        self.ms: list[float] = []
        self.counts = [0, 0, 0]
        self.running = False
        self.first_ms: float | None = None  # the full collection before the freeze
        # collections this collector did not run (Python's own, with collect off; a library's
        # gc.collect()), in flight: their durations
        self.unplanned_ms: list[float] = []
        self._watching = False
        self._ours = False
        self._t0 = 0.0
        self._was_enabled = True

    def _watch(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
        elif not self._ours:
            self.unplanned_ms.append(1e3 * (time.perf_counter() - self._t0))

    def start(self, collect: bool = True) -> None:
        """From take-off: collect false only watches Python's own collections."""
        if collect:
            t0 = time.perf_counter()
            gc.collect()
            self.first_ms = 1e3 * (time.perf_counter() - t0)
            gc.freeze()
            if TickCollector._active == 0:
                self._was_enabled = gc.isenabled()
            gc.disable()
            TickCollector._active += 1
            self.running = True
        gc.callbacks.append(self._watch)
        self._watching = True

    def after_tick(self) -> None:
        """The collection due (none most ticks): as Python would have run it, now."""
        if not self.running:
            return
        count, threshold = gc.get_count(), gc.get_threshold()
        if count[0] < threshold[0]:
            return
        gen = 2 if count[2] >= threshold[2] else 1 if count[1] >= threshold[1] else 0
        t0 = time.perf_counter()
        self._ours = True
        try:
            gc.collect(gen)
        finally:
            self._ours = False
        self.ms.append(1e3 * (time.perf_counter() - t0))
        self.counts[gen] += 1

    def stop(self) -> None:
        if self._watching:
            self._watching = False
            with contextlib.suppress(ValueError):
                gc.callbacks.remove(self._watch)
        if not self.running:
            return
        self.running = False
        TickCollector._active -= 1
        if TickCollector._active == 0:
            gc.unfreeze()
            if self._was_enabled:
                gc.enable()


def rehearsal_lead(durations_ms: list[float]) -> float:
    """How long before the precise wake a rehearsal is given (s): the longest of the last
    REHEARSAL_WINDOW rehearsals' durations (ms), PRECISE_WAKE_S before the first, plus
    REHEARSAL_SPARE_S."""
    recent = durations_ms[-REHEARSAL_WINDOW:]
    return (1e-3 * max(recent) if recent else PRECISE_WAKE_S) + REHEARSAL_SPARE_S


class RehearsalTimes:
    """The rehearsals' durations and what they decide: every duration (`all_ms`, the
    summary's), the lead (the longest of the last REHEARSAL_WINDOW durations within
    REHEARSAL_MAX_S, rehearsal_lead), and when they end: REHEARSAL_STRIKES slow ones in a
    row (the first rehearsal, which may allocate, is never a strike). One slow rehearsal
    alone (the process preempted, a collection) neither ends them nor, in the lead, keeps
    the next 50 from running."""

    def __init__(self) -> None:
        self.all_ms: list[float] = []
        self.slow = 0  # slow rehearsals in all
        self._fast_ms: list[float] = []
        self._in_a_row = 0

    def lead(self) -> float:
        """How long before the precise wake the next rehearsal is given (s)."""
        return rehearsal_lead(self._fast_ms)

    def record(self, took_s: float) -> str | None:
        """Count one rehearsal that took took_s: None, "slow" (over REHEARSAL_MAX_S), or
        "off" (the REHEARSAL_STRIKES-th slow one in a row: the rehearsals end)."""
        self.all_ms.append(1e3 * took_s)
        if took_s <= REHEARSAL_MAX_S:
            self._fast_ms.append(1e3 * took_s)
            del self._fast_ms[:-REHEARSAL_WINDOW]
            self._in_a_row = 0
            return None
        if len(self.all_ms) == 1:
            return None
        self.slow += 1
        self._in_a_row += 1
        return "off" if self._in_a_row >= REHEARSAL_STRIKES else "slow"


class FlyConfigError(ValueError):
    """A bad flight configuration: the message names the file (or flag) and the key."""


@dataclass(frozen=True)
class FlyConfig:
    """Everything `groundstation fly` takes (the TOML file's [fly] table, the flags)."""

    vehicle: str = "sim://lab"
    pose: str | None = None  # None: the vehicle's own (vehicle://)
    input: str | None = None  # None: gamepad://0 when a pad is connected, else script://wander
    world: str | None = None  # None: a sim:// URI's own world, else "lab"
    tau_s: float | None = None
    filter: str = "best"
    rate_hz: float = 50.0
    # clock: tick on a fixed schedule; pose: tick on the first pose that arrives from half a
    # pose interval before each scheduled tick (the newest pose used at once: the added
    # latency is the tick's own work), or on the schedule a period late if none comes
    tick: str = "clock"
    duration_s: float | None = None  # None: 20 s for a script, until landed for a gamepad
    takeoff: str = "auto"  # auto (when ready) or button (the pad's take-off button)
    arm_timeout_s: float = 10.0
    pose_stale_s: float = 0.3
    pose_land_s: float = 3.0
    input_stale_s: float = 0.3
    input_land_s: float = 3.0
    zenoh: str | None = "gs/vehicle"  # the key prefix published; None: nothing published
    log: str | None = "flight-logs"  # the folder of the flight's MCAP log; None: not recorded
    live: str | None = None  # [HOST:]PORT of a Foxglove WebSocket server (logs.live); None: off
    json: bool = False
    mapping: GamepadMapping = field(default_factory=GamepadMapping)
    # the [vehicle] table: a velocity vehicle's profile (speed, climb, accel, time_constant,
    # yaw_rate, delay, accel_z; shaping a word), added to the vehicle URI's query where it
    # does not name them itself
    profile: tuple[tuple[str, float | str], ...] = ()
    # predict with the model's error as a disturbance observer measures it (its part that
    # tightens the constraints: FilterConfig.disturbance_one_sided_m), where the model allows
    # (groundstation.closedloop.default_disturbance: the AR.Drone's); false: the model alone,
    # as the thesis (README: "The model's error")
    disturbance: bool = True
    # the state estimator: "commands" (the default), told what each command asks of the
    # vehicle where the model predicts it (the AR.Drone's: EstimatorConfig.use_commands);
    # "kinematic": not told, the random walk follows every manoeuvre (README, "The commands
    # in the prediction")
    estimate: str = "commands"
    # before each tick, in the time the loop waits for it, a twin of the filter (its model,
    # world and configuration; its answer thrown away) is called on the last tick's state and
    # input: the caches and branch predictors are then warm for the tick's own call, which a
    # 20 ms idle leaves 2-4 times slower (README: "The rehearsal"); false: the loop only waits
    rehearse: bool = True
    # Python's garbage collector run after each tick's command (TickCollector) rather than
    # whenever allocations trip it, inside a tick; false: Python's own (README: "Garbage
    # collection between ticks")
    collect: bool = True

    @property
    def vehicle_uri(self) -> str:
        if not self.profile:
            return self.vehicle
        head, _, query = self.vehicle.partition("?")
        given = {kv.partition("=")[0] for kv in query.split("&") if kv}
        extra = [
            f"{k}={v}" if isinstance(v, str) else f"{k}={v:g}"
            for k, v in self.profile
            if k not in given
        ]
        if not extra:
            return self.vehicle
        return head + "?" + "&".join([q for q in query.split("&") if q] + extra)

    def __post_init__(self) -> None:
        for name in (
            "rate_hz",
            "arm_timeout_s",
            "pose_stale_s",
            "pose_land_s",
            "input_stale_s",
            "input_land_s",
        ):
            v = getattr(self, name)
            if (
                isinstance(v, bool)
                or not isinstance(v, int | float)
                or not (math.isfinite(v) and v > 0)
            ):
                raise FlyConfigError(f"{name} must be a number > 0, got {v!r}")
        if not 1.0 <= self.rate_hz <= 500.0:
            raise FlyConfigError(f"rate_hz must be 1 to 500, got {self.rate_hz!r}")
        for name in ("tau_s", "duration_s"):
            v = getattr(self, name)
            if v is not None and (
                isinstance(v, bool)
                or not isinstance(v, int | float)
                or not (math.isfinite(v) and v > 0)
            ):
                raise FlyConfigError(f"{name} must be a number > 0, got {v!r}")
        for name in ("disturbance", "rehearse", "collect"):
            if not isinstance(getattr(self, name), bool):
                raise FlyConfigError(f"{name} must be true or false, got {getattr(self, name)!r}")
        if self.estimate not in ("commands", "kinematic"):
            raise FlyConfigError(f"estimate must be commands or kinematic, got {self.estimate!r}")
        if self.tick not in ("clock", "pose"):
            raise FlyConfigError(f"tick must be clock or pose, got {self.tick!r}")
        if self.takeoff not in ("auto", "button"):
            raise FlyConfigError(f"takeoff must be auto or button, got {self.takeoff!r}")
        if self.pose_land_s < self.pose_stale_s or self.input_land_s < self.input_stale_s:
            raise FlyConfigError("a land bound must be at least its hover (stale) bound")
        from groundstation.campaign import FILTERS

        if self.filter not in FILTERS or self.filter == "stop-slide":
            raise FlyConfigError(f"filter must be best, thesis or none, got {self.filter!r}")
        if self.live is not None:
            from logs.live import parse_address

            try:
                parse_address(str(self.live))
            except ValueError as exc:
                raise FlyConfigError(f"live: {exc}") from None


_TOML_KEYS = {f.name for f in fields(FlyConfig)} - {"mapping", "json", "profile"}


def load_config(path: str | Path, base: FlyConfig | None = None) -> FlyConfig:
    """A flight configuration from TOML: a [fly] table with FlyConfig's keys, a [gamepad]
    table with the stick mapping (drivers.gamepad.mapping). Errors name the file and key."""
    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text())
    except OSError as exc:
        raise FlyConfigError(f"{p}: cannot read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise FlyConfigError(f"{p}: not TOML: {exc}") from None
    for top in doc:
        if top not in ("fly", "gamepad", "vehicle"):
            raise FlyConfigError(f"{p}: unknown table [{top}]; known: [fly], [gamepad], [vehicle]")
    values: dict[str, Any] = {}
    fly_table = doc.get("fly", {})
    if not isinstance(fly_table, dict):
        raise FlyConfigError(f"{p}: fly must be a table")
    for key, value in fly_table.items():
        if key not in _TOML_KEYS:
            raise FlyConfigError(
                f"{p}: unknown key fly.{key}; known: {', '.join(sorted(_TOML_KEYS))}"
            )
        off = key in ("zenoh", "log", "live") and value in ("off", False)
        values[key] = None if off else str(value) if key == "live" else value
    from avoidance.models import PROFILE_CHOICES, PROFILE_KEYS, PROFILE_KEYS_ZERO_OK

    vehicle = doc.get("vehicle", {})
    if not isinstance(vehicle, dict):
        raise FlyConfigError(f"{p}: vehicle must be a table")
    profile: list[tuple[str, float | str]] = []
    for key, value in vehicle.items():
        if key in PROFILE_CHOICES:
            if value not in PROFILE_CHOICES[key]:
                words = ", ".join(PROFILE_CHOICES[key])
                raise FlyConfigError(f"{p}: vehicle.{key} must be one of {words}, got {value!r}")
            profile.append((key, str(value)))
            continue
        if key not in PROFILE_KEYS:
            known = sorted(PROFILE_KEYS.keys() | PROFILE_CHOICES.keys())
            raise FlyConfigError(f"{p}: unknown key vehicle.{key}; known: {', '.join(known)}")
        zero_ok = key in PROFILE_KEYS_ZERO_OK
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not (math.isfinite(value) and (value >= 0 if zero_ok else value > 0))
        ):
            bound = ">= 0" if zero_ok else "> 0"
            raise FlyConfigError(f"{p}: vehicle.{key} must be a number {bound}, got {value!r}")
        profile.append((key, float(value)))
    if profile:
        values["profile"] = tuple(profile)
    try:
        if "gamepad" in doc:
            values["mapping"] = mapping_from_dict(doc["gamepad"], p)
        return replace(base or FlyConfig(), **values)
    except MappingError as exc:
        raise FlyConfigError(str(exc)) from None
    except FlyConfigError as exc:
        raise FlyConfigError(f"{p}: fly.{exc}") from None
    except TypeError as exc:
        raise FlyConfigError(f"{p}: {exc}") from None


# --- what the vehicle flies ------------------------------------------------------------------


def model_for(driver: VehicleDriver, uri: str) -> VehicleModel:
    """The filter's model with the driver's own input bounds (full stick is the edge of the
    filter's input box, the same numbers on both sides)."""
    from groundstation.vehicles import vehicle_profile

    if driver.input_names[0] == "vz_cmd_m_s":  # flown by attitude: the AR.Drone model
        return ArDroneModel(
            ArDroneParams(max_vz_m_s=float(driver.u_max[0]), max_tilt_rad=float(driver.u_max[1]))
        )
    profile = vehicle_profile(uri)
    model = VelocityModel(profile)
    if not (np.allclose(model.u_max, driver.u_max) and np.allclose(model.u_min, driver.u_min)):
        raise FlyConfigError(
            f"{uri}: the vehicle's full stick {driver.u_max.tolist()} is not its profile's "
            f"{model.u_max.tolist()}"
        )
    return model


def stick_mapping(model: VehicleModel, driver: VehicleDriver, uri: str) -> Any:
    if model.name.startswith("ardrone"):
        return TiltMapping(
            max_tilt_rad=float(driver.u_max[1]),
            max_vz_m_s=float(driver.u_max[0]),
            max_yaw_rate_rad_s=driver.max_yaw_rate_rad_s,
        )
    from groundstation.vehicles import vehicle_profile

    return LoiterMapping.for_profile(vehicle_profile(uri))


def policy_config(cfg: FlyConfig, on_uncleared: str = "brake") -> PolicyConfig:
    """The command policy's bounds of a flight (the campaign's flights take fly's defaults)."""
    return PolicyConfig(
        stale_s=cfg.pose_stale_s,
        land_after_s=cfg.pose_land_s,
        input_stale_s=cfg.input_stale_s,
        input_land_after_s=cfg.input_land_s,
        on_uncleared=on_uncleared,
    )


def _pad_connected() -> bool:
    try:
        from drivers.gamepad.sdl import controllers, load_sdl, release_sdl

        sdl2 = load_sdl()
        try:
            return bool(controllers(sdl2))
        finally:
            release_sdl(sdl2)
    except DriverError:
        return False


def _percentiles(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"p50": None, "p99": None, "max": None}
    a = np.asarray(values)
    return {
        "p50": round(float(np.percentile(a, 50)), 4),
        "p99": round(float(np.percentile(a, 99)), 4),
        "max": round(float(a.max()), 4),
    }


@dataclass
class Injected:
    """What a caller that flies `fly`'s loop in-process gives it instead of what the
    configuration names (groundstation.campaign.fly_flight(..., loop="fly")): the vehicle's
    driver, the world, the filter (its model may differ from the plant's), the command
    policy's configuration, and the operator: a function of the time since take-off and the
    newest pose sample's state (a SimDriver's) giving the input itself, in place of an input
    source and the stick mapping."""

    driver: VehicleDriver
    world: Any
    flt: SafetyFilter
    policy: PolicyConfig
    operator: Any = None  # Callable[[float, FloatArray], FloatArray] | None
    estimator: EstimatorConfig | None = None  # None: the estimator's defaults
    # the disturbance observer's (None: none, the model alone; the campaign passes
    # groundstation.closedloop.default_disturbance's)
    disturbance: DisturbanceConfig | None = None


@dataclass
class FlightTrace:
    """A simulated flight, tick by tick (see Flight.trace): t (s since take-off), the true
    state before the tick's command, the operator's input, the input the vehicle was given,
    the decision's status and the policy's reason (as the closed loop names them), and the
    state and the heading the filter was given, and the disturbance it predicted with (world
    ENU m/s^2, NaN where none; empty without an observer); final: the true state at the end."""

    t: list[float] = field(default_factory=list)
    x: list[FloatArray] = field(default_factory=list)
    u_operator: list[FloatArray] = field(default_factory=list)
    u_sent: list[FloatArray] = field(default_factory=list)
    status: list[str] = field(default_factory=list)
    reasons: list[str] = field(default_factory=list)
    x_seen: list[FloatArray] = field(default_factory=list)
    heading_seen: list[float] = field(default_factory=list)
    disturbance_seen: list[FloatArray] = field(default_factory=list)
    final: FloatArray | None = None


class _FunctionInput:
    """The input source of an injected operator: always fresh, no buttons, no rumble."""

    def __init__(self) -> None:
        self.latest = None

    async def open(self) -> None:
        return None

    async def close(self) -> None:
        return None

    def events(self) -> list[Any]:
        return []

    def feedback(self, _override: float) -> None:
        return None


class Flight:
    """One flight, from open to close. `run()` returns the summary."""

    def __init__(
        self, cfg: FlyConfig, out: TextIO | None = None, injected: Injected | None = None
    ) -> None:
        self.cfg = cfg
        self.out = out or sys.stdout
        self.events: list[dict[str, object]] = []
        self.stop = asyncio.Event()
        self.feed_stop = asyncio.Event()
        self.interrupted = False
        self.finished_reason = "duration"
        self.ticks = 0
        self.actions: dict[str, int] = {"send": 0, "hover": 0, "land": 0}
        self.skipped = 0
        self.pose_ticks = 0  # --tick pose: ticks a pose's arrival started (the rest: the clock)
        self.overridden = 0
        self.override_sum = 0.0
        self.jitter_ms: list[float] = []
        self.filter_ms: list[float] = []
        self.latency_ms: list[float] = []
        self.pose_age_ms: list[float] = []
        self.processing_ms: list[float] = []
        self.min_clearance: float = math.inf
        self.avoidance = True
        self.last: dict[str, object] = {}
        self.publish_dropped = 0
        self._queue: asyncio.Queue[tuple[str, dict[str, object]]] = asyncio.Queue(maxsize=512)
        self._failsafe: str | None = None
        self._link_lost = False
        self._newest_pose: PoseSample | None = None
        self._pose_event = asyncio.Event()  # set on each pose (--tick pose waits for it)
        self._pose_interval = 0.0  # the poses' mean interval (s), their arrivals smoothed
        self.sim_min_clearance: float | None = None
        self._fused_telemetry: Telemetry | None = None
        self.injected = injected
        # a simulated flight flown in-process (injected with a SimDriver): each tick's truth,
        # inputs, decision and the state the filter was given (campaign.fly_flight(loop="fly"))
        self.trace: FlightTrace | None = None
        self._input_t: float | None = None
        self.recorder: Any = None
        # the flight's landing (_land: a failsafe's, the operator's, or after its end):
        # landed, seconds, error
        self.landing: dict[str, object] | None = None
        self._landing_reason: str | None = None  # set when a landing begins (the display's)
        # the rehearsal (FlyConfig.rehearse): the twin filter, what it is called with (the
        # last tick's state, input and heading), and how long each of its calls took
        self._twin: SafetyFilter | None = None
        self._rehearsal_in: tuple[FloatArray, FloatArray, float] | None = None
        self.rehearsals = RehearsalTimes()
        self.collector = TickCollector()  # (started before arming: FlyConfig.collect)

    # -- events ------------------------------------------------------------------------------

    def event(self, name: str, now: float, **info: object) -> None:
        e: dict[str, object] = {"event": name, "t_s": round(now - self.t0, 3), **info}
        self.events.append(e)
        if self.recorder is not None:
            self.recorder.record("/events", now - self.t0, e)
        if self.cfg.json:
            print(json.dumps(e), file=self.out, flush=True)
        elif not self._tty:
            print(
                f"{e['t_s']:8.2f} s  {name}" + "".join(f"  {k} {v}" for k, v in info.items()),
                file=self.out,
                flush=True,
            )
        self._publish("event", e)

    def _publish(self, what: str, payload: dict[str, object]) -> None:
        if self._zenoh is None:
            return
        try:
            self._queue.put_nowait((what, payload))
        except asyncio.QueueFull:
            self.publish_dropped += 1

    # -- setup -------------------------------------------------------------------------------

    async def run(self) -> dict[str, object]:
        from groundstation.campaign import make_filter
        from groundstation.inputs import open_pose, operator_input
        from groundstation.vehicles import open_vehicle
        from groundstation.warmup import warm_up
        from groundstation.worlds import load_world

        cfg = self.cfg
        loop = asyncio.get_running_loop()
        self.t0 = loop.time()
        self._tty = bool(getattr(self.out, "isatty", lambda: False)()) and not cfg.json
        self._zenoh: Any = None
        world_spec = cfg.world
        if world_spec is None:
            world_spec = "lab"
            if cfg.vehicle.startswith("sim://"):
                head = cfg.vehicle[len("sim://") :].split("?")[0]
                world_spec = head or "lab"
        inj = self.injected
        if inj is not None:
            self.world, self.driver, self.flt = inj.world, inj.driver, inj.flt
            self.model = self.flt.model
        else:
            self.world = load_world(world_spec)  # built before the loop flies
            self.driver = open_vehicle(cfg.vehicle_uri)
            self.model = model_for(self.driver, cfg.vehicle_uri)
            filter_kind = "best" if cfg.filter == "none" else cfg.filter
            flt = make_filter(filter_kind, self.model, self.world, cfg.tau_s)
            assert isinstance(flt, SafetyFilter)
            self.flt = flt
        self.avoidance = cfg.filter != "none"
        if isinstance(self.driver, SimDriver) and inj is not None:
            self.trace = FlightTrace()
        self.sticks = stick_mapping(self.model, self.driver, cfg.vehicle_uri)
        input_uri = cfg.input or ("gamepad://0" if _pad_connected() else "script://wander")
        if inj is not None and inj.operator is not None:
            input_uri = "function://"
        self.input_uri = input_uri
        scripted = input_uri.startswith(("script:", "virtual:"))
        self.duration_s = (
            cfg.duration_s if cfg.duration_s is not None else (20.0 if scripted else None)
        )
        if cfg.log is not None or cfg.live is not None:
            from logs.live import LiveServer, parse_address
            from logs.recorder import FlightRecorder, filter_table, log_name

            live = LiveServer(*parse_address(cfg.live)) if cfg.live is not None else None
            self.recorder = FlightRecorder(
                Path(cfg.log) / log_name(cfg.vehicle_uri) if cfg.log is not None else None,
                metadata={
                    "config": _config_table(cfg, input_uri, self.world.name),
                    "filter": filter_table(self.flt),
                },
                world_name=self.world.name,
                world_triangles=self.world.triangles,
                live=live,
            )
            # the file made and the port bound before the flight
            await asyncio.to_thread(self.recorder.open)
            if self.recorder.path is not None:
                self.event("recording", loop.time(), path=str(self.recorder.path))
            if live is not None:
                self.event("live", loop.time(), url=live.url)
        warm = await asyncio.to_thread(warm_up, self.flt)  # before anything flies
        self.warmup_s = warm.seconds
        self.event(
            "warmed_up",
            loop.time(),
            seconds=round(warm.seconds, 3),
            compiled=warm.compiled,
            loaded=warm.loaded,
        )
        flt = self.flt
        if (
            cfg.rehearse
            and self.avoidance
            and isinstance(flt, SafetyFilter)
            and not virtualtime.is_virtual(loop)  # (simulated time waits for nothing)
        ):
            self._twin = await asyncio.to_thread(
                SafetyFilter, flt.model, flt.world, flt.config, flt.compiled
            )
        self.policy = CommandPolicy(
            self.model.u_min,
            self.model.u_max,
            self.model.hover_input(),
            inj.policy if inj is not None else policy_config(cfg),
        )
        self.operator = inj.operator if inj is not None else None
        self.input: Any = _FunctionInput()
        if self.operator is None:
            self.input = operator_input(input_uri, cfg.mapping)
        self.own_pose = cfg.pose is None or cfg.pose.startswith("vehicle:")
        self.pose: PoseSource | None = None if self.own_pose else open_pose(cfg.pose or "")
        self.assembler = StateAssembler(
            12 if self.model.n_x == 12 else 6,
            inj.estimator
            if inj is not None
            else EstimatorConfig(use_commands=told_commands(cfg.estimate)),
        )
        # the model's error, measured each tick and predicted with (takes_disturbance: the
        # filter's model takes one)
        dcfg = (
            inj.disturbance
            if inj is not None
            else default_disturbance(self.model, cfg.disturbance, cfg.estimate)
        )
        self.observer = (
            DisturbanceObserver(self.model, dcfg)
            if dcfg is not None and takes_disturbance(self.flt)
            else None
        )
        self._u_in_force = self.model.hover_input()  # the input the vehicle flies
        if self.pose is not None:
            self.pose.listeners.append(self._on_pose)
        opened: list[Any] = []
        try:
            await self.driver.open()
            opened.append(self.driver)
            if self.pose is not None:
                await self.pose.open()
                opened.append(self.pose)
            await self.input.open()
            opened.append(self.input)
            if cfg.zenoh:
                self._zenoh = await asyncio.to_thread(_open_publisher, cfg.zenoh)
            # the garbage collector's full collection (tens of ms) once everything the
            # flight needs is made and open, before it waits to arm (TickCollector)
            self.collector.start(self.cfg.collect)
            summary = await self._fly()
        finally:
            self.collector.stop()
            await self._close(opened)
        # the landing (None: the vehicle never flew)
        summary["landing"] = self.landing
        return summary

    def _record_pose(self, s: PoseSample) -> None:
        if self.recorder is not None:
            self.recorder.record(
                "/pose",
                s.t_s - self.t0,
                {
                    "t_s": s.t_s - self.t0,
                    "capture_t_s": s.capture_t_s - self.t0,
                    "position_m": s.position_m,
                    "attitude_xyzw": s.attitude_xyzw,
                    "source": s.source,
                    "seq": s.seq,
                },
            )

    def _pose_arrived(self, s: PoseSample) -> None:
        last = self._newest_pose
        if last is not None and 0.0 < s.t_s - last.t_s < 1.0:
            dt = s.t_s - last.t_s
            self._pose_interval = (
                dt if self._pose_interval == 0.0 else (0.9 * self._pose_interval + 0.1 * dt)
            )
        self._newest_pose = s
        self._pose_event.set()

    def _on_pose(self, s: PoseSample) -> None:
        self._record_pose(s)
        self._pose_arrived(s)
        self.assembler.add_position(s.capture_t_s, s.position_m)
        if s.attitude_xyzw is not None:
            self.assembler.add_attitude(s.capture_t_s, s.attitude_xyzw)

    def _on_telemetry(self, tel: Telemetry) -> None:
        """The vehicle's own state: its position, velocity and attitude when it is the pose
        source (the same frame); otherwise nothing of it is fused (an AR.Drone's heading zero,
        and so its world velocity, is its own, not the mocap room's)."""
        if self.recorder is not None:
            self.recorder.record(
                "/telemetry",
                tel.t_s - self.t0,
                {
                    "t_s": tel.t_s - self.t0,
                    "flight_state": tel.flight_state.value,
                    "position_m": tel.position_m,
                    "velocity_m_s": tel.velocity_m_s,
                    "attitude_xyzw": tel.attitude_xyzw,
                    "battery_pct": tel.battery_pct,
                },
            )
        if not self.own_pose:
            return
        if tel.position_m is not None:
            t_p = tel.position_t_s if tel.position_t_s is not None else tel.t_s
            self._pose_arrived(
                PoseSample(
                    tel.t_s, t_p, np.asarray(tel.position_m, float), tel.attitude_xyzw, "vehicle"
                )
            )
        self.assembler.add_telemetry(tel)  # (as the campaign's closed loop fuses its samples)

    def _fuse_newest_telemetry(self) -> None:
        """The driver's newest report, fused now if the feed task has not yet: a tick uses
        everything that has arrived, not what the feed task happened to run for."""
        tel = self.driver.telemetry
        if tel is not None and tel is not self._fused_telemetry:
            self._fused_telemetry = tel
            self._on_telemetry(tel)

    async def _close(self, opened: list[Any]) -> None:
        """Hover, land, close everything (also after an error or a cancellation)."""
        for thing in reversed(opened):
            with contextlib.suppress(Exception):
                if thing is self.driver:
                    self.driver.hover()
                    await self._land_at_end()
                    await asyncio.wait_for(self.driver.close(), 30.0)
                else:
                    await thing.close()
        if self._zenoh is not None:
            with contextlib.suppress(Exception):
                await asyncio.to_thread(self._zenoh.close)

    # -- the flight ----------------------------------------------------------------------------

    async def _fly(self) -> dict[str, object]:
        loop = asyncio.get_running_loop()
        error: Exception | None = None
        async with asyncio.TaskGroup() as tg:
            feed = tg.create_task(self._telemetry_feed(), name="telemetry")
            publisher = tg.create_task(self._publisher(), name="publisher")
            display = tg.create_task(self._display(), name="display")
            try:
                armed = await self._arm()
                if armed:
                    await self._control()
            except (DriverError, FlyConfigError) as exc:
                error = exc  # raised after the group, as itself (not in an ExceptionGroup)
            finally:
                # landed while the telemetry, the display and the log still run, so the
                # landing is shown and recorded (the close lands again only if this failed)
                with contextlib.suppress(Exception):
                    await self._land_at_end()
                self.feed_stop.set()
                for t in (feed, publisher, display):
                    t.cancel()
        if error is not None:
            raise error
        if not self.cfg.json and self._tty:
            print(file=self.out)
        return self.summary(loop.time())

    async def _telemetry_feed(self) -> None:
        loop = asyncio.get_running_loop()
        while not self.feed_stop.is_set():  # (as well as cancelled: see drivers.aio)
            try:
                tel = await self.driver.next_telemetry(1.0)
            except (LinkLost, DriverError):
                if not self._link_lost:
                    self._link_lost = True
                    self.event("link_lost", loop.time(), vehicle=self.cfg.vehicle)
                continue
            if self._link_lost:
                self._link_lost = False
                self.event("link_restored", loop.time())
            if tel is not self._fused_telemetry:  # (a tick may have fused it already)
                self._fused_telemetry = tel
                self._on_telemetry(tel)

    def _ready(self, now: float) -> str | None:
        """What arming still waits for; None when ready."""
        e = self.assembler.estimate(now)
        if e is None or e.position_age_s > self.cfg.pose_stale_s:
            src = self.pose.describe_drops() if self.pose is not None else "vehicle telemetry"
            return f"a fresh pose ({self.cfg.pose or 'vehicle://'}: {src})"
        if self.operator is None and self.input.latest is None:
            return f"a working input ({self.input_uri})"
        return None

    async def _arm(self) -> bool:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.cfg.arm_timeout_s
        waiting = None
        self._fuse_newest_telemetry()  # (what the driver had when it opened)
        while (waiting := self._ready(loop.time())) is not None:
            if self.stop.is_set():
                return False
            if loop.time() > deadline:
                raise FlyConfigError(
                    f"not ready to take off after {self.cfg.arm_timeout_s:g} s: "
                    f"waiting for {waiting}"
                )
            await asyncio.sleep(0.05)
        self.event(
            "armed",
            loop.time(),
            input=self.input_uri,
            pose=self.cfg.pose or "vehicle://",
            world=self.world.name,
        )
        if self.cfg.takeoff == "button":
            self.event("waiting_for_takeoff_button", loop.time(), button=self.cfg.mapping.takeoff)
            while not self.stop.is_set():
                kinds = [e.kind for e in self.input.events()]
                if "takeoff" in kinds:
                    break
                if "emergency" in kinds or "land" in kinds:
                    self.finished_reason = "operator"
                    return False
                await asyncio.sleep(0.02)
            if self.stop.is_set():
                return False
        self.event("takeoff", loop.time())
        await self.driver.takeoff()
        self.event("airborne", loop.time())
        if isinstance(self.driver, SimDriver):  # the simulator knows the truth: from now on
            self.driver.vehicle.restart_clearance()
        return True

    async def _control(self) -> None:
        """Tick at start + k * period, from take-off on (k from 0): the schedule does not
        drift with the loop's rounding, and after a stall it skips the ticks it missed."""
        loop = asyncio.get_running_loop()
        virtual = virtualtime.is_virtual(loop)
        period = 1.0 / self.cfg.rate_hz
        start = loop.time()
        self.t_airborne = start
        k = 0
        far = max(1.0, 2.0 * self.flt.config.clearance_m)
        radius = self.flt.config.radius_m
        span = self.model.u_max - self.model.u_min
        last_tick = -math.inf
        while not self.stop.is_set():
            t_next = start + k * period
            on_pose = False
            if self.cfg.tick == "pose" and k > 0:
                on_pose = await self._wait_for_pose(t_next, period, last_tick)
            elif virtual:
                await sleep_until(t_next)  # exactly then: the campaign's instants
            else:
                delay = t_next - loop.time()
                lead = self._rehearsal_lead()
                if delay > PRECISE_WAKE_S + lead:
                    await asyncio.sleep(delay - PRECISE_WAKE_S - lead)
                if lead and t_next - loop.time() > lead - REHEARSAL_SPARE_S:
                    self._rehearse(loop.time())
                    # what arrived meanwhile (a pose) is taken in before the tick
                    rest = t_next - loop.time()
                    await asyncio.sleep(max(0.0, rest - PRECISE_WAKE_S))
                rest = t_next - loop.time()
                if 0.0 < rest <= PRECISE_WAKE_S:
                    # asyncio's timers wake up to a millisecond late (epoll counts
                    # milliseconds): the last stretch is one precise sleep, at most
                    # PRECISE_WAKE_S of the loop
                    time.sleep(rest)  # noqa: ASYNC251 (deliberate, bounded)
            now = last_tick = loop.time()
            late = now - t_next
            if late >= period:  # a stall: keep the schedule, skip what was missed, no burst
                missed = int(late // period)
                self.skipped += missed
                k += missed
                t_next = start + k * period
                late = now - t_next
            k += 1
            # (a pose-synchronous tick may come up to half a pose interval early)
            self.jitter_ms.append(
                1e3 * abs(late) if self.cfg.tick == "pose" else 1e3 * max(0.0, late)
            )
            if self.duration_s is not None and now - start >= self.duration_s:
                break
            self.t_last_tick = now
            self.pose_ticks += on_pose
            done = await self._tick(now, period, far, radius, span)
            self.collector.after_tick()  # (the command is sent: the tick's slack from here)
            if done:
                break
        if self.trace is not None and isinstance(self.driver, SimDriver):
            _ = self.driver.telemetry  # (brought up to now)
            self.trace.final = self.driver.vehicle.state
        self.finished_reason = "interrupted" if self.interrupted else self.finished_reason
        self._freeze_true_clearance()

    def _rehearsal_lead(self) -> float:
        """How long before the precise wake a rehearsal is given: the longest of its last
        REHEARSAL_WINDOW calls (PRECISE_WAKE_S before the first) plus REHEARSAL_SPARE_S; 0
        when there is none to run."""
        if self._twin is None or self._rehearsal_in is None:
            return 0.0
        return self.rehearsals.lead()

    def _rehearse(self, now: float, pose: bool = False) -> None:
        """The twin filter called on the last tick's state, input and heading with the
        filter's disturbance now; its answer is thrown away (nothing it does reaches the
        vehicle or the filter: the twin has its own warm start, and follows the filter's one
        tick behind). Before a pose that starts a tick (pose), the pose source's decoding
        of its newest datagram first (PoseSource.rehearse). A rehearsal that fails ends them
        (an event); one that takes longer than REHEARSAL_MAX_S is an event, and
        REHEARSAL_STRIKES of those in a row end them (RehearsalTimes)."""
        twin, given = self._twin, self._rehearsal_in
        if twin is None or given is None:
            return
        t0 = time.perf_counter()
        try:
            if pose and self.pose is not None:
                self.pose.rehearse()
            twin.set_disturbance(self.flt.disturbance)
            twin.set_commands_in_flight(self.flt.commands_in_flight)
            twin(*given)
        except Exception as exc:  # it flies nothing: the tick's own call is as before
            self._twin = None
            self.event("rehearsal_off", now, reason=f"{type(exc).__name__}: {exc}")
            return
        took = time.perf_counter() - t0
        verdict = self.rehearsals.record(took)
        if verdict == "slow":
            self.event("rehearsal_slow", now, took_ms=round(1e3 * took, 2))
        elif verdict == "off":
            self._twin = None
            self.event(
                "rehearsal_off",
                now,
                reason=f"took {1e3 * took:.1f} ms, {REHEARSAL_STRIKES} in a row over "
                f"{1e3 * REHEARSAL_MAX_S:g} ms",
            )

    async def _wait_for_pose(self, t_next: float, period: float, last_tick: float) -> bool:
        """--tick pose: return True when a pose arrives (after the last tick) from half a
        pose interval before t_next on (at most half a period early), or False at t_next +
        period if none has: the tick then runs on the clock, its pose older (the policy's
        failsafes judge it). With the rehearsal on, it runs once before the pose that is
        expected to start the tick (_pose_due), as before a clock tick."""
        loop = asyncio.get_running_loop()
        rehearsed = False
        while True:
            lead = min(0.5 * self._pose_interval, 0.5 * period)
            newest = self._newest_pose
            if newest is not None and newest.t_s > last_tick and newest.t_s >= t_next - lead:
                return True
            now = loop.time()
            remaining = t_next + period - now
            if remaining <= 0.0:
                return False
            wait, rehearse_at = remaining, None
            due = None if rehearsed else self._pose_due(t_next - lead)
            if due is not None:
                r_lead = self._rehearsal_lead()
                if r_lead and due - now > r_lead - REHEARSAL_SPARE_S:
                    # woken up to asyncio's millisecond early, never late (POSE_WAKE_S)
                    rehearse_at = due - r_lead - POSE_WAKE_S
                    if rehearse_at <= now:
                        rehearsed = True
                        self._rehearse(now, pose=True)
                        continue  # (a pose that came meanwhile is taken in by the wait)
                    wait = min(wait, rehearse_at - now)
                else:
                    rehearsed = True  # too late for this tick's: none
            self._pose_event.clear()
            try:
                async with asyncio.timeout(wait):
                    await self._pose_event.wait()
            except TimeoutError:
                if rehearse_at is None:
                    return False
                # (the loop's next turn rehearses, or returns False past the deadline)

    def _pose_due(self, after: float) -> float | None:
        """When the first pose at or after `after` is expected (loop time): the newest one's
        arrival plus whole mean intervals; None before the stream has an interval."""
        newest, interval = self._newest_pose, self._pose_interval
        if newest is None or not interval > 0.0:
            return None
        k = max(1, math.ceil((after - newest.t_s) / interval))
        return newest.t_s + k * interval

    def _freeze_true_clearance(self) -> None:
        """The simulator's smallest clearance of the flight proper, before any landing."""
        if isinstance(self.driver, SimDriver) and self.sim_min_clearance is None:
            self.sim_min_clearance = float(self.driver.vehicle.min_clearance_m)

    async def _tick(
        self, now: float, period: float, far: float, radius: float, span: FloatArray
    ) -> bool:
        """One control tick; True when the flight is over (landed, emergency)."""
        self.ticks += 1
        for ev in self.input.events():
            if await self._button(ev.kind, now):
                return True
        if self.own_pose:
            self._fuse_newest_telemetry()
        trace = self.trace
        sim = self.driver if isinstance(self.driver, SimDriver) else None
        if trace is not None and sim is not None:
            trace.t.append(now - self.t_airborne)
            trace.x.append(sim.vehicle.state)  # (the driver was brought up to now)
        reading = self.input.latest
        input_age: float | None
        if self.operator is not None:  # an injected operator: its input itself, fresh
            assert sim is not None and sim.flight.latest is not None
            u_op = np.asarray(self.operator(now - self.t_airborne, sim.flight.latest.x), float)
            yaw_rate, input_age = 0.0, 0.0
        else:
            if reading is not None:
                self._input_t = reading.t_s
            # a pad that went away ages from its last reading, never "none", and is stale at
            # once (hover now, land input_land_s after its last reading)
            input_age = None if self._input_t is None else max(0.0, now - self._input_t)
            if reading is None and input_age is not None:
                input_age = max(input_age, self.cfg.input_stale_s + 1e-3)
            if reading is not None:
                sticks = Sticks(reading.roll, reading.pitch, reading.throttle, reading.yaw)
                u_op, yaw_rate = self.sticks(sticks)
            else:
                u_op, yaw_rate = np.full(self.model.n_u, np.nan), 0.0
        e = self.assembler.estimate(now)
        x = None
        heading = 0.0
        pos_age = vel_age = None
        clearance = math.inf
        if e is not None:
            x = e.x
            heading = e.yaw_rad
            if e.attitude_age_s is None:  # a pose without attitude: the vehicle's own heading
                tel = self.driver.telemetry
                heading = tel.yaw_rad if tel is not None and tel.yaw_rad is not None else 0.0
            pos_age = e.position_age_s
            # a velocity estimated from the positions alone is as fresh as they are
            vel_age = e.velocity_age_s if e.velocity_age_s is not None else pos_age
            clearance = float(self.world.distance(x[:3], far)) - radius
            self.min_clearance = min(self.min_clearance, clearance)
            if self.observer is not None:  # before the filter is asked
                observe_disturbance(
                    self.observer,
                    self.flt,
                    e,
                    self._u_in_force,
                    heading,
                    self.policy,
                    now - self.t0,
                )
        health = Health(pos_age, vel_age, input_age)
        t_f = time.perf_counter()
        filtered = False
        try:
            # the tick's time as the log records it (since the loop's start): the commands
            # in flight a delayed vehicle's filter is told come out the same in a replay
            tick = self.policy.tick(
                self.flt if self.avoidance else None, x, u_op, heading, health, now - self.t0
            )
            cmd = tick.command
            tick_decision = tick.decision
            filtered = tick.filtered
            status = tick.decision.status.value if tick.decision is not None else None
        except Exception as exc:  # a bug must not fly the raw input: the safe policy
            cmd = self.policy(
                None, u_op, health, now - self.t0, error=f"{type(exc).__name__}: {exc}"
            )
            tick_decision = None
            filtered = True
            status = "error"
        filter_s = time.perf_counter() - t_f
        self.filter_ms.append(1e3 * filter_s)
        if self._twin is not None and x is not None and all_finite(u_op):
            self._rehearsal_in = (x, u_op, heading)
        # (in simulated time the vehicle waits for the answer: no call overruns there)
        if (
            self.avoidance
            and filter_s > period
            and cmd.action is Action.SEND
            and not virtualtime.is_virtual()
        ):
            # the answer is for a state a whole period old: not sent
            cmd = self.policy(None, u_op, health, now, error=f"overran {1e3 * filter_s:.1f} ms")
            self.event("filter_overrun", now, ms=round(1e3 * filter_s, 2))
        self.actions[cmd.action.value] += 1
        if cmd.action is Action.SEND:
            self.driver.send(cmd.u, yaw_rate if reading is not None else 0.0)
        elif cmd.action is Action.HOVER:
            self.driver.hover()
        self._u_in_force = sent_input(self.model, cmd)
        if trace is not None and sim is not None:
            trace.u_operator.append(u_op)
            trace.u_sent.append(sim.flight.last_input.copy())
            if not self.avoidance:
                trace.status.append("off")
            else:
                trace.status.append(status or ("error" if filtered else "stale"))
            trace.reasons.append(
                cmd.reason
                if cmd.action is Action.SEND
                else f"{'hover' if cmd.action is Action.HOVER else 'land'}: {cmd.reason}"
            )
            trace.x_seen.append(np.full(self.model.n_x, np.nan) if x is None else x)
            trace.heading_seen.append(heading)
            if self.observer is not None:
                d_now = self.flt.disturbance
                trace.disturbance_seen.append(np.full(3, np.nan) if d_now is None else d_now)
        sent_at = asyncio.get_running_loop().time()
        self.processing_ms.append(1e3 * (sent_at - now))
        if self._newest_pose is not None:
            self.latency_ms.append(1e3 * (sent_at - self._newest_pose.t_s))
            self.pose_age_ms.append(1e3 * (now - self._newest_pose.t_s))
        # what the command asks of the vehicle, for the estimate's next prediction (after the
        # send: not on the command's path)
        if self.assembler.takes_commands:
            acc = commanded_acceleration(self.model, x, heading, cmd)
            if acc is not None:
                self.assembler.add_acceleration(now, acc)
        override = 0.0
        if reading is not None and np.all(np.isfinite(u_op)):
            sent = cmd.u if cmd.action is Action.SEND else self.model.hover_input()
            override = float(np.max(np.abs(sent - u_op) / span))
        if cmd.overridden and cmd.reason != "filter off":
            self.overridden += 1
            self.override_sum += override
        self.input.feedback(override)
        self._failsafe_events(cmd.reason, cmd.action, now)
        if self._tty or self._zenoh is not None:  # (only the display and the bus read it)
            self.last = {
                "t_s": round(now - self.t0, 3),
                "operator": [round(float(v), 3) for v in u_op],
                "sent": [round(float(v), 3) for v in cmd.u] if cmd.action is Action.SEND else None,
                "action": cmd.action.value,
                "reason": cmd.reason,
                "status": status,
                "position_m": None if x is None else [round(float(v), 3) for v in x[:3]],
                "velocity_m_s": None if x is None else [round(float(v), 3) for v in x[3:6]],
                "clearance_m": None if x is None else round(clearance, 3),
                "pose_age_ms": None if pos_age is None else round(1e3 * pos_age, 1),
                "input_age_ms": None if input_age is None else round(1e3 * input_age, 1),
                "filter_ms": round(1e3 * filter_s, 3),
                "avoidance": self.avoidance,
            }
            self._publish("tick", self.last)
        if self.recorder is not None:
            self._record_tick(
                now,
                u_op,
                yaw_rate,
                reading,
                input_age,
                cmd,
                tick_decision,
                status,
                filter_s,
                heading,
                e,
                clearance,
                health,
                override,
            )
        if cmd.action is Action.LAND:
            self._freeze_true_clearance()
            self.event("landing", now, reason=cmd.reason)
            self.finished_reason = f"failsafe: {cmd.reason}"
            self._landing_reason = self.finished_reason
            await self._land()
            return True
        return False

    def _record_tick(
        self,
        now: float,
        u_op: FloatArray,
        yaw_rate: float,
        reading: Any,
        input_age: float | None,
        cmd: Any,
        decision: Any,
        status: str | None,
        filter_s: float,
        heading: float,
        e: Any,
        clearance: float,
        health: Health,
        override: float,
    ) -> None:
        """The tick's messages, queued for the writer thread (never waited for)."""
        rec = self.recorder
        t = now - self.t0
        sticks = (
            None
            if reading is None
            else [reading.roll, reading.pitch, reading.throttle, reading.yaw]
        )
        rec.record(
            "/operator",
            t,
            {
                "t_s": t,
                "u": u_op,
                "sticks": sticks,
                "yaw_rate_rad_s": yaw_rate,
                "input_age_s": input_age,
            },
        )
        rec.record(
            "/command",
            t,
            {
                "t_s": t,
                "action": cmd.action.value,
                "u": cmd.u if cmd.action is Action.SEND else None,
                "reason": cmd.reason,
                "override": override,
                "avoidance": self.avoidance,
            },
        )
        rec.record(
            "/decision",
            t,
            {
                "t_s": t,
                "status": status,
                "u_operator": u_op,
                "u_safe": None if decision is None else decision.u_safe,
                "n_constraints": None if decision is None else len(decision.constraints),
                "filter_ms": 1e3 * filter_s,
                "heading_rad": heading,
                # what the filter predicted with (world ENU m/s^2; logs.replay sets it)
                "disturbance_m_s2": None if self.observer is None else self.flt.disturbance,
            },
        )
        if e is not None:
            if self.model.n_x == 12:
                q = quaternion_from(e.x[6:9], e.yaw_rad)
            else:
                q = np.array([0.0, 0.0, math.sin(e.yaw_rad / 2), math.cos(e.yaw_rad / 2)])
            rec.record("/tf", t, frame_transform(t, e.x[:3], q))
            if self.ticks % SCENE_EVERY == 1:
                rec.record(
                    "/scene",
                    t,
                    vehicle_scene(
                        t,
                        e.x[:3],
                        self.flt.config.radius_m,
                        None if decision is None else decision.nominal_path,
                        None if decision is None else decision.safe_path,
                    ),
                )
            rec.record(
                "/state",
                t,
                {
                    "t_s": t,
                    "x": e.x,
                    "yaw_rad": e.yaw_rad,
                    "position_sd_m": np.sqrt(np.diag(e.covariance)[:3]),
                    "position_age_s": e.position_age_s,
                    "velocity_age_s": e.velocity_age_s,
                    "clearance_m": None if math.isinf(clearance) else clearance,
                },
            )
        rec.record(
            "/health",
            t,
            {
                "t_s": t,
                "position_age_s": health.position_age_s,
                "velocity_age_s": health.velocity_age_s,
                "input_age_s": health.input_age_s,
                "link": "lost" if self._link_lost else "ok",
            },
        )

    async def _button(self, kind: str, now: float) -> bool:
        if kind in ("lost", "connected"):
            self.event("input_" + kind, now, input=self.input_uri)
            return False
        if kind == "avoidance_off" and self.avoidance:
            self.avoidance = False
            self.event("avoidance_off", now)
        elif kind == "avoidance_on" and not self.avoidance and self.cfg.filter != "none":
            self.avoidance = True
            self.flt.reset()
            self.event("avoidance_on", now)
        elif kind == "land":
            self._freeze_true_clearance()
            self.event("land", now, by="operator")
            self._landing_reason = "the operator's land button"
            await self._land()
            self.finished_reason = "landed by the operator"
            return True
        elif kind == "emergency":
            self._freeze_true_clearance()
            self.event("emergency", now, by="operator")
            await self.driver.emergency()
            self.finished_reason = "emergency"
            return True
        return False

    async def _land_at_end(self) -> None:
        """The flight over (its duration, Ctrl-C, an error) with the vehicle still airborne:
        brake (hover until it moves slower than SETTLE_SPEED_M_S, at most SETTLE_S), then land,
        each step an event (`landing`, then `landed` or `land_unconfirmed`: _land). A vehicle
        already on the ground (landed by a failsafe or the operator) is left alone."""
        tel = self.driver.telemetry
        if tel is None or not tel.flight_state.airborne:
            return
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        self.event("landing", t0, reason=self.finished_reason)
        self._landing_reason = self.finished_reason
        self.driver.hover()
        while loop.time() - t0 < SETTLE_S:
            t = self.driver.telemetry
            v = None if t is None else t.velocity_m_s
            if v is None or math.hypot(float(v[0]), float(v[1])) < SETTLE_SPEED_M_S:
                break
            await asyncio.sleep(0.05)
        await self._land(t0)

    async def _land(self, t0: float | None = None) -> None:
        """Land (given LAND_TIMEOUT_S): the event `landed` with the seconds since t0 (the
        landing's start; now when None), or `land_unconfirmed` with the driver's error where
        the vehicle does not confirm it (a lost link: its own failsafe then has it); the
        outcome is the summary's `landing`."""
        loop = asyncio.get_running_loop()
        t0 = loop.time() if t0 is None else t0
        try:
            await asyncio.wait_for(self.driver.land(), LAND_TIMEOUT_S)
        except (DriverError, TimeoutError) as exc:
            err = str(exc) or f"not on the ground within {LAND_TIMEOUT_S:g} s"
            self.landing = {"landed": False, "seconds": round(loop.time() - t0, 2), "error": err}
            self.event("land_unconfirmed", loop.time(), error=err)
            return
        self.landing = {"landed": True, "seconds": round(loop.time() - t0, 2)}
        self.event("landed", loop.time(), seconds=self.landing["seconds"])

    def _failsafe_events(self, reason: str, action: Action, now: float) -> None:
        kind = None
        if reason.startswith(("stale position", "no position", "stale velocity", "no velocity")):
            kind = "pose_stale"
        elif reason.startswith(("stale input", "no input")):
            kind = "input_lost"
        elif reason.startswith("filter error") or reason.startswith("nonfinite"):
            kind = "filter_error"
        if kind is not None and action is Action.LAND:
            kind += "_land"
        if kind != self._failsafe:
            if kind is not None:
                self.event("failsafe", now, kind=kind, action=action.value, reason=reason)
            elif self._failsafe is not None:
                self.event("failsafe_cleared", now, was=self._failsafe)
            self._failsafe = kind

    # -- display and bus ---------------------------------------------------------------------

    async def _display(self) -> None:
        if not self._tty:
            return
        drawn = 0
        while True:
            await asyncio.sleep(0.2)
            lines = self._status_lines()
            if drawn:
                self.out.write(f"\x1b[{drawn}A")
            for ln in lines:
                self.out.write("\r\x1b[K" + ln + "\n")
            self.out.flush()
            drawn = len(lines)

    def _status_lines(self) -> list[str]:
        s = self.last
        if not s:
            return ["waiting to arm ..."]
        tel = self.driver.telemetry
        battery = "-" if tel is None or tel.battery_pct is None else f"{tel.battery_pct:.0f} %"
        link = "LOST" if self._link_lost else "ok"
        av = "ON" if self.avoidance else "OFF (deliberately: y turns it back on)"
        jit = _percentiles(self.jitter_ms[-250:])
        flt = _percentiles(self.filter_ms[-250:])
        first = f"t {s['t_s']:7.1f} s   avoidance {av}   {s['action']}: {s['reason']}"
        if self._landing_reason is not None:  # the ticks are over: what the vehicle does now
            state = "-" if tel is None else tel.flight_state.value
            height = (
                ""
                if tel is None or tel.position_m is None
                else f"   height {float(tel.position_m[2]):.2f} m"
            )
            first = f"LANDING ({self._landing_reason})   vehicle {state}{height}"
        return [
            first,
            f"operator {s['operator']}   sent {s['sent']}",
            f"position {s['position_m']}   clearance {s['clearance_m']} m",
            f"pose age {s['pose_age_ms']} ms   input age {s['input_age_ms']} ms   link {link}"
            f"   battery {battery}",
            f"loop jitter p99 {jit['p99']} ms   filter p99 {flt['p99']} ms",
        ]

    async def _publisher(self) -> None:
        if self._zenoh is None:
            return
        prefix = self.cfg.zenoh
        while True:
            what, payload = await self._queue.get()
            self._zenoh.put(f"{prefix}/{what}", json.dumps(payload).encode())

    # -- the end -------------------------------------------------------------------------------

    def summary(self, now: float) -> dict[str, object]:
        collided = None
        true_min = None
        if self.sim_min_clearance is not None:
            m = self.sim_min_clearance
            collided = bool(m < 0.0)
            true_min = None if math.isinf(m) else round(m, 4)
        ticks = max(1, self.ticks)
        return {
            "vehicle": self.cfg.vehicle_uri,
            "pose": self.cfg.pose or "vehicle://",
            "input": self.input_uri,
            "world": self.world.name,
            "tau_s": self.flt.config.tau_s,
            "rate_hz": self.cfg.rate_hz,
            "tick": self.cfg.tick,
            "pose_ticks": self.pose_ticks,
            "finished": self.finished_reason,
            "warmup_s": round(self.warmup_s, 3),
            # the control loop's span: airborne to the last tick (a landing after it not
            # included)
            "flight_s": round(
                getattr(self, "t_last_tick", now)
                - getattr(self, "t_airborne", now)
                + (1.0 / self.cfg.rate_hz if hasattr(self, "t_last_tick") else 0.0),
                3,
            ),
            "ticks": self.ticks,
            "actions": dict(self.actions),
            "skipped_ticks": self.skipped,
            "collided": collided,
            "min_clearance_m": None
            if math.isinf(self.min_clearance)
            else round(self.min_clearance, 4),
            "true_min_clearance_m": true_min,
            "overridden_share": round(self.overridden / ticks, 4),
            "mean_override": round(self.override_sum / max(1, self.overridden), 4),
            "jitter_ms": _percentiles(self.jitter_ms),
            "filter_ms": _percentiles(self.filter_ms),
            # the rehearsals' own calls (FlyConfig.rehearse; none when it is off)
            "rehearsals": len(self.rehearsals.all_ms),
            "rehearsal_ms": _percentiles(self.rehearsals.all_ms),
            "rehearsals_slow": self.rehearsals.slow,
            # the garbage collections run after the ticks' commands (FlyConfig.collect), per
            # generation, and their durations
            "collections": {f"gen{g}": n for g, n in enumerate(self.collector.counts)},
            "collection_ms": _percentiles(self.collector.ms),
            # collections in flight that it did not run (Python's own with collect off)
            "collections_unplanned": len(self.collector.unplanned_ms),
            "collection_unplanned_ms": _percentiles(self.collector.unplanned_ms),
            "collection_before_takeoff_ms": None
            if self.collector.first_ms is None
            else round(self.collector.first_ms, 2),
            # from the newest pose's arrival to the command sent: its wait for the tick (up to a
            # pose period) and the tick's own work (processing: tick start to command sent)
            "added_latency_ms": _percentiles(self.latency_ms),
            "processing_ms": _percentiles(self.processing_ms),
            "pose_age_at_tick_ms": _percentiles(self.pose_age_ms),
            "failsafes": [
                e for e in self.events if e["event"] in ("failsafe", "link_lost", "filter_overrun")
            ],
            "avoidance_off_events": sum(1 for e in self.events if e["event"] == "avoidance_off"),
            "published": self.cfg.zenoh is not None,
            "zenoh_prefix": self.cfg.zenoh,
            "published_dropped": self.publish_dropped,
            "events": len(self.events),
        }


def _config_table(cfg: FlyConfig, input_uri: str, world: str) -> dict[str, str]:
    """The flight's configuration as the log's `config` metadata (a log is self-contained)."""
    out = {f.name: str(getattr(cfg, f.name)) for f in fields(cfg) if f.name != "mapping"}
    out.update(
        vehicle=cfg.vehicle_uri,
        input=input_uri,
        world=world,
        mapping=json.dumps(dataclasses.asdict(cfg.mapping)),
    )
    return out


def _open_publisher(prefix: str) -> Any:
    from drivers.zenohpose import ZenohAddress, open_session

    session = open_session(ZenohAddress(prefix), f"zenoh://{prefix}")
    return session


async def fly(cfg: FlyConfig, out: TextIO | None = None) -> tuple[int, dict[str, object] | None]:
    """Fly; (exit status, summary). 0 done, 1 collided (in simulation), 2 could not fly
    (the message on stderr), 130 interrupted (Ctrl-C, SIGTERM: the vehicle landed first)."""
    loop = asyncio.get_running_loop()
    flight = Flight(cfg, out)

    def interrupt() -> None:
        flight.interrupted = True
        flight.stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, interrupt)
    summary = None
    try:
        summary = await flight.run()
    except (DriverError, FlyConfigError, ValueError, OSError) as exc:
        print(f"groundstation fly: {exc}", file=sys.stderr)
        return 2, None
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
        rec = flight.recorder
        if rec is not None:
            if summary is not None:
                summary["log"] = str(rec.path) if rec.path is not None else None
                summary["log_dropped"] = rec.stats.dropped
                if rec.live is not None:
                    summary["live"] = rec.live.url
                rec.record("/summary", loop.time() - flight.t0, summary)
            await asyncio.to_thread(rec.close)  # the file finished, even after an error
    if flight.interrupted:
        return 130, summary
    return (1 if summary["collided"] else 0), summary


def format_summary(s: dict[str, Any]) -> str:
    j, f, a = s["jitter_ms"], s["filter_ms"], s["added_latency_ms"]
    lines = [
        f"flew {s['vehicle']} with {s['input']}, pose {s['pose']}, world {s['world']}: "
        f"{s['finished']} after {s['flight_s']} s",
        f"collided: {s['collided']}   smallest clearance {s['min_clearance_m']} m (estimated)"
        + (
            f", {s['true_min_clearance_m']} m (true)"
            if s["true_min_clearance_m"] is not None
            else ""
        ),
        f"ticks {s['ticks']} {s['actions']}, skipped {s['skipped_ticks']}; overridden "
        f"{100 * float(s['overridden_share']):.1f} % of ticks, mean override "
        f"{s['mean_override']}",
        f"loop jitter p50 {j['p50']} p99 {j['p99']} ms; filter p50 {f['p50']} p99 {f['p99']} "
        f"ms; added latency p50 {a['p50']} p99 {a['p99']} ms (of it processing p99 "
        f"{s['processing_ms']['p99']} ms); warm-up {s['warmup_s']} s; rehearsals "
        f"{s['rehearsals']} (p99 {s['rehearsal_ms']['p99']} ms)",
        f"failsafes: {len(s['failsafes'])}"
        + "".join(
            f"\n  {e['t_s']} s {e.get('kind', e['event'])}: {e.get('reason', '')}"
            for e in s["failsafes"]
        ),
    ]
    landing = s.get("landing")
    if landing:
        lines.append(
            f"landed in {landing['seconds']} s"
            if landing["landed"]
            else f"landing not confirmed after {landing['seconds']} s: {landing['error']}"
        )
    if s.get("log"):
        lines.append(
            f"log: {s['log']}" + (f" ({s['log_dropped']} dropped)" if s.get("log_dropped") else "")
        )
    if s.get("live"):
        lines.append(f"served live on {s['live']}")
    return "\n".join(lines)


async def watch(
    prefix: str,
    connect: str | None,
    duration_s: float | None,
    as_json: bool,
    out: TextIO | None = None,
) -> int:
    """`groundstation watch`: what a flying ground station publishes under `prefix` (its
    ticks and events), from this or another machine, printed as they come (ticks at most
    5 a second)."""
    from drivers.zenohpose import ZenohAddress, open_session

    out = out or sys.stdout
    loop = asyncio.get_running_loop()
    address = ZenohAddress(prefix, connect=(connect,) if connect else ())
    try:
        session = await asyncio.to_thread(open_session, address, f"zenoh://{prefix}")
    except DriverError as exc:
        print(f"groundstation watch: {exc}", file=sys.stderr)
        return 2
    inbox: asyncio.Queue[tuple[str, bytes]] = asyncio.Queue()

    def on_sample(sample: Any) -> None:  # zenoh's thread
        loop.call_soon_threadsafe(
            inbox.put_nowait, (str(sample.key_expr), bytes(sample.payload.to_bytes()))
        )

    sub = session.declare_subscriber(f"{prefix}/**", on_sample)
    last_tick = -math.inf
    end = math.inf if duration_s is None else loop.time() + duration_s
    shown = 0
    try:
        while (left := end - loop.time()) > 0:
            try:
                key, data = await asyncio.wait_for(inbox.get(), min(left, 1.0))
            except TimeoutError:
                continue
            try:
                msg = json.loads(data)
            except ValueError:
                continue
            is_tick = key.endswith("/tick")
            if is_tick and loop.time() - last_tick < 0.2:
                continue
            if is_tick:
                last_tick = loop.time()
            shown += 1
            if as_json:
                print(json.dumps({"key": key, **msg}), file=out, flush=True)
            elif is_tick:
                print(
                    f"{msg['t_s']:8.2f} s  {msg['action']}: {msg['reason']}  position "
                    f"{msg['position_m']}  clearance {msg['clearance_m']} m  operator "
                    f"{msg['operator']}  sent {msg['sent']}",
                    file=out,
                    flush=True,
                )
            else:
                print(f"{msg['t_s']:8.2f} s  EVENT {msg['event']}", file=out, flush=True)
    finally:
        sub.undeclare()
        await asyncio.to_thread(session.close)
    return 0
