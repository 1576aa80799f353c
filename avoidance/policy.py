"""What is sent: the one function that turns the filter's decision and the health of every input
into the command of a tick (ARCHITECTURE.md, "Safety rules").

The closed-loop simulator (groundstation.closedloop, and so the scenarios and the campaign), the
assisted flight over a driver (groundstation.assist) and the live loop all call
`CommandPolicy.__call__`: what the campaign measures is what flies.

The rules, in order:
1. A position or a velocity older than `stale_s` (or none yet) means HOVER; older than
   `land_after_s`, LAND. An operator input older than `input_stale_s` (a lost gamepad) the same.
2. With the filter off, the operator's input, clipped to the bounds, is sent.
3. With the filter on, only a decision whose path was checked clear (FREE, CONSTRAINED) sends
   its u_safe. For the others `on_uncleared` decides: "brake" sends the decision's own answer
   for INFEASIBLE (the least-violating input, which brakes as hard as the bounds allow) and
   UNRESOLVED (the last iterate), "hover" sends hover, "last" repeats the last cleared input
   for at most `last_for_s`, then brakes. A filter error or a NONFINITE decision (no path to
   trust) always hovers. The default, "brake", was chosen by measurement (README, "The command
   policy").
4. A NaN or out-of-range input never leaves: every SEND is finite and within the bounds.

`tick` also remembers what each tick put in force (sent_input, over the longest command delay
a profile may name) and, for a filter whose model follows an input only after a command delay
(VehicleModel.command_delay_s), tells the filter the inputs still in flight before asking it
(SafetyFilter.set_commands_in_flight).
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

import numpy as np

from avoidance.decision import Decision, FilterStatus
from avoidance.errors import AvoidanceError, InvalidInputError
from avoidance.finite import all_finite
from avoidance.models import MAX_COMMAND_DELAY_S

FloatArray = np.ndarray
UNCLEARED_CHOICES = ("brake", "hover", "last")
# Ages are differences of clocks (a tick's time less a pose's): one exactly at a bound must
# not fall either side of it by rounding, which differs between a loop's clock and another's
AGE_TOLERANCE_S = 1e-9


class Action(enum.Enum):
    """What the vehicle is told to do this tick."""

    SEND = "send"  # fly the command's u
    HOVER = "hover"  # the driver's hover (hold still / brake to a stop)
    LAND = "land"  # the driver's land


@dataclass(frozen=True)
class Health:
    """How old each input is at the moment of the decision, seconds; None: never received."""

    position_age_s: float | None
    velocity_age_s: float | None
    input_age_s: float | None = 0.0

    @classmethod
    def fresh(cls) -> Health:
        """Every input just arrived (the pure closed loop with no dropout)."""
        return cls(0.0, 0.0, 0.0)


@dataclass(frozen=True)
class PolicyConfig:
    """stale_s: an input older than this means hover; land_after_s: older than this, land;
    input_stale_s: the operator's input's bound; on_uncleared: brake, hover or last (see the
    module); last_for_s: how long "last" may repeat a cleared input; input_land_after_s: the
    operator's input's land bound (None: land_after_s)."""

    stale_s: float = 0.5
    land_after_s: float = 3.0
    input_stale_s: float = 0.5
    on_uncleared: str = "brake"
    last_for_s: float = 0.2
    input_land_after_s: float | None = None  # None: land_after_s

    def __post_init__(self) -> None:
        for name in ("stale_s", "land_after_s", "input_stale_s", "last_for_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise InvalidInputError(
                    f"policy config: {name} must be a finite number of seconds > 0, got {v!r}"
                )
        if self.land_after_s < self.stale_s:
            raise InvalidInputError("policy config: land_after_s must be at least stale_s")
        land = self.input_land_after_s
        if land is not None and not (
            isinstance(land, int | float) and math.isfinite(land) and land >= self.input_stale_s
        ):
            raise InvalidInputError(
                f"policy config: input_land_after_s must be at least input_stale_s, got {land!r}"
            )
        if self.on_uncleared not in UNCLEARED_CHOICES:
            raise InvalidInputError(
                f"policy config: on_uncleared must be one of {', '.join(UNCLEARED_CHOICES)}, "
                f"got {self.on_uncleared!r}"
            )


@dataclass(frozen=True)
class Command:
    """The outcome of one tick: the action, the input u (n_u,) to send for SEND (the hover
    input otherwise), and why, in a few words ("free", "constrained", "infeasible: brake",
    "stale position 0.62 s", ...)."""

    action: Action
    u: FloatArray
    reason: str

    @property
    def overridden(self) -> bool:
        """The filter or a failsafe changed what the operator asked for."""
        return self.reason != "free" and self.reason != "filter off"


class FilterCall(Protocol):
    """What tick() needs of a filter: SafetyFilter's call."""

    def __call__(self, x: Any, u: Any, heading_rad: float = 0.0) -> Decision: ...


class Tick(NamedTuple):
    """What one tick decided: the command; the filter's decision (None when it was not run
    or raised); the error it raised; whether it was run."""

    command: Command
    decision: Decision | None
    error: str | None
    filtered: bool


class CommandPolicy:
    """The decision-to-command policy for one vehicle (input bounds u_min, u_max and hover
    input u_hover); it remembers the last cleared input for "last" (reset() forgets it)."""

    def __init__(
        self,
        u_min: FloatArray,
        u_max: FloatArray,
        u_hover: FloatArray,
        config: PolicyConfig | None = None,
    ) -> None:
        self.u_min = np.asarray(u_min, dtype=float)
        self.u_max = np.asarray(u_max, dtype=float)
        self.u_hover = np.asarray(u_hover, dtype=float)
        self.config = config or PolicyConfig()
        self._last: FloatArray | None = None
        self._last_t = -math.inf
        # what each tick put in force: (time, input, heading), oldest first (in_flight)
        self._sent: deque[tuple[float, FloatArray, float]] = deque()

    def reset(self) -> None:
        """A new flight: nothing carried over."""
        self._last = None
        self._last_t = -math.inf
        self._sent.clear()

    def record_sent(self, now_s: float, u: FloatArray, heading_rad: float, keep_s: float) -> None:
        """Remember that the input u (sent_input) was put in force at now_s at this heading;
        what is older than keep_s before it, but for the newest such (still in force then),
        is forgotten."""
        sent = self._sent
        sent.append((now_s, np.array(u, dtype=float), float(heading_rad)))
        while len(sent) > 1 and sent[1][0] <= now_s - keep_s:
            sent.popleft()

    def in_flight(
        self, now_s: float, delay_s: float, heading_rad: float
    ) -> list[tuple[float, FloatArray, float]]:
        """The inputs a vehicle that follows each input delay_s after it was sent flies from
        now_s to now_s + delay_s, as (seconds, input, heading) in order
        (SafetyFilter.set_commands_in_flight): first the newest input sent at or before
        now_s - delay_s (hover at this heading if none was), then each sent since, from its
        own time plus the delay. Empty for no delay."""
        if delay_s <= 0.0:
            return []
        start = now_s - delay_s
        u, heading = self.u_hover, heading_rad
        t = now_s  # where the current segment begins, on the vehicle's side
        out: list[tuple[float, FloatArray, float]] = []
        for t_sent, u_sent, h_sent in self._sent:
            if t_sent <= start + AGE_TOLERANCE_S:
                u, heading = u_sent, h_sent
                continue
            if t_sent > now_s + AGE_TOLERANCE_S:
                break
            begins = t_sent + delay_s
            if begins > t:
                out.append((begins - t, u, heading))
                t = begins
            u, heading = u_sent, h_sent
        end = now_s + delay_s
        if end > t:
            out.append((end - t, u, heading))
        return out

    def _stop(self, age: float | None, what: str) -> Command | None:
        cfg = self.config
        bound = cfg.input_stale_s if what == "input" else cfg.stale_s
        if age is not None and age <= bound + AGE_TOLERANCE_S:
            return None
        if age is None:
            return Command(Action.HOVER, self.u_hover, f"no {what}")
        land = cfg.land_after_s
        if what == "input" and cfg.input_land_after_s is not None:
            land = cfg.input_land_after_s
        if age > land + AGE_TOLERANCE_S:
            return Command(Action.LAND, self.u_hover, f"stale {what} {age:.2f} s: land")
        return Command(Action.HOVER, self.u_hover, f"stale {what} {age:.2f} s")

    def __call__(
        self,
        decision: Decision | None,
        u_operator: FloatArray,
        health: Health,
        now_s: float,
        *,
        filter_on: bool = True,
        error: str | None = None,
    ) -> Command:
        """The command for this tick. decision: the filter's (None when the filter was not run
        or raised; `error` then says why); u_operator: the operator's input; now_s: the time
        of the tick (for "last")."""
        for age, what in (
            (health.position_age_s, "position"),
            (health.velocity_age_s, "velocity"),
            (health.input_age_s, "input"),
        ):
            stop = self._stop(age, what)
            if stop is not None:
                return stop
        if not filter_on:
            u = self._bounded(u_operator)
            if u is None:
                return Command(Action.HOVER, self.u_hover, "operator input not finite")
            return Command(Action.SEND, u, "filter off")
        if decision is None:
            return Command(Action.HOVER, self.u_hover, f"filter error: {error or 'no decision'}")
        status = decision.status
        if status.cleared:
            cleared = self._bounded(decision.u_safe)
            if cleared is None:
                return Command(Action.HOVER, self.u_hover, "filter answer not finite")
            self._last, self._last_t = cleared, now_s
            return Command(Action.SEND, cleared, status.value)
        if status is FilterStatus.NONFINITE:
            return Command(Action.HOVER, self.u_hover, "nonfinite: hover")
        choice = self.config.on_uncleared
        if choice == "hover":
            return Command(Action.HOVER, self.u_hover, f"{status.value}: hover")
        if choice == "last" and self._last is not None:
            if now_s - self._last_t <= self.config.last_for_s:
                return Command(Action.SEND, self._last, f"{status.value}: last cleared")
        brake = self._bounded(decision.u_safe)
        if brake is None:
            return Command(Action.HOVER, self.u_hover, "filter answer not finite")
        return Command(Action.SEND, brake, f"{status.value}: brake")

    def tick(
        self,
        flt: FilterCall | None,
        x: FloatArray | None,
        u_operator: FloatArray,
        heading_rad: float,
        health: Health,
        now_s: float,
    ) -> Tick:
        """One control tick as every loop runs it (the closed loop, the assisted flight, the
        live loop): the filter flt (None: off) is asked only about a state whose position and
        velocity are fresh (a stale one is not worth a filter call: the answer is hover
        whatever it says), its errors are caught, and __call__ turns the outcome into the
        command."""
        decision: Decision | None = None
        error = None
        delay = float(getattr(flt, "command_delay_s", 0.0)) if flt is not None else 0.0
        fresh = (
            x is not None
            and health.position_age_s is not None
            and health.velocity_age_s is not None
            and health.position_age_s <= self.config.stale_s + AGE_TOLERANCE_S
            and health.velocity_age_s <= self.config.stale_s + AGE_TOLERANCE_S
        )
        if flt is not None and fresh:
            try:
                if delay > 0.0:
                    flt.set_commands_in_flight(  # type: ignore[attr-defined]
                        self.in_flight(now_s, delay, heading_rad)
                    )
                decision = flt(x, u_operator, heading_rad)
            except AvoidanceError as exc:
                error = str(exc)
        cmd = self(decision, u_operator, health, now_s, filter_on=flt is not None, error=error)
        # (every tick's, with the filter off too: what is in flight when it is turned on)
        u_put = cmd.u if cmd.action is Action.SEND else self.u_hover
        self.record_sent(now_s, u_put, heading_rad, MAX_COMMAND_DELAY_S)
        return Tick(cmd, decision, error, flt is not None and fresh)

    def _bounded(self, u: FloatArray) -> FloatArray | None:
        arr = np.asarray(u, dtype=float)
        if arr.shape != self.u_hover.shape or not all_finite(arr):
            return None
        return np.minimum(np.maximum(arr, self.u_min), self.u_max)  # (np.clip is slower)


def sent_input(model: Any, command: Command) -> FloatArray:
    """The input a tick's command puts in force: the one sent, or for hover and a landing the
    model's hover input (what the loops tell the state estimator and the disturbance observer
    the vehicle is flying)."""
    return command.u if command.action is Action.SEND else model.hover_input()


def commanded_acceleration(
    model: Any, x: FloatArray | None, heading_rad: float, command: Command
) -> FloatArray | None:
    """The acceleration (3,) m/s^2, world ENU, that a tick's command asks of the vehicle at
    the state x the tick was given (VehicleModel.world_acceleration; hover's and a landing's:
    the hover input's), for the state estimator's prediction
    (estimation.StateAssembler.add_acceleration); None when x is unknown, the answer is not
    finite, or the model does not predict it well enough to feed an estimator
    (VehicleModel.commands_predict_acceleration: the AR.Drone's does; the velocity vehicle's
    first-order response lacks an autopilot's shaping delay, 0.3-0.5 s on ArduCopter). Every
    loop feeds it the same way: the closed loop, the simulated and the live `fly`."""
    if x is None or not model.commands_predict_acceleration or not all_finite(x):
        return None
    a = model.world_acceleration(x, sent_input(model, command), heading_rad)
    return a if all_finite(a) else None
