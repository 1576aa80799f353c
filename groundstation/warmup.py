"""Load every compiled kernel a flight can reach before it starts (nothing compiles in a loop).

numba compiles a kernel on its first call, or loads it from its cache (tens of milliseconds
each); the first call of a filter took 11 s on a cold cache, and the first state behind a face
1 s more. `warm_up(flt)` runs a filter of the same model and configuration through every
branch a flight can take (free, constrained with the warm start, infeasible with the fallback
search, inside the clearance, behind a face, at a heading and level) in a small room of its
own, and the plant's step, and says how long it took and whether the cache was cold.
`kernels()` lists the dispatchers, and `loaded_overloads()` counts what they hold: a control
loop that runs after warm_up and leaves that count unchanged compiled and loaded nothing.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np

from avoidance import dynamics, fastloop, geometry, qp
from avoidance.config import FilterConfig
from avoidance.filter import SafetyFilter
from avoidance.models import VehicleModel
from avoidance.world import World, room

FloatArray = np.ndarray


@dataclass(frozen=True)
class WarmUp:
    """seconds: how long the warm-up took; compiled: kernels compiled (not in the cache);
    loaded: kernels loaded from the cache; cold: anything had to be compiled."""

    seconds: float
    compiled: int
    loaded: int

    @property
    def cold(self) -> bool:
        return self.compiled > 0


def kernels() -> list[Any]:
    """Every numba dispatcher of the core: the modules' kernels and those made per model."""
    out: list[Any] = []
    seen: set[int] = set()

    def add(d: Any) -> None:
        if hasattr(d, "overloads") and hasattr(d, "py_func") and id(d) not in seen:
            seen.add(id(d))
            out.append(d)

    mod: ModuleType
    for mod in (dynamics, fastloop, geometry, qp):
        for value in vars(mod).values():
            add(value)
    for ig in dynamics._INTEGRATORS.values():
        for d in ig[:6]:
            add(d)
    for compiled in fastloop._LOOPS.values():  # (loop, search, bisect)
        for d in compiled:
            add(d)
    return out


def _counts() -> tuple[int, int]:
    hits = misses = 0
    for d in kernels():
        hits += sum(d.stats.cache_hits.values())
        misses += sum(d.stats.cache_misses.values())
    return hits, misses


def loaded_overloads() -> int:
    """How many compiled versions the core's dispatchers hold now."""
    return sum(len(d.overloads) for d in kernels())


def _probe_world(grow_m: float = 0.0) -> World:
    """A room whose east wall is at x = 3 m, grown by grow_m on every other side (for a
    clearance that much wider than the default's, so that the probe's states are as far from
    every other surface, relative to the clearance, as with the default)."""
    g = grow_m
    return World(room([-3.0 - g, -3.0 - g, 0.0], [3.0, 3.0 + g, 3.0 + 2 * g]), name="warm-up room")


def warm_up(flt: SafetyFilter, plant: VehicleModel | None = None) -> WarmUp:
    """Load (or compile) every kernel flt's flight can reach; plant: the simulated plant, if
    any, whose step is loaded too. flt itself is left as it was (its warm start forgotten)."""
    t0 = time.perf_counter()
    hits0, misses0 = _counts()
    model = flt.model
    # the probe's states are placed for the default clearance; a wider one (a 2 m clearance
    # for a fast vehicle) moves them back from the wall and the room grows, or every state
    # would start inside the clearance of the floor and no fallback search would be loaded
    grow = max(0.0, flt.config.clearance_m - FilterConfig().clearance_m)
    probe = SafetyFilter(model, _probe_world(grow), flt.config, compiled=flt.compiled)
    u_max = np.asarray(model.u_max, dtype=float)
    # forward at full stick along the heading: the first input axis that moves forward
    forward = np.zeros(model.n_u)
    forward[-1 if model.n_x > 6 else 0] = u_max[-1 if model.n_x > 6 else 0]
    states = []
    for px, vx in ((0.0, 0.0), (1.5, 1.0), (2.2, 3.0), (2.8, 0.5), (3.05, 0.2)):
        # free; constrained; infeasible (the fallback search); inside the clearance; behind
        # the wall's face
        x = np.zeros(model.n_x)
        x[:3] = [px if px > 3.0 else px - grow, 0.0, 1.5 + grow]
        x[3] = vx
        states.append(x)
    for heading in (0.0, 0.4):
        for x in states:
            probe.reset()
            for _ in range(2):  # the second call starts warm
                probe(x, forward, heading)
            probe(x, model.hover_input(), heading)
        probe.predict(states[1], forward, heading)
        if model.command_delay_s > 0:  # the commands in flight, sent at another heading
            probe.reset()
            probe.set_commands_in_flight([(model.command_delay_s, forward, heading + 0.1)])
            probe(states[1], forward, heading)
            probe.set_commands_in_flight(None)
        if probe._bisect_kernel is not None:  # the scaled start's (a horizon of 2.5 s or more)
            probe._horizon_for(states[1])
            probe._bisect_compiled(
                states[1], heading, probe._hover, forward - probe._hover, 0.0, False, 0.5
            )
    near_x = np.zeros(model.n_x)
    near_x[:3] = [2.8 - grow, 0.0, 1.5 + grow]
    probe.world.distance(near_x[:3], 1.0)
    probe.world.nearest_on(np.array([near_x[:3], near_x[:3]]), 1, 1.0)  # (an easing from inside)
    flt.world.distance(np.zeros(3), 1.0)
    # the one-sided part of a measured disturbance (an observer's flight), on the flight's world
    flt._tightening(np.zeros(3), np.full(3, 0.1), np.zeros(3), 1.0)
    for method in ("swept", "offset"):  # the Python-level collision test, on the flight's world
        flt.world.first_contact(np.zeros((2, 3)), 1e-3, method)
    # (the campaign's inside-the-world test of a start)
    geometry.count_crossings(np.zeros(3), np.ones(3), probe.world.triangles)
    model.predict(states[1], forward, flt.config.tau_s, flt.dt_s)
    for m in (model, plant):
        if m is not None:
            m.advance(np.zeros(m.n_x), m.hover_input(), 0.02, 4)
    # what each command asks of the vehicle, for the state estimator (policy's
    # commanded_acceleration): the dynamics kernel itself
    model.world_acceleration(states[1], forward, 0.4)
    flt.reset()
    hits1, misses1 = _counts()
    return WarmUp(time.perf_counter() - t0, misses1 - misses0, hits1 - hits0)
