"""One simulator: the campaign's closed loop and the `sim://` driver fly the same vehicle.

The same seeded flight is flown both ways, with every imperfection of the campaign on: by
`groundstation.closedloop.run_closed_loop` (what the campaign and the scenarios measure), and
by the assisted-flight loop over a `SimDriver` in an asyncio loop (what `sim://` flies), whose
clock is simulated so that the comparison does not depend on this machine's speed; and a
campaign's run by `groundstation fly`'s own loop (`campaign --loop fly`). The trajectories
must agree tick for tick.
"""

from __future__ import annotations

import numpy as np
import pytest

from avoidance import SafetyFilter, VelocityModel, VelocityParams
from avoidance.policy import PolicyConfig
from drivers.sim import SimConfig, SimFlight, SimVehicle
from drivers.sim.driver import SimDriver
from drivers.types import Telemetry
from groundstation import virtualtime
from groundstation.assist import fly_assisted
from groundstation.campaign import fly_flight
from groundstation.closedloop import run_closed_loop
from groundstation.worlds import load_world

CONFIG = SimConfig(
    pose_noise_m=0.01,
    pose_delay_s=0.04,
    pose_dropout=0.05,
    command_latency_s=0.02,
    command_period_s=0.03,
    gust_m_s2=0.2,
    floor_z_m=None,
)
DT = 0.02
SECONDS = 6.0


def _operator(t: float, x: np.ndarray) -> np.ndarray:
    """Full speed at the far wall, then along it and into the corner, with feedback on the
    state (so that a difference in what either loop saw would change its input)."""
    if t < 2.5:
        return np.array([2.0, 0.0, 0.0])
    return np.array([2.0, 1.5, -0.3 * (x[2] - 1.0)])


def _setup() -> tuple[SafetyFilter, VelocityModel, np.ndarray]:
    world = load_world("lab")
    flt = SafetyFilter(VelocityModel(), world)
    # the plant is not the filter's model: 30 % slower
    plant = VelocityModel(VelocityParams(time_constant_s=VelocityParams().time_constant_s * 1.3))
    lo, hi = world.bounds()
    x0 = np.zeros(6)
    x0[:3] = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, 1.0]
    return flt, plant, x0


# the campaign's imperfections; and a pose link so lossy that the policy hovers at times
LOSSY = SimConfig(pose_noise_m=0.01, pose_dropout=0.96, command_latency_s=0.04, floor_z_m=None)


@pytest.mark.parametrize("config", [CONFIG, LOSSY], ids=["campaign", "lossy"])
def test_the_campaigns_loop_and_sim_driver_fly_the_same_flight(config: SimConfig) -> None:
    flt, plant, x0 = _setup()
    policy = PolicyConfig()
    run = run_closed_loop(
        flt,
        x0,
        _operator,
        SECONDS,
        control_dt_s=DT,
        plant=plant,
        sim=config,
        rng=np.random.default_rng(42),
        policy=policy,
    )

    truth: list[np.ndarray] = []
    vehicle = SimVehicle(plant, x0, config=config, rng=np.random.default_rng(42))
    driver = SimDriver(vehicle, "velocity", rate_hz=1 / DT, airborne=True)

    def operator(t: float, tel: Telemetry) -> np.ndarray:
        truth.append(vehicle.state)
        assert tel.position_m is not None and tel.velocity_m_s is not None
        return _operator(t, np.concatenate([tel.position_m, tel.velocity_m_s]))

    async def fly() -> object:
        await driver.open()
        try:
            return await fly_assisted(driver, flt, operator, SECONDS, rate_hz=1 / DT, policy=policy)
        finally:
            await driver.close()

    flown = virtualtime.run(fly())
    n = min(len(truth), len(run.reasons))
    assert n >= round(SECONDS / DT) - 1
    # the flight did meet the wall (the comparison is not of free flight), and over the lossy
    # link the policy hovered the vehicle for want of a fresh pose
    assert sum(r == "constrained" for r in run.reasons) > 20
    if config is LOSSY:
        assert run.hover_ticks > 5
    assert list(flown.status[:n]) == list(run.reasons[:n])  # type: ignore[attr-defined]
    np.testing.assert_allclose(np.array(truth[:n]), run.x[:n], atol=1e-9)
    sent = flown.u_sent[:n]  # type: ignore[attr-defined]
    send = ~np.isnan(sent[:, 0])
    np.testing.assert_allclose(sent[send], run.u_safe[:n][send], atol=1e-12)
    assert run.min_clearance_m > 0.0


@pytest.mark.parametrize("pattern", ["every-tick", "irregular"])
def test_a_flight_depends_on_its_commands_not_on_how_often_it_is_looked_at(
    pattern: str,
) -> None:
    """The simulator integrates its own frames and ticks: a caller that advances it every
    20 ms and one that advances it at random moments, sending the same commands at the same
    times, fly the same flight (gusts, samples and all)."""

    def fly(looks: np.ndarray) -> np.ndarray:
        v = SimVehicle(VelocityModel(), np.array([0, 0, 1.0, 0, 0, 0]), config=CONFIG)
        flight = SimFlight(v, "velocity", airborne=True)
        out = []
        sends = iter(np.arange(0.0, 3.0, 0.1))
        t_send = next(sends)
        for t in looks:
            while t_send is not None and t_send <= t:
                flight.send(np.array([1.0, np.sin(t_send), 0.0]), float(t_send))
                t_send = next(sends, None)
            flight.advance_to(float(t))
        flight.advance_to(3.0)
        out.append(v.state)
        assert flight.latest is not None
        out.append(flight.latest.x)
        return np.array(out)

    regular = fly(np.arange(0.0, 3.0, 0.02))
    rng = np.random.default_rng(7)
    looks = np.sort(rng.uniform(0.0, 3.0, 40)) if pattern == "irregular" else np.arange(0, 3, 0.02)
    np.testing.assert_allclose(fly(looks), regular, atol=1e-12)


@pytest.mark.parametrize(
    ("vehicle", "seed", "estimate"),
    [
        ("ardrone", 0, True),
        ("ardrone", 3, True),
        ("velocity", 1, True),
        ("velocity", 5, True),
        ("ardrone", 3, "commands"),  # the estimator told each command's acceleration
        ("ardrone", 4, "disturbance"),  # the filter told the disturbance observer's measure
    ],
)
def test_groundstation_fly_flies_the_campaigns_flight(
    vehicle: str, seed: int, estimate: bool | str
) -> None:
    """The campaign's run of a seed, flown by the campaign's closed loop and by
    `groundstation fly`'s own loop (groundstation.fly.Flight over the sim:// driver, in
    simulated time: `campaign --loop fly`): the same flight to the last bit, tick for tick
    (the true state, what was sent, every decision), and the same result."""
    observed = estimate == "disturbance"
    if observed:
        estimate = True
    kw = {"vehicle": vehicle, "estimate": estimate, "disturbance": observed}
    closed, flown_closed = fly_flight("lab", "best", seed, **kw)  # type: ignore[arg-type]
    fly, flown_fly = fly_flight("lab", "best", seed, loop="fly", **kw)  # type: ignore[arg-type]
    assert flown_closed.report["disturbance"] is observed
    a, b = flown_closed.run, flown_fly.run
    # the flight did meet the walls, and was flown on the estimate, as `fly` flies
    assert sum(s == "constrained" for s in a.status) > 50
    assert flown_closed.report["estimate"] == estimate
    assert len(a.t) == len(b.t) == 501
    np.testing.assert_array_equal(b.x, a.x)
    np.testing.assert_array_equal(b.x_seen, a.x_seen)
    np.testing.assert_array_equal(b.u_operator, a.u_operator)
    np.testing.assert_array_equal(b.u_safe, a.u_safe)
    assert b.status == a.status and b.reasons == a.reasons
    assert fly == closed
