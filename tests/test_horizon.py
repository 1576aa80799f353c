"""Safety that does not hang on the chosen horizon or the speed (issue 12, point 2), and answers
that hold up where the velocity vehicle's model saturates."""

from __future__ import annotations

import math

import numpy as np
import pytest

from avoidance import (
    ArDroneModel,
    FilterConfig,
    FilterStatus,
    SafetyFilter,
    VelocityModel,
    lab,
)
from avoidance.models import VelocityParams
from avoidance.search import real_violation


def test_stopping_times_of_the_models() -> None:
    v = VelocityModel()  # T = 0.4 s, 2.5 m/s^2
    assert v.stopping_time_s(np.zeros(3)) == pytest.approx(0.4)
    assert v.stopping_time_s(np.array([3.0, 4.0, 0.0])) == pytest.approx(0.4 + 5.0 / 2.5)
    a = ArDroneModel()
    p = a.params
    settle = 8.0 / p.k_d
    assert a.stopping_time_s(np.zeros(3)) == pytest.approx(settle)
    brake = p.g * math.tan(p.max_tilt_rad)
    expect = settle + math.log1p(p.k_drag * 4.0 / brake) / p.k_drag
    assert a.stopping_time_s(np.array([0.0, 4.0, 0.0])) == pytest.approx(expect)
    # a climb at the limit settles (95 %) in 3 / k_p1; a slow one in proportion
    assert a.stopping_time_s(np.array([0.0, 0.0, p.max_vz_m_s])) == pytest.approx(
        settle + 3.0 / p.k_p1
    )


def test_the_horizon_grows_with_the_speed_and_never_shrinks_below_tau() -> None:
    flt = SafetyFilter(VelocityModel(), lab(), FilterConfig(tau_s=0.5))
    slow = flt(np.array([0.0, 0.0, 1.2, 0.2, 0.0, 0.0]), np.zeros(3))
    assert slow.times[-1] == pytest.approx(0.4 + 0.2 / 2.5 + 0.25, abs=0.025)
    fast = flt(np.array([0.0, 0.0, 1.2, 2.0, 0.0, 0.0]), np.zeros(3))
    assert fast.times[-1] == pytest.approx(0.4 + 2.0 / 2.5 + 0.25, abs=0.025)
    hover = flt(np.array([0.0, 0.0, 1.2, 0.0, 0.0, 0.0]), np.zeros(3))
    assert hover.times[-1] == pytest.approx(0.65)  # 0.4 s + margin: above tau 0.5
    long = SafetyFilter(VelocityModel(), lab(), FilterConfig(tau_s=2.0))
    assert long(np.array([0.0, 0.0, 1.2, 2.0, 0.0, 0.0]), np.zeros(3)).times[-1] == 2.0
    capped = SafetyFilter(VelocityModel(), lab(), FilterConfig(tau_s=0.5, max_horizon_s=1.0))
    assert capped(np.array([0.0, 0.0, 1.2, 9.0, 0.0, 0.0]), np.zeros(3)).times[-1] == 1.0
    thesis = SafetyFilter(VelocityModel(), lab(), FilterConfig.thesis(tau_s=0.5))
    assert thesis(np.array([0.0, 0.0, 1.2, 2.0, 0.0, 0.0]), np.zeros(3)).times[-1] == 0.5


@pytest.mark.parametrize("tau_s", [0.5, 0.75])
def test_a_short_horizon_no_longer_flies_into_the_wall(
    tau_s: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    # issue 12: `groundstation scenario tau-wall --tau 0.75 --seed 1` (the AR.Drone at full
    # pitch into the far wall, with the campaign's disturbances) collided 4 cm deep, and 30 cm
    # at tau 0.5: the AR.Drone needs about 1.3 s to stop from its top speed
    import groundstation.campaign as campaign
    from groundstation.scenarios import fly_scenario

    # (then the filter was fed the newest pose sample: --raw-pose; now the estimate, as fly)
    for estimate in (False, True):
        ok = fly_scenario("tau-wall", tau_s, seed=1, estimate=estimate).report
        assert not ok["collided"]
        assert ok["min_clearance_m"] >= 0.1 - 0.02  # within 2 cm of the margin

    def tau_alone(kind, model, world, tau=None):  # type: ignore[no-untyped-def]
        return SafetyFilter(model, world, FilterConfig(tau_s=tau, stop_margin_s=None))

    monkeypatch.setattr(campaign, "make_filter", tau_alone)
    before = fly_scenario("tau-wall", tau_s, seed=1, estimate=False).report
    assert before["collided"]  # the same flight on tau alone


def test_a_saturated_setpoint_far_from_the_wall_is_constrained_not_infeasible() -> None:
    # full stick of 10 m/s at the wall 1.6-2.1 m away: at that setpoint the acceleration
    # saturates and the input has no gradient along it; linearized there the halfspaces
    # allowed nothing (an infeasible answer, hover sent instead of the operator's slower
    # approach). Linearized once more from hover, a setpoint that stops at the wall
    model = VelocityModel(VelocityParams(max_speed_xy_m_s=10.0))
    flt = SafetyFilter(model, lab(bump=False, protrusion=False), FilterConfig(tau_s=1.0))
    for x, v in ((0.5, 1.0), (0.5, 2.0), (1.0, 1.5), (1.0, 2.0)):
        flt.reset()
        d = flt(np.array([x, 0.0, 1.2, v, 0.0, 0.0]), np.array([10.0, 0.0, 0.0]))
        assert d.status is FilterStatus.CONSTRAINED, (x, v, d.status)
        assert 0.5 < d.u_safe[0] < 10.0  # toward the wall, slower
        assert d.safe_path[:, 0].max() <= 3.0 - flt.config.clearance_m + 1e-3


def _states(n: int, seed: int):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    for _ in range(n):
        x = np.zeros(6)
        x[0:3] = rng.uniform([-2.95, -1.95, 0.1], [2.95, 1.95, 2.4])
        x[3:6] = rng.uniform(-3.0, 3.0, 3) * [1, 1, 0.4]
        yield x, rng.uniform(-10.0, 10.0, 3) * [1, 1, 0.1]


def test_an_infeasible_answer_is_never_worse_on_its_path_than_the_operators_input() -> None:
    # the velocity vehicle with a 10 m/s full stick in the lab: many calls are infeasible;
    # measured on the real paths against the call's planes, what is sent violates them no
    # more than the operator's own input would (before: the linearized least violation of a
    # saturated model sometimes turned toward the wall)
    model = VelocityModel(VelocityParams(max_speed_xy_m_s=10.0))
    flt = SafetyFilter(model, lab(), FilterConfig(tau_s=0.5))
    infeasible = 0
    for x, u in _states(400, 11):
        flt.reset()
        d = flt(x, u)
        if d.status is not FilterStatus.INFEASIBLE:
            continue
        infeasible += 1
        planes = [
            (c.normal, c.offset_m, c.contact_time_s) for c in d.constraints if c.kind == "position"
        ]
        op = flt.predict(x, np.clip(u, model.u_min, model.u_max)).positions
        assert real_violation(flt, d.safe_path, planes) <= real_violation(flt, op, planes) + 1e-9
    assert infeasible >= 20  # the case is exercised
