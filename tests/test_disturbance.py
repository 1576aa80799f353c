"""The model's error measured in flight and predicted with (estimation.disturbance, issue 12):
a vehicle pushed steadily toward a wall by what the filter's model does not know must not
creep into the margin while every prediction says it stops in time."""

from __future__ import annotations

import math

import numpy as np
import pytest

from avoidance import FilterConfig, InvalidInputError, SafetyFilter
from avoidance.models import ArDroneModel, VelocityModel, linear_ardrone_model
from drivers.sim import SimConfig
from estimation import EstimatorConfig, EstimatorError
from estimation.disturbance import DisturbanceConfig, DisturbanceObserver
from groundstation.closedloop import run_closed_loop
from groundstation.worlds import load_world


@pytest.fixture(scope="module")
def lab():
    return load_world("lab")


def test_a_disturbance_is_predicted_as_a_constant_acceleration(lab) -> None:
    """From rest at hover, the velocity vehicle's loop answers a constant acceleration d with
    v = d T (1 - exp(-t/T)) and p = d T (t - T (1 - exp(-t/T))): the filter's path, at a
    heading where the heading frame is turned, is that in the world, to RK4's accuracy."""
    model = VelocityModel()
    # (the whole disturbance: one-sided, the floor below would take its climb)
    flt = SafetyFilter(model, lab, FilterConfig(stop_margin_s=None, disturbance_one_sided_m=0))
    d = np.array([0.2, -0.15, 0.05])
    flt.set_disturbance(d)
    x = np.zeros(6)
    pred = flt.predict(x, np.zeros(3), heading_rad=0.9)
    t = pred.times[:, None]
    T = model.params.time_constant_s
    want_v = d * T * (1.0 - np.exp(-t / T))
    want_p = d * T * (t - T * (1.0 - np.exp(-t / T)))
    assert np.max(np.abs(pred.velocities - want_v)) < 1e-6
    assert np.max(np.abs(pred.positions - want_p)) < 1e-6
    assert abs(pred.positions[-1, 0]) > 0.05  # (a path that moved: the check can fail)
    # and without it the vehicle stays where it is
    flt.set_disturbance(None)
    assert np.max(np.abs(flt.predict(x, np.zeros(3), heading_rad=0.9).positions)) < 1e-12


def test_the_model_flown_as_a_plant_is_not_changed_by_its_filter(lab) -> None:
    """A simulation may fly the filter's own model as its plant: a disturbance told the filter
    must stay in the filter."""
    model = ArDroneModel()
    before = model._params.copy()
    flt = SafetyFilter(model, lab)
    flt.set_disturbance([0.3, 0.0, 0.0])
    flt(np.r_[0.0, 0.0, 1.0, np.zeros(9)], np.zeros(3), 0.4)
    assert model._params.tolist() == before.tolist()
    assert flt.disturbance is not None and flt.disturbance.tolist() == [0.3, 0.0, 0.0]
    flt.reset()
    assert flt.disturbance is None


def test_a_push_toward_the_wall_makes_the_answer_more_careful(lab) -> None:
    """Full stick at the lab's +x wall from 1 m away at 1.5 m/s: told of a push toward the
    wall, the filter lets less speed toward it than the model alone. Told of one away, it
    lets the same (one-sided, the default: only what tightens is believed; the wall is 1.2 m
    away, beyond disturbance_one_sided_m, but ahead of the vehicle within the horizon) or,
    with the whole disturbance (disturbance_one_sided_m = 0), more."""
    model = VelocityModel()
    x = np.array([1.8, 0.0, 1.0, 1.5, 0.0, 0.0])
    u = np.array([2.0, 0.0, 0.0])
    answers = {}
    for reach in (0.5, 0.0):
        flt = SafetyFilter(model, lab, FilterConfig(disturbance_one_sided_m=reach))
        alone = flt(x, u).u_safe[0]
        for name, d in (("toward", [0.5, 0.0, 0.0]), ("away", [-0.5, 0.0, 0.0])):
            flt.reset()
            flt.set_disturbance(d)
            answers[name, reach] = flt(x, u).u_safe[0]
        assert answers["toward", reach] < alone - 0.05
    assert answers["away", 0.5] == pytest.approx(alone, abs=1e-9)
    assert answers["away", 0.0] > alone + 0.1


def test_one_sided_keeps_what_pushes_toward_obstacles_and_drops_what_pushes_away(lab) -> None:
    """The part of a disturbance the filter predicts with, one-sided: near a wall, a push
    along it and toward it is kept, the part away from it is dropped; in a corner, away from
    either wall is dropped; in the open (beyond disturbance_one_sided_m) all of it is kept,
    unless a wall is ahead of the vehicle, at its velocity within the horizon."""
    flt = SafetyFilter(VelocityModel(), lab)
    lo, hi = lab.bounds()
    d = np.array([0.3, 0.2, 0.0])
    # 0.45 m in from the -x wall (within disturbance_one_sided_m), mid-height, mid-y: the
    # wall's outward direction is +x
    p = np.array([lo[0] + 0.45, 0.5 * (lo[1] + hi[1]), 0.5 * (lo[2] + hi[2])])
    assert flt._tightening(p, d) == pytest.approx([0.0, 0.2, 0.0], abs=1e-9)
    assert flt._tightening(p, -d) == pytest.approx(-d, abs=1e-9)
    # 0.45 m from the -x wall and from the +y one (y = 2)
    corner = np.array([lo[0] + 0.45, 1.55, p[2]])
    assert lab.distance(corner, 1.0) == pytest.approx(0.45)
    out = np.array([0.3, -0.2, 0.0])  # away from both
    assert flt._tightening(corner, out) == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)
    assert flt._tightening(corner, -out) == pytest.approx(-out, abs=1e-9)
    # and an obstacle the vehicle moves away from counts only within the reach
    far = np.array([lo[0] + 1.5, 0.0, p[2]])
    assert flt._tightening(far, d) == pytest.approx(d, abs=1e-12)
    toward = np.array([-2.0, 0.0, 0.0])
    assert flt._tightening(far, d, toward, 1.0) == pytest.approx([0.0, 0.2, 0.0], abs=1e-9)
    assert flt._tightening(far, d, -toward, 1.0) == pytest.approx(d, abs=1e-12)
    centre = 0.5 * (lo + hi)
    assert lab.distance(centre, 2.0) > 1.0
    assert flt._tightening(centre, d) == pytest.approx(d, abs=1e-12)


def test_the_compiled_one_sided_part_is_its_reference(lab) -> None:
    """geometry.one_sided_part (what flies) against the numpy reference, on random states
    about the lab's walls, corners and furniture, moving every way, at every horizon: the
    same answer to 1e-12 (not to the bit: numpy's three-element dot products go through the
    BLAS, which fuses multiply-adds on some CPUs and the compiled loop does not: one ulp, seen
    on an AMD EPYC); and it did change some (so the comparison is not of d with itself)."""
    flt = SafetyFilter(ArDroneModel(), lab)
    rng = np.random.default_rng(5)
    lo, hi = lab.bounds()
    changed = 0
    for _ in range(3000):
        p = rng.uniform(lo - 0.3, hi + 0.3)
        v = rng.normal(0.0, 1.0, 3) if rng.random() < 0.8 else None
        d = rng.normal(0.0, 0.5, 3)
        horizon = float(rng.uniform(0.0, 3.5))
        fast = flt._tightening(p, d, v, horizon)
        ref = flt._tightening_python(p, d, v, horizon)
        np.testing.assert_allclose(
            fast, ref, rtol=0.0, atol=1e-12, err_msg=repr((p, v, d, horizon))
        )
        changed += fast.tolist() != d.tolist()
    assert changed > 300


def test_bad_disturbances_are_refused_with_a_clear_error(lab) -> None:
    flt = SafetyFilter(VelocityModel(), lab)
    for bad in ([math.nan, 0, 0], [1.0, 2.0], "up"):
        with pytest.raises(InvalidInputError, match="disturbance must be 3 finite"):
            flt.set_disturbance(bad)
    linear = SafetyFilter(linear_ardrone_model(), lab)
    assert not linear.takes_disturbance
    linear.set_disturbance([0.0, 0.0, 0.0])  # none is always fine
    with pytest.raises(InvalidInputError, match="takes no disturbance"):
        linear.set_disturbance([0.1, 0.0, 0.0])


def test_the_observer_measures_a_steady_error_and_bounds_it() -> None:
    """A vehicle that accelerates 0.4 m/s^2 more than the model says: after the warm-up the
    observer follows it with its time constant; a larger one is bounded; bad values are
    skipped and counted."""
    model = VelocityModel()
    obs = DisturbanceObserver(model, DisturbanceConfig(time_constant_s=1.0, warmup_s=0.5))
    x = np.array([0.0, 0.0, 1.0, 0.5, 0.0, 0.0])
    u = np.array([0.5, 0.0, 0.0])  # the model: no acceleration at its setpoint
    extra = np.array([0.4, 0.0, -0.2])
    assert obs.update(0.0, x, extra, u, 0.0).tolist() == [0.0, 0.0, 0.0]
    got = [obs.update(0.02 * k, x, extra, u, 0.0) for k in range(1, 251)]
    assert np.all(got[20] == 0.0)  # 0.42 s: still warming up
    # at 3 s: 1 - exp(-3) of the way
    assert np.allclose(got[149], extra * (1 - math.exp(-3.0)), atol=1e-9)
    assert np.allclose(got[-1], extra, atol=0.01)
    # the vehicle's own heading frame: a model acceleration turned with it
    obs2 = DisturbanceObserver(model, DisturbanceConfig(warmup_s=0.0))
    a_model = model.world_acceleration(x, np.array([1.5, 0.0, 0.0]), 0.7)
    for k in range(400):
        d = obs2.update(0.02 * k, x, a_model, np.array([1.5, 0.0, 0.0]), 0.7)
    assert np.max(np.abs(d)) < 1e-12
    big = DisturbanceObserver(model, DisturbanceConfig(max_m_s2=0.3, warmup_s=0.0))
    for k in range(300):
        d = big.update(0.02 * k, x, np.array([5.0, 0.0, 0.0]), u, 0.0)
    assert abs(float(np.linalg.norm(d)) - 0.3) < 1e-12
    before = big.value
    big.update(7.0, x, np.array([math.nan, 0.0, 0.0]), u, 0.0)
    big.update(7.1, x, None, u, 0.0)
    assert big.skipped == 2 and big.value.tolist() == before.tolist()


def test_a_bad_observer_configuration_names_the_field() -> None:
    with pytest.raises(EstimatorError, match="time_constant_s"):
        DisturbanceConfig(time_constant_s=0.0)
    with pytest.raises(EstimatorError, match="max_m_s2"):
        DisturbanceConfig(max_m_s2=math.inf)
    with pytest.raises(EstimatorError, match="warmup_s"):
        DisturbanceConfig(warmup_s=-1.0)


@pytest.mark.parametrize("vehicle", ["velocity", "ardrone"])
def test_a_steady_push_into_the_wall_stays_out_of_the_margin(lab, vehicle: str) -> None:
    """The operator holds full stick into the lab's +x wall for 10 s while a steady 0.3 m/s^2
    the model does not know pushes the same way (the plant's kernel told it), the filter fed
    the estimate of 1 cm pose noise. The model alone lets the vehicle creep 3-5 cm into the 10
    cm margin; predicting with the observer's measure it stays within 2 cm of it (issue 12's
    goal)."""
    clearances = {}
    for observed in (False, True):
        model = VelocityModel() if vehicle == "velocity" else ArDroneModel()
        plant = VelocityModel() if vehicle == "velocity" else ArDroneModel()
        assert plant.disturbance_slot is not None
        plant._params[plant.disturbance_slot] = 0.3
        flt = SafetyFilter(model, lab, FilterConfig())
        x0 = np.zeros(model.n_x)
        x0[:3] = (0.0, 0.0, 1.0)
        u = np.zeros(3)
        u[0 if vehicle == "velocity" else 2] = model.u_max[0 if vehicle == "velocity" else 2]
        run = run_closed_loop(
            flt,
            x0,
            lambda t, x, u=u: u,
            10.0,
            plant=plant,
            sim=SimConfig(floor_z_m=None, pose_noise_m=0.01),
            rng=np.random.default_rng(1),
            estimator=EstimatorConfig(),
            disturbance=DisturbanceConfig() if observed else None,
        )
        assert not run.collided
        clearances[observed] = run.min_clearance_m
    margin = FilterConfig().margin_m
    assert clearances[False] < margin - 0.03  # the creep the observer is for
    assert clearances[True] > margin - 0.02


def test_the_observer_is_on_by_default_only_where_the_model_can_be_observed() -> None:
    """The AR.Drone's acceleration is its measured tilt: observed by default. The velocity
    vehicle's model lacks an autopilot's shaping delay (ArduCopter: 0.3-0.5 s), so its error
    read in flight points away from a wall the vehicle is slow to brake for: off for it."""
    from groundstation.closedloop import TOLD_COMMANDS_TIME_CONSTANT_S, default_disturbance

    # on the estimate told the commands (the default) the estimator has smoothed the error
    # already: a short low-pass; on the kinematic estimate the observer's own second
    told = DisturbanceConfig(time_constant_s=TOLD_COMMANDS_TIME_CONSTANT_S)
    assert TOLD_COMMANDS_TIME_CONSTANT_S < DisturbanceConfig().time_constant_s
    assert default_disturbance(ArDroneModel()) == told
    assert default_disturbance(ArDroneModel(), estimate="commands") == told
    assert default_disturbance(ArDroneModel(), estimate="kinematic") == DisturbanceConfig()
    assert default_disturbance(ArDroneModel(), on=False) is None
    assert default_disturbance(VelocityModel()) is None
    assert default_disturbance(linear_ardrone_model()) is None
    # and not on the raw sample
    assert default_disturbance(ArDroneModel(), estimate=False) is None


def test_campaign_reports_say_whether_the_observer_flew() -> None:
    """On by default, for the AR.Drone on an estimate; off when asked."""
    from groundstation.campaign import run_campaign

    def flew(**kw: object) -> object:
        return run_campaign("lab", 2, 5, jobs=1, duration_s=1.0, **kw)["disturbance"]  # type: ignore[arg-type]

    assert flew() is True
    assert flew(disturbance=False) is False
    assert flew(disturbance=True, vehicle="velocity") is False
    assert flew(disturbance=True, estimate="commands") is True
    assert flew(disturbance=True, estimate="kinematic") is True
    assert flew(disturbance=True, estimate=False) is False


@pytest.mark.parametrize("estimate", ["commands", "kinematic"])
def test_the_observer_measures_the_push_on_either_estimate(lab, estimate: str) -> None:
    """A steady 0.3 m/s^2 the model does not know pushes an AR.Drone in hover along +x (the
    lab's middle, no wall within reach): on the estimate told the commands (the default) and
    on the kinematic one, the observer, configured as every flight configures it
    (default_disturbance), measures that push and nothing else. Told the commands, the
    estimate's acceleration is dv/dt, the command's part and the random walk's together:
    before 2026-12-20 it lacked the command's part, and the observer read the drag the model
    predicts as a push too (0.52 m/s^2 here, not 0.3)."""
    from groundstation.closedloop import default_disturbance

    model, plant = ArDroneModel(), ArDroneModel()
    assert plant.disturbance_slot is not None
    plant._params[plant.disturbance_slot] = 0.3
    flt = SafetyFilter(model, lab, FilterConfig())
    x0 = np.zeros(model.n_x)
    x0[:3] = (-1.5, 0.0, 1.0)
    run = run_closed_loop(
        flt,
        x0,
        lambda t, x: np.zeros(3),
        3.0,
        plant=plant,
        sim=SimConfig(floor_z_m=None, pose_noise_m=0.01),
        rng=np.random.default_rng(2),
        estimator=EstimatorConfig(use_commands=estimate == "commands"),
        disturbance=default_disturbance(model, estimate=estimate),
    )
    assert run.disturbance_seen is not None
    assert set(run.status) == {"free"}  # nothing near: the hover was flown as asked
    assert run.x[-1, 3] > 0.3  # the push did move it: the model's drag came into play
    seen = run.disturbance_seen[-50:].mean(axis=0)  # the last second
    # measured 0.31 (commands), 0.27 (kinematic), each within 0.04 of the rest of the push
    assert 0.25 < seen[0] < 0.36, seen
    assert abs(seen[1]) < 0.15 and abs(seen[2]) < 0.15, seen  # noise, not a push
