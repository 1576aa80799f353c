"""The simulated vehicle's core: what separates it from the filter's model, all seeded."""

from __future__ import annotations

import math

import numpy as np
import pytest

from avoidance import ArDroneModel, VelocityModel
from drivers.errors import DriverError
from drivers.sim import SimConfig, SimVehicle
from drivers.types import FlightState


def _fly(config: SimConfig, seed: int, u: np.ndarray, seconds: float = 1.0) -> SimVehicle:
    v = SimVehicle(
        VelocityModel(),
        np.array([0, 0, 1.0, 0, 0, 0]),
        config=config,
        rng=np.random.default_rng(seed),
    )
    t = 0.0
    while t < seconds - 1e-9:
        v.command(u, t)
        t += 0.02
        v.advance_to(t)
    return v


def test_same_seed_same_flight_other_seed_other_flight() -> None:
    cfg = SimConfig(gust_m_s2=1.0, pose_noise_m=0.01)
    u = np.array([1.0, 0.0, 0.0])
    a, b, c = _fly(cfg, 1, u), _fly(cfg, 1, u), _fly(cfg, 2, u)
    assert np.array_equal(a.state, b.state)
    assert not np.allclose(a.state, c.state)


def test_command_latency_delays_the_response() -> None:
    u = np.array([1.0, 0.0, 0.0])
    late = SimVehicle(
        VelocityModel(), np.array([0, 0, 1.0, 0, 0, 0]), config=SimConfig(command_latency_s=0.1)
    )
    late.command(u, 0.0)
    late.advance_to(0.09)
    assert late.state[3] == 0.0
    late.advance_to(0.2)
    assert late.state[3] > 0.1


def test_a_lower_command_rate_holds_commands() -> None:
    v = SimVehicle(
        VelocityModel(), np.zeros(6), config=SimConfig(command_period_s=0.1, floor_z_m=None)
    )
    v.command(np.array([1.0, 0, 0]), 0.0)
    v.advance_to(0.01)
    v.command(np.array([-1.0, 0, 0]), 0.01)  # arrives inside the period: waits for it
    v.advance_to(0.09)
    assert v.state[3] > 0
    v.advance_to(0.3)
    assert v.state[3] < 0


def test_inputs_saturate_at_the_plant_bounds() -> None:
    big = _fly(SimConfig(), 0, np.array([50.0, 0, 0]), 3.0)
    lim = _fly(SimConfig(), 0, np.array([2.0, 0, 0]), 3.0)
    assert big.state[3] == pytest.approx(lim.state[3])


def test_pose_delay_noise_and_dropout() -> None:
    cfg = SimConfig(pose_delay_s=0.1, pose_noise_m=0.0, pose_dropout=0.5)
    v = SimVehicle(
        VelocityModel(), np.array([0, 0, 1.0, 1.0, 0, 0]), config=cfg, rng=np.random.default_rng(4)
    )
    v.command(np.array([1.0, 0, 0]), 0.0)
    v.advance_to(1.0)
    seen = [v.observe(1.0) for _ in range(400)]
    got = [s for s in seen if s is not None]
    assert 150 < len(got) < 250
    assert got[0].position_m is not None
    assert got[0].position_m[0] == pytest.approx(0.9, abs=0.006)  # 0.1 s old at 1 m/s
    noisy = SimVehicle(VelocityModel(), np.zeros(6), config=SimConfig(pose_noise_m=0.01))
    xs = np.array([noisy.observe(0.0).position_m for _ in range(2000)])  # type: ignore[union-attr]
    assert np.std(xs[:, 0]) == pytest.approx(0.01, rel=0.1)


def test_yaw_turns_the_body_frame_input() -> None:
    v = SimVehicle(VelocityModel(), np.array([0, 0, 1.0, 0, 0, 0]), yaw_rad=math.pi / 2)
    v.command(np.array([1.0, 0, 0]), 0.0)  # forward, while facing +y
    v.advance_to(2.0)
    assert v.state[4] > 0.9 and abs(v.state[3]) < 1e-9
    assert v.heading_state()[3] == pytest.approx(v.state[4])
    v.command(np.array([0.0, 0, 0]), 2.0, yaw_rate_rad_s=0.5)
    v.advance_to(3.0)
    assert v.yaw_rad == pytest.approx(math.pi / 2 + 0.5)


def test_motors_off_falls_to_the_floor_and_rests() -> None:
    v = SimVehicle(ArDroneModel(), np.r_[0, 0, 1.0, np.zeros(9)], motors_on=False)
    assert v.truth().flight_state == FlightState.EMERGENCY  # in the air without motors
    v.advance_to(0.3)
    assert 0 < v.state[2] < 1.0 - 0.5 * 9.81 * 0.3**2 + 0.01
    v.advance_to(1.0)
    assert v.on_ground and v.truth().flight_state == FlightState.LANDED
    assert v.truth().altitude_m == 0.0


def test_clearance_is_tracked_and_bad_input_is_refused() -> None:
    v = SimVehicle(
        VelocityModel(), np.array([0, 0, 1.0, 0, 0, 0]), clearance=lambda p: 2.0 - float(p[0])
    )
    v.command(np.array([2.0, 0, 0]), 0.0)
    v.advance_to(2.0)
    assert v.collided and v.min_clearance_m < 0
    with pytest.raises(DriverError, match="finite"):
        v.command(np.array([math.nan, 0, 0]), 2.0)
    with pytest.raises(DriverError, match="start state"):
        SimVehicle(VelocityModel(), np.zeros(5))
    with pytest.raises(DriverError, match="pose_dropout"):
        SimConfig(pose_dropout=1.5)


def test_sim_uri_builds_a_wrong_noisy_plant_and_names_bad_parts() -> None:
    from drivers.errors import UriError
    from groundstation.vehicles import sim_driver

    d = sim_driver(
        "sim://lab?model=velocity&mismatch=0.3&noise_m=0.01&seed=4&x=-1&y=0.5&command_period_s=0.03"
    )
    assert d.kind == "velocity" and d.input_names[0] == "vx_cmd_m_s"
    assert d.vehicle.plant.params.time_constant_s == pytest.approx(0.52)  # type: ignore[attr-defined]
    assert d.vehicle.config.pose_noise_m == 0.01
    assert d.vehicle.config.command_period_s == 0.03
    assert d.vehicle.state[:3] == pytest.approx([-1.0, 0.5, 0.0])
    for uri, message in (
        ("sim://lab?colour=red", "unknown parameter 'colour'"),
        ("sim://lab?model=blimp", "model must be"),
        ("sim://no-such-world", "no-such-world"),
        ("sim://lab?x=1", "both x and y"),
        ("sim://lab?dropout=2", "pose_dropout"),
        ("sim://lab?command_period_s=-1", "command_period_s"),
    ):
        with pytest.raises(UriError, match=message):
            sim_driver(uri)


@pytest.mark.parametrize("kind", ["ardrone", "velocity"])
def test_the_take_off_climbs_and_the_landing_descends_at_the_uris_speeds(kind: str) -> None:
    """takeoff_speed and landing_speed are the vertical speeds of the two manoeuvres (capped
    at the vehicle's vertical bound): twice as fast, each takes about half as long."""
    from drivers.errors import UriError
    from groundstation.vehicles import sim_driver

    def times(query: str) -> tuple[float, float]:
        flight = sim_driver(f"sim://lab?model={kind}{query}").flight

        def until(state: FlightState, t0: float) -> float:  # the seconds it took
            t = t0
            while flight.state != state:
                t += 0.02
                flight.advance_to(t)
                assert t < t0 + 30.0, flight.state
            return t - t0

        t0 = flight.vehicle.t_s
        flight.takeoff(t0)
        up = until(FlightState.HOVERING, t0)
        flight.land(t0 + up)
        return up, until(FlightState.LANDED, t0 + up)

    slow_up, slow_down = times("")  # the defaults: 0.5 and 0.4 m/s
    fast_up, fast_down = times("&takeoff_speed=1&landing_speed=0.8")
    assert 0.4 < fast_up / slow_up < 0.75, (slow_up, fast_up)
    assert 0.4 < fast_down / slow_down < 0.75, (slow_down, fast_down)
    capped = sim_driver(f"sim://lab?model={kind}&takeoff_speed=50").flight
    assert capped.takeoff_speed_m_s == float(capped.u_max[capped._vz_index])
    for bad in ("takeoff_speed=0", "landing_speed=-1", "landing_speed=nan"):
        with pytest.raises(UriError, match=bad.split("=")[0]):
            sim_driver(f"sim://lab?model={kind}&{bad}")
