"""Replaying a log through the filter: the recorded states and operator inputs, tick by tick
in order, through the filter the flight flew with (rebuilt from the log's `filter` metadata
and its world), or with parameters changed; the report says how the decisions differ. With
nothing changed the decisions are the recorded ones: the regression check for a change to
the core. A flight that predicted with a disturbance observer's estimate of the model's
error recorded it each tick (`/decision`'s `disturbance_m_s2`): the replay predicts with the
recorded value, as the flight did.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

import numpy as np

from avoidance import ArDroneModel, ArDroneParams, FilterConfig, SafetyFilter, VelocityModel, World
from avoidance.errors import InvalidInputError
from avoidance.models import MAX_COMMAND_DELAY_S, VehicleModel, VelocityParams
from avoidance.policy import CommandPolicy
from logs.reader import LogContents, LogError, read_log


def _model(log: LogContents) -> VehicleModel:
    meta = log.metadata.get("filter")
    if meta is None:
        raise LogError(f"{log.path}: no filter metadata (a log from an older version?)")
    params = json.loads(meta["params"])
    name = meta["model"]
    if name.startswith("ardrone"):
        return ArDroneModel(ArDroneParams(**params))
    if name.startswith("velocity"):
        return VelocityModel(VelocityParams(**params))
    raise LogError(f"{log.path}: cannot rebuild the model {name!r}")


def _world(log: LogContents) -> World:
    data = log.attachments.get("world.json")
    if data is None:
        raise LogError(f"{log.path}: the world is not in the log")
    w = json.loads(data)
    return World(np.asarray(w["triangles"], dtype=float), name=w.get("name", "log"))


def _value(text: str) -> Any:
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    if low == "none":  # (a setting whose default is None: the model's own, the horizon's)
        return None
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def filter_from_log(
    log: LogContents, tau_s: float | None = None, changes: dict[str, str] | None = None
) -> SafetyFilter:
    """The flight's filter, with tau_s and `changes` (FilterConfig field: value as text)
    applied; LogError naming an unknown field or a bad value."""
    meta = log.metadata.get("filter")
    if meta is None:
        raise LogError(f"{log.path}: no filter metadata (a log from an older version?)")
    config = json.loads(meta["config"])
    known = {f.name for f in dataclasses.fields(FilterConfig)}
    for key, text in (changes or {}).items():
        if key not in known:
            raise LogError(f"--set {key}: not a filter setting; known: {', '.join(sorted(known))}")
        config[key] = _value(text)
    if tau_s is not None:
        config["tau_s"] = tau_s
    try:
        cfg = FilterConfig(**config)
    except (TypeError, ValueError) as exc:
        raise LogError(f"the changed filter settings are not valid: {exc}") from None
    return SafetyFilter(_model(log), _world(log), cfg)


def tick_inputs(path: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What the filter was called with at every tick of a log whose filter was called, in
    order: states (N, n), operator inputs (N, m), headings (N,) and the disturbance the
    flight predicted with (N, 3; NaN where none). The bench's `apex-30-arducopter` case is
    one real ArduCopter SITL flight's, saved from its log with these."""
    log = read_log(path)
    from avoidance import FilterStatus

    states = {round(m["t_s"], 9): m for m in log.topic("/state")}
    called = {st.value for st in FilterStatus}
    xs, us, hs, ds = [], [], [], []
    for d in log.topic("/decision"):
        st = states.get(round(d["t_s"], 9))
        if d.get("status") not in called or st is None:
            continue
        xs.append(st["x"])
        us.append(d["u_operator"])
        hs.append(float(d.get("heading_rad") or 0.0))
        acc = d.get("disturbance_m_s2")
        ds.append([math.nan] * 3 if acc is None else acc)
    if not xs:
        raise LogError(f"{path}: no tick of the log had its filter called")
    return (
        np.asarray(xs, dtype=float),
        np.asarray(us, dtype=float),
        np.asarray(hs, dtype=float),
        np.asarray(ds, dtype=float),
    )


def replay(
    path: str,
    tau_s: float | None = None,
    changes: dict[str, str] | None = None,
    *,
    disturbance: bool = True,
) -> dict[str, object]:
    """Every tick whose filter was called, replayed in order; the differences reported.
    disturbance: predict with the disturbance each tick recorded (False: the model alone,
    what the flight would have decided without its observer); ticks_with_disturbance counts
    the ticks that were replayed with one."""
    log = read_log(path)
    flt = filter_from_log(log, tau_s, changes)
    states = {round(m["t_s"], 9): m for m in log.topic("/state")}
    from avoidance import FilterStatus

    called = {st.value for st in FilterStatus}
    ticks = [m for m in log.topic("/decision") if m.get("status") in called]
    if not ticks:
        raise LogError(f"{path}: no tick of the log had its filter called")
    span = flt.model.u_max - flt.model.u_min
    same = 0
    differ: list[dict[str, object]] = []
    largest = 0.0
    status_changes: dict[str, int] = {}
    flt.reset()
    observed = 0
    # a model with a command delay predicts from what the ticks before sent (the policy's
    # own record of it, rebuilt from /command: CommandPolicy.tick, SafetyFilter
    # .set_commands_in_flight)
    delay = flt.command_delay_s
    sent = CommandPolicy(flt.model.u_min, flt.model.u_max, flt.model.hover_input())
    commands = sorted(log.topic("/command") if delay > 0 else [], key=lambda m: m["t_s"])
    headings = {round(m["t_s"], 9): m.get("heading_rad") for m in log.topic("/decision")}
    next_command = 0
    for d in ticks:
        st = states.get(round(d["t_s"], 9))
        if st is None:
            continue
        heading = float(d.get("heading_rad") or 0.0)
        if delay > 0:
            while next_command < len(commands) and commands[next_command]["t_s"] < d["t_s"]:
                c = commands[next_command]
                u_c = c.get("u")
                sent.record_sent(
                    float(c["t_s"]),
                    flt.model.hover_input() if u_c is None else np.asarray(u_c, dtype=float),
                    float(headings.get(round(c["t_s"], 9)) or 0.0),
                    MAX_COMMAND_DELAY_S,
                )
                next_command += 1
            flt.set_commands_in_flight(sent.in_flight(float(d["t_s"]), delay, heading))
        x = np.asarray(st["x"], dtype=float)
        u = np.asarray(d["u_operator"], dtype=float)
        acc = d.get("disturbance_m_s2") if disturbance else None
        if acc is not None:
            observed += 1
        try:
            flt.set_disturbance(acc)
        except InvalidInputError as exc:
            raise LogError(f"{path}: tick {d['t_s']:.3f} s: {exc}") from None
        got = flt(x, u, heading)
        want = None if d.get("u_safe") is None else np.asarray(d["u_safe"], dtype=float)
        delta = math.inf if want is None else float(np.max(np.abs(got.u_safe - want) / span))
        if delta <= 1e-9 and got.status.value == d["status"]:
            same += 1
            continue
        largest = max(largest, delta if math.isfinite(delta) else 1.0)
        key = f"{d['status']} -> {got.status.value}"
        status_changes[key] = status_changes.get(key, 0) + 1
        if len(differ) < 20:
            differ.append(
                {
                    "t_s": round(d["t_s"], 3),
                    "recorded": d["status"],
                    "replayed": got.status.value,
                    "delta": round(delta, 6),
                }
            )
    n = same + sum(status_changes.values())
    return {
        "file": str(path),
        "tau_s": flt.config.tau_s,
        "changed": dict(changes or {}),
        "ticks": n,
        "identical": same,
        "differing": n - same,
        "largest_difference": round(largest, 6),
        "ticks_with_disturbance": observed,
        "status_changes": status_changes,
        "first_differences": differ,
    }
