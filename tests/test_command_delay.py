"""A vehicle that follows a setpoint only after a command delay (ArduCopter's shaping of a
GUIDED setpoint, 0.3-0.5 s: issue 12): the filter predicts from where the setpoints already
sent leave the vehicle, and the vehicle that really is that late stays out of the margin."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from avoidance import FilterConfig, FilterStatus, SafetyFilter, VelocityModel, VelocityParams
from avoidance.errors import InvalidInputError
from avoidance.policy import CommandPolicy, Health
from drivers.errors import UriError
from drivers.sim import SimConfig
from groundstation.closedloop import run_closed_loop
from groundstation.vehicles import filter_model, open_vehicle, vehicle_profile
from groundstation.worlds import load_world
from tests.processes import run_gs

A, B, C = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 0.5])


def _policy() -> CommandPolicy:
    u = np.array([7.0, 7.0, 1.0])
    return CommandPolicy(-u, u, np.zeros(3))


def test_in_flight_is_what_the_vehicle_flies_over_the_delay() -> None:
    p = _policy()
    # nothing sent yet: the vehicle hovers through the delay
    [(seconds, u, heading)] = p.in_flight(0.0, 0.3, 0.5)
    assert seconds == pytest.approx(0.3) and not u.any() and heading == 0.5
    for t, u, h in ((0.0, A, 0.1), (0.02, B, 0.2), (0.04, C, 0.3)):
        p.record_sent(t, u, h, keep_s=0.05)
    got = p.in_flight(0.06, 0.05, 0.4)
    # at 0.06 the vehicle follows what was sent at 0.01 or before (A), B from 0.07, C from 0.09
    want = [(0.01, A, 0.1), (0.02, B, 0.2), (0.02, C, 0.3)]
    assert len(got) == len(want)
    for (s, u, h), (ws, wu, wh) in zip(got, want, strict=True):
        assert s == pytest.approx(ws) and np.array_equal(u, wu) and h == wh
    assert sum(s for s, _, _ in got) == pytest.approx(0.05)
    assert p.in_flight(0.06, 0.0, 0.4) == []
    p.reset()
    assert len(p.in_flight(0.06, 0.05, 0.4)) == 1


def test_what_is_older_than_the_delay_is_forgotten_but_the_input_in_force() -> None:
    p = _policy()
    for k in range(100):
        p.record_sent(0.02 * k, A * k / 100, 0.0, keep_s=0.1)
    assert len(p._sent) <= 7  # 0.1 s of 20 ms ticks, and the one in force before them
    first = p.in_flight(1.98, 0.1, 0.0)[0]
    np.testing.assert_allclose(first[1], A * 94 / 100)  # sent at 1.88, in force at 1.98


def _euler(x: np.ndarray, segments: list, params: VelocityParams) -> np.ndarray:
    """The velocity model's response, integrated independently in tiny Euler steps."""
    x = np.array(x, dtype=float)
    for seconds, u, heading in segments:
        c, s = math.cos(heading), math.sin(heading)
        uw = np.array([c * u[0] - s * u[1], s * u[0] + c * u[1], u[2]])  # world frame
        n = round(seconds / 1e-4)
        for _ in range(n):
            a = (uw - x[3:6]) / params.time_constant_s
            norm = float(np.linalg.norm(a))
            if norm > params.max_accel_m_s2:
                a *= params.max_accel_m_s2 / norm
            x[0:3] += 1e-4 * x[3:6]
            x[3:6] += 1e-4 * a
    return x


def test_the_filter_predicts_from_where_the_commands_in_flight_leave_the_vehicle() -> None:
    params = VelocityParams(max_speed_xy_m_s=7.0, command_delay_s=0.3)
    world = load_world("square-20")
    late = SafetyFilter(VelocityModel(params), world, FilterConfig(tau_s=1.25))
    plain = SafetyFilter(
        VelocityModel(VelocityParams(max_speed_xy_m_s=7.0)), world, FilterConfig(tau_s=1.25)
    )
    assert late.command_delay_s == 0.3 and plain.command_delay_s == 0.0
    heading = math.pi / 2  # forward is north, toward the wall at y = 10
    x = np.array([1.0, 2.0, 3.0, 0.0, 5.0, 0.0])
    segments = [(0.1, np.array([5.0, 0.0, 0.0]), heading), (0.2, np.array([7.0, 2.0, 0.0]), 1.4)]
    late.set_commands_in_flight(segments)
    ahead = _euler(x, segments, params)
    np.testing.assert_allclose(late._after_in_flight(x, heading), ahead, atol=2e-3)
    u = np.array([7.0, 0.0, 0.0])
    d_late, d_plain = late(x, u, heading), plain(ahead, u, heading)
    assert d_late.status is d_plain.status is FilterStatus.CONSTRAINED
    np.testing.assert_allclose(d_late.u_safe, d_plain.u_safe, atol=0.02)
    # and it is not the answer from the state itself: the in-flight inputs close on the wall
    assert plain(x, u, heading).u_safe[0] > d_late.u_safe[0] + 0.5
    late.reset()
    plain.reset()
    np.testing.assert_allclose(late(x, u, heading).u_safe, plain(x, u, heading).u_safe)


def test_bad_commands_in_flight_name_what_is_wrong() -> None:
    flt = SafetyFilter(VelocityModel(VelocityParams(command_delay_s=0.3)), load_world("square-20"))
    for bad, message in (
        ([(-0.1, A, 0.0)], "finite seconds >= 0"),
        ([(0.1, A, math.nan)], "finite seconds >= 0"),
        ([(0.1, A)], "must be \\(seconds, input, heading\\)"),
        ([(0.1, np.array([math.nan, 0.0, 0.0]), 0.0)], "not finite"),
        (3, "segments"),
    ):
        with pytest.raises(InvalidInputError, match=message):
            flt.set_commands_in_flight(bad)


@pytest.mark.parametrize(("told", "most_into_margin_m"), [(False, math.inf), (True, 0.01)])
def test_a_vehicle_that_is_late_by_the_delay_stays_out_of_the_margin(
    told: bool, most_into_margin_m: float
) -> None:
    """Full stick at a wall 19 m ahead, on a plant that follows each command 0.5 s late: told
    the delay, the filter keeps it out of the 0.7 m margin and still takes it to the wall's
    clearance; not told, it goes several centimetres in (the check can fail)."""
    delay = 0.5
    params = VelocityParams(max_speed_xy_m_s=7.0, command_delay_s=delay if told else 0.0)
    flt = SafetyFilter(
        VelocityModel(params), load_world("square-20"), FilterConfig(tau_s=1.25, margin_m=0.7)
    )
    plant = VelocityModel(VelocityParams(max_speed_xy_m_s=7.0))
    run = run_closed_loop(
        flt,
        np.array([0.0, -9.0, 3.0, 0.0, 0.0, 0.0]),
        lambda t, x: np.array([0.0, 7.0, 0.0]),
        12.0,
        plant=plant,
        sim=SimConfig(floor_z_m=None, command_latency_s=delay),
    )
    into_margin = 0.7 - float(np.min(run.clearance))
    assert not run.collided
    if told:
        assert into_margin <= most_into_margin_m
        assert run.x[-1][1] > 8.95  # at the clearance (y = 9), not short of it
    else:
        assert into_margin > 0.02


def test_the_profile_names_the_delay_in_a_uri_and_the_simulated_vehicle_has_it() -> None:
    uri = "sim://square-20?model=velocity&speed=7&delay=0.3&latency_s=0.02"
    assert vehicle_profile(uri).command_delay_s == 0.3
    assert filter_model(uri).command_delay_s == 0.3
    assert open_vehicle(uri).flight.vehicle.config.command_latency_s == pytest.approx(0.32)
    assert vehicle_profile("mavlink:tcp:127.0.0.1:5760?delay=0").command_delay_s == 0.0
    for bad in ("delay=-0.1", "delay=3", "delay=soon"):
        with pytest.raises(UriError, match="delay"):
            vehicle_profile(f"mavlink:tcp:127.0.0.1:5760?{bad}")


def test_tick_tells_the_filter_the_commands_in_flight() -> None:
    params = VelocityParams(max_speed_xy_m_s=7.0, command_delay_s=0.1)
    flt = SafetyFilter(VelocityModel(params), load_world("square-20"), FilterConfig(tau_s=1.25))
    policy = _policy()
    x = np.array([0.0, 0.0, 3.0, 0.0, 0.0, 0.0])
    for k in range(10):
        tick = policy.tick(flt, x, np.array([7.0, 0.0, 0.0]), 0.0, Health.fresh(), 0.02 * k)
        assert tick.decision is not None
        told = flt._in_flight
        assert sum(s for s, _, _ in told) == pytest.approx(0.1)
    # by now the last 0.1 s of sends are full forward: that is what the vehicle flies
    assert all(np.array_equal(u, [7.0, 0.0, 0.0]) for _, u, _ in told)


def test_a_flight_with_a_delay_replays_to_the_bit(tmp_path: Path) -> None:
    """`fly` on a simulated vehicle with a command delay, logged, then `logs replay`: the
    replay rebuilds what each tick had in flight from the log's commands and decides every
    tick as the flight did (and differently without them)."""
    from logs.replay import replay

    uri = "sim://square-20?model=velocity&speed=5&delay=0.3&takeoff_m=2"
    r = run_gs(
        "fly", "--vehicle", uri, "--world", "square-20", "--input", "script://wander?seed=2",
        "--duration", "6", "--log", str(tmp_path), "--zenoh", "off", "--json",
        cwd=tmp_path, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    [log] = tmp_path.glob("*.mcap")
    same = replay(str(log))
    assert same["ticks"] > 200 and same["differing"] == 0, same
    # the same flight replayed by a model that is told no delay decides differently
    import dataclasses

    import logs.replay as rp

    model = rp._model

    def without_delay(contents: object) -> VelocityModel:
        params = model(contents).params  # type: ignore[arg-type, attr-defined]
        return VelocityModel(dataclasses.replace(params, command_delay_s=0.0))

    try:
        rp._model = without_delay  # type: ignore[assignment]
        told_none = replay(str(log))
    finally:
        rp._model = model
    assert told_none["differing"] > 0


def test_the_input_flown_now_is_the_one_the_delay_has_let_through() -> None:
    """in_flight's first segment is the input the vehicle flies now (the one the disturbance
    observer reads the vehicle against)."""

    def now_flown(p: CommandPolicy, now: float) -> np.ndarray:
        return p.in_flight(now, 0.3, 0.0)[0][1]

    p = _policy()
    assert not now_flown(p, 0.5).any()  # nothing sent yet: hover
    for t, u in ((0.0, A), (0.02, B), (0.04, C)):
        p.record_sent(t, u, 0.0, keep_s=0.5)
    assert np.array_equal(now_flown(p, 0.33), B)  # sent at 0.02, flown from 0.32
    assert np.array_equal(now_flown(p, 0.29), np.zeros(3))  # A is flown from 0.30 only
    assert np.array_equal(now_flown(p, 0.30), A)
    assert np.array_equal(now_flown(p, 0.34), C)


def test_the_disturbance_observer_of_a_late_vehicle_reads_the_input_it_flies() -> None:
    """A plant that is the filter's model but for following each command 0.3 s late, with no
    wind: told the delay, the observer compares the vehicle's acceleration with the model's
    under the input the vehicle is flying (the one sent a delay ago), so it measures almost
    nothing; compared with the newest input, a full-stick start or a stop would read as a
    push of the acceleration limit, there for the delay (the check fails without it)."""
    from estimation import DisturbanceConfig
    from groundstation.campaign import estimator_for

    delay = 0.3
    params = VelocityParams(max_speed_xy_m_s=4.0, command_delay_s=delay)
    flt = SafetyFilter(
        VelocityModel(params), load_world("square-20"), FilterConfig(tau_s=1.25, margin_m=0.7)
    )
    sim = SimConfig(floor_z_m=None, command_latency_s=delay)
    run = run_closed_loop(
        flt,
        np.array([0.0, -6.0, 3.0, 0.0, 0.0, 0.0]),
        lambda t, x: np.array([4.0 if t < 4.0 else -4.0, 0.0, 0.0]),
        6.0,
        plant=VelocityModel(VelocityParams(max_speed_xy_m_s=4.0)),
        sim=sim,
        estimator=estimator_for(sim),
        disturbance=DisturbanceConfig(time_constant_s=0.1, max_m_s2=3.0),
    )
    assert run.disturbance_seen is not None
    measured = np.linalg.norm(run.disturbance_seen, axis=1)
    assert np.isfinite(measured[100:]).all()
    # (the newest input read against it: 3 m/s^2, the bound, on a tenth of the ticks)
    assert np.nanpercentile(measured, 90) < 0.5 and np.nanmax(measured) < 1.0, measured
    assert not run.collided
