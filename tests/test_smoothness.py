"""Smoothness of the sent input (issue 17): how it is measured, and that every scenario and
campaign report carries it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from avoidance import Decision, FilterConfig, FilterStatus, SafetyFilter, VelocityModel, World
from avoidance.errors import InvalidInputError
from avoidance.world import room
from groundstation import campaign
from groundstation.closedloop import smoothness
from groundstation.scenarios import fly_scenario

LO = np.array([-1.0, -0.5, 0.0])
HI = np.array([1.0, 0.5, 2.0])


def test_a_jump_counts_unless_the_operator_asked_for_it() -> None:
    op = np.zeros((5, 3))
    sent = np.zeros((5, 3))
    sent[2, 1] = 0.6  # 60 % of the roll range, the operator still
    s = smoothness(sent, op, LO, HI)
    assert s.jumps_over_half == 2 and s.jumps_over_quarter == 2  # up at tick 2, down at 3
    assert s.max_step == pytest.approx(0.6)
    assert s.mean_step == pytest.approx(2 * 0.6 / (4 * 3))
    op[2:, 1] = 0.5  # the operator moved the stick too: asked for
    asked = smoothness(sent, op, LO, HI)
    assert asked.jumps_over_half == 1  # the way down at tick 3 was not asked for
    # ticks that sent nothing (NaN rows) are left out, not read as jumps
    sent[3] = np.nan
    assert smoothness(sent, op, LO, HI).max_step == pytest.approx(0.6)


def _room_filter(**cfg: float) -> SafetyFilter:
    # a 20 x 20 m room (walls at +-10 m), clearance 2 m, the velocity vehicle facing +y
    world = World(room([-10.0, -10.0, 0.0], [10.0, 10.0, 10.0]))
    return SafetyFilter(VelocityModel(), world, FilterConfig(tau_s=1.25, margin_m=1.7, **cfg))


def _clear(flt: SafetyFilter, path: np.ndarray) -> bool:
    return flt.world.first_contact(path, flt.config.clearance_m - 1e-6) is None


FULL_AHEAD = np.array([2.0, 0.0, 0.0])  # full stick at the wall at y = 10 (yaw pi/2)
NEAR = np.array([0.0, 6.6, 5.0, 0.0, 1.5, 0.0])  # 1.4 m short of its clearance, at 1.5 m/s


def test_a_correction_eases_off_by_at_most_two_steps_a_tick_with_its_path_clear() -> None:
    # the wall's correction, then the vehicle 1.5 m farther back: the nearest clear input is
    # far more of the operator's; the correction shrinks toward it step by step, each clear
    flt = _room_filter()
    span = flt.model.u_max - flt.model.u_min
    step = flt.config.smooth_step * span
    first = flt(NEAR, FULL_AHEAD, math.pi / 2)
    back = NEAR + np.array([0.0, -1.5, 0.0, 0.0, -0.5, 0.0])
    target = _room_filter(smooth_step=0.0)(back, FULL_AHEAD, math.pi / 2)
    last = first.u_safe - FULL_AHEAD
    sent = [first.u_safe]
    for _ in range(20):
        d = flt(back, FULL_AHEAD, math.pi / 2)
        assert d.status.cleared and _clear(flt, d.safe_path)
        corr = d.u_safe - FULL_AHEAD
        assert np.all(np.abs(corr - last) <= 2 * step + 1e-12)
        last = corr
        sent.append(d.u_safe)
    moves = np.abs(np.diff(sent, axis=0)).max(axis=1)
    assert moves[0] > 0.5 * step[0]  # it does ease off, not hold on
    np.testing.assert_allclose(sent[-1], target.u_safe, atol=0.1 * step[0])  # and gets there


def test_the_operators_own_jump_passes_at_once() -> None:
    # pressed at the wall, then the operator pulls full back: that is sent on the same tick,
    # not ramped (only the avoidance's change to the input is limited)
    flt = _room_filter()
    assert flt(NEAR, FULL_AHEAD, math.pi / 2).status is FilterStatus.CONSTRAINED
    back = np.array([-2.0, 0.0, 0.0])
    d = flt(NEAR, back, math.pi / 2)
    assert d.u_safe.tolist() == back.tolist() and not d.changed


def test_off_in_the_thesis_and_from_inside_only_with_smooth_inside() -> None:
    inside = np.array([0.0, 8.2, 5.0, 0.0, 0.0, 0.0])
    for flt in (_room_filter(smooth_inside=False), _room_filter(smooth_step=0.0)):
        flt(NEAR, FULL_AHEAD, math.pi / 2)
        assert not flt(inside, FULL_AHEAD, math.pi / 2).smoothed
    cfg = FilterConfig.thesis()
    assert cfg.smooth_step == 0.0 and not cfg.smooth_inside
    with pytest.raises(InvalidInputError, match="smooth_step"):
        FilterConfig(smooth_step=-0.1)
    with pytest.raises(InvalidInputError, match="smooth_step"):
        FilterConfig(smooth_step=float("nan"))


def _leaves_as_an_eased_input_must(flt: SafetyFilter, path: np.ndarray, floor: float) -> bool:
    """Out of the clearance at the exit step and clear from there; never nearer anything
    than floor before it; never more than smooth_tolerance_m into a new clearance."""
    rho, k, w = flt.config.clearance_m, flt._exit_k, flt.world
    return (
        w.first_contact(path, rho - flt.config.smooth_tolerance_m - 1e-6) is None
        and w.distance(path[k], rho) >= rho - 1e-3 - 1e-9
        and w.first_contact(path[k:], rho - 1e-3 - 1e-9) is None
        and min(w.distance(p, rho) for p in path[: k + 1]) >= floor - 1e-9
    )


def test_from_inside_the_clearance_a_correction_eases_off_onto_paths_that_leave_it() -> None:
    # 5 cm inside the wall's clearance, full stick at it; the velocity estimate jumps to
    # 0.8 m/s toward the wall for three calls (a brake: full reverse) and back to rest: the
    # reverse is let go of a step a call, each eased path out of the clearance by the exit
    # step, clear after it and no nearer the wall until then than the answer's less the
    # tolerance, and then the answer itself. Without smooth_inside it is let go at once.
    velocities = (0.0, 0.0, 0.8, 0.8, 0.8, 0.0, 0.0, 0.0, 0.0, 0.0)

    def fly(flt: SafetyFilter) -> list[tuple[Decision, np.ndarray | None]]:
        """Each call's decision and the path of the answer it eased (None: none eased)."""
        answers: list[np.ndarray] = []
        real = flt._eased_inside

        def spy(*args: object) -> object:  # (xh, p0, rot, level, u0, u0_list, u_safe, safe, rho)
            answers.append(np.array(args[7]))
            return real(*args)

        flt._eased_inside = spy  # type: ignore[method-assign]
        out = []
        for vy in velocities:
            n = len(answers)
            d = flt(np.array([0.0, 8.05, 5.0, 0.0, vy, 0.0]), FULL_AHEAD, math.pi / 2)
            out.append((d, answers[-1] if len(answers) > n else None))
        return out

    flt, plain = _room_filter(), _room_filter(smooth_inside=False)
    eased, jumped = fly(flt), fly(plain)
    step = flt.config.smooth_step * (flt.model.u_max - flt.model.u_min)
    moves = np.abs(np.diff([d.u_safe for d, _ in eased], axis=0))
    plain_moves = np.abs(np.diff([d.u_safe for d, _ in jumped], axis=0))
    assert plain_moves[4].max() > 3 * step[0]  # let go at once: the jump eased below
    assert not any(d.smoothed for d, _ in jumped)
    assert np.all(moves[4:] <= step + 1e-9), moves
    released = [(d, a) for d, a in eased[5:] if d.smoothed]
    assert len(released) >= 3
    rho, k = flt.config.clearance_m, flt._exit_k
    for d, answer in released:
        assert d.status is FilterStatus.CONSTRAINED and answer is not None
        floor = min(flt.world.distance(p, rho) for p in answer[: k + 1])
        floor = max(floor - flt.config.smooth_tolerance_m, flt.config.radius_m)
        assert _leaves_as_an_eased_input_must(flt, d.safe_path, floor)
    np.testing.assert_array_equal(eased[-1][0].u_safe, jumped[-1][0].u_safe)


def _configured(monkeypatch: pytest.MonkeyPatch, **changes: float) -> None:
    """Every filter the scenarios make from now on (campaign.make_filter) with these
    FilterConfig fields changed."""
    real_make_filter = campaign.make_filter

    def changed(kind: str, model: object, world: object, tau_s: float | None = None) -> object:
        flt = real_make_filter(kind, model, world, tau_s)  # type: ignore[arg-type]
        cfg = dataclasses.replace(flt.config, **changes)  # type: ignore[union-attr]
        return SafetyFilter(flt.model, flt.world, cfg)  # type: ignore[union-attr]

    monkeypatch.setattr(campaign, "make_filter", changed)


def _totals(monkeypatch: pytest.MonkeyPatch | None, name: str) -> tuple[int, float, float]:
    """(jumps over a quarter, the largest mean step, the smallest clearance) over seeds 1-3,
    the filter fed the newest pose sample (--raw-pose: the chatter at its worst)."""
    reports = [fly_scenario(name, seed=seed, estimate=False).report for seed in (1, 2, 3)]
    smooth = [r["smoothness"] for r in reports]
    return (
        sum(s["jumps_over_quarter"] for s in smooth),  # type: ignore[index]
        max(s["mean_step"] for s in smooth),  # type: ignore[index]
        min(float(r["min_clearance_m"]) for r in reports),  # type: ignore[arg-type]
    )


@pytest.mark.parametrize("name", ["wall", "edge"])
def test_disturbed_scenarios_chatter_less_and_stay_clear(
    monkeypatch: pytest.MonkeyPatch, name: str
) -> None:
    calm = fly_scenario(name).report["smoothness"]
    assert set(calm) == {"max_step", "mean_step", "jumps_over_half", "jumps_over_quarter"}  # type: ignore[arg-type]
    assert calm["jumps_over_half"] == 0  # type: ignore[index]
    eased = _totals(None, name)
    _configured(monkeypatch, smooth_step=0.0)
    before = _totals(monkeypatch, name)
    # issue 17: the same seeds (campaign disturbances, the newest pose sample) jump less often
    # and move less per tick, and touch nothing
    assert eased[0] < 0.6 * before[0], (eased, before)
    assert eased[1] < before[1], (eased, before)
    assert eased[2] > 0.0 and before[2] > 0.0


def test_fed_the_estimate_the_disturbed_edge_never_jumps_over_half() -> None:
    # `groundstation scenario edge --seed N`: the state estimator's estimate (what `fly` feeds
    # the filter; --raw-pose: the noisy, late pose sample instead): half the mean step, and
    # no tick over half a range on these seeds (README, Measured: Smoothness)
    raw = [fly_scenario("edge", seed=s, estimate=False).report for s in (1, 2, 3)]
    est = [fly_scenario("edge", seed=s).report for s in (1, 2, 3)]  # (the default)
    assert all(r["estimate"] for r in est) and not any(r["estimate"] for r in raw)
    assert sum(r["smoothness"]["jumps_over_half"] for r in est) == 0  # type: ignore[index]
    for a, b in zip(raw, est, strict=True):
        assert b["smoothness"]["mean_step"] < 0.7 * a["smoothness"]["mean_step"]  # type: ignore[index]
        assert not b["collided"]


def _weighted(flt: SafetyFilter, v: np.ndarray, u0: np.ndarray) -> float:
    w = np.asarray(flt.solver.weight)
    return float((v - u0) @ w @ (v - u0))


@pytest.mark.parametrize(
    ("center", "share"),
    [
        ((0.0, 0.0, 0.0), 0.1),
        ((0.0, 0.0, 0.0), 0.2),
        ((-0.5, 0.3, 0.0), 0.2),
        ((1.0, 0.5, 0.1), 0.1),
    ],
)
def test_the_nearest_clear_input_within_a_step_is_found_in_its_box(
    center: tuple[float, float, float], share: float
) -> None:
    # the easing's second try (issue 17): where the line toward the new answer leaves the
    # clear set, the filter's own iteration with the step's box as its bounds. Against every
    # input of a 9 x 9 x 9 grid over the box whose path is clear: none is nearer the
    # operator's (in the filter's metric), and the answer is in the box, its path clear
    flt = _room_filter()
    span = flt.model.u_max - flt.model.u_min
    xa = flt.model.check_state(NEAR)
    xh, p0, rot = flt._heading_state(xa, math.pi / 2)
    c, half = np.array(center), share * span
    found = flt._nearest_within(xh, p0, rot, False, FULL_AHEAD, c, half)
    assert found is not None
    v, path = found
    lo = np.maximum(c - half, flt.model.u_min)
    hi = np.minimum(c + half, flt.model.u_max)
    assert np.all(v >= lo - 1e-12) and np.all(v <= hi + 1e-12)
    assert _clear(flt, path)
    nearest = math.inf
    for g in np.stack(np.meshgrid(*np.linspace(lo, hi, 9).T), axis=-1).reshape(-1, 3):
        if _clear(flt, flt._predict_h(xh, p0, rot, g, False).positions):
            nearest = min(nearest, _weighted(flt, g, FULL_AHEAD))
    assert nearest < math.inf  # the box holds a clear input, so the check can fail
    assert _weighted(flt, v, FULL_AHEAD) <= nearest + 1e-9


def test_an_eased_answer_keeps_all_but_the_tolerance_and_never_goes_deeper_than_the_brake(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # every smoothed decision of the disturbed scenarios: its path keeps the clearance less
    # smooth_tolerance_m, or (replacing a brake) comes no deeper than the brake's own path,
    # and never to the vehicle's radius; and the tolerance is what removed the jumps
    depths: list[float] = []
    real_depth = SafetyFilter._path_depth
    real_call = SafetyFilter.__call__
    checked = {"smoothed": 0, "brakes": 0}

    def depth(self: SafetyFilter, positions: np.ndarray, rho: float) -> float:
        depths.append(real_depth(self, positions, rho))
        return depths[-1]

    def call(self: SafetyFilter, x: object, u: object, heading_rad: float = 0.0) -> object:
        depths.clear()
        d = real_call(self, x, u, heading_rad)
        if d.smoothed:
            cfg = self.config
            deepest = max(depths[0] if depths else 0.0, cfg.smooth_tolerance_m)
            keep = max(cfg.clearance_m - deepest, cfg.radius_m)
            assert self.world.first_contact(d.safe_path, keep - 1e-6) is None
            checked["smoothed"] += 1
            checked["brakes"] += bool(depths)
        return d

    monkeypatch.setattr(SafetyFilter, "_path_depth", depth)
    monkeypatch.setattr(SafetyFilter, "__call__", call)
    eased = [fly_scenario(n, seed=s).report for n in ("edge", "angled-wall") for s in (1, 2, 3)]
    assert checked["smoothed"] > 50 and checked["brakes"] > 0, checked
    _configured(monkeypatch, smooth_tolerance_m=0.0)
    before = [fly_scenario(n, seed=s).report for n in ("edge", "angled-wall") for s in (1, 2, 3)]

    def jumps(reports: list[dict[str, object]]) -> int:
        return sum(r["smoothness"]["jumps_over_quarter"] for r in reports)  # type: ignore[index]

    # README, Measured: Smoothness (edge and angled-wall, seeds 1-3: 13 to 1 in this code)
    assert jumps(eased) <= 0.4 * jumps(before), (jumps(eased), jumps(before))
    assert all(not r["collided"] for r in eased + before)


def test_a_correction_within_the_hold_band_is_held_while_its_path_is_clear() -> None:
    # at the wall, then the vehicle 2 cm farther back: the nearest clear input asks a little
    # less braking, within smooth_hold of every range; the last correction is still clear
    # and no nearer the operator's input, so it is kept (the same input to the bit). 2 cm
    # nearer and a little faster instead: the last correction's path is not clear any more,
    # and the nearest clear input is sent
    flt = _room_filter()
    heading = math.pi / 2
    first = flt(NEAR, FULL_AHEAD, heading)
    assert first.status is FilterStatus.CONSTRAINED
    back = NEAR + np.array([0.0, -0.02, 0.0, 0.0, 0.0, 0.0])
    nearest = _room_filter(smooth_hold=0.0)
    nearest(NEAR, FULL_AHEAD, heading)
    free_answer = nearest(back, FULL_AHEAD, heading)
    span = flt.model.u_max - flt.model.u_min
    moved = np.abs(free_answer.u_safe - first.u_safe) / span
    assert 0.0 < moved.max() <= flt.config.smooth_hold  # the band's case, and it can fail
    held = flt(back, FULL_AHEAD, heading)
    assert held.smoothed and held.status is FilterStatus.CONSTRAINED
    assert held.u_safe.tolist() == first.u_safe.tolist()
    assert _clear(flt, held.safe_path)
    # backing off 2 mm a call: held for smooth_hold_calls calls in a row at most, then the
    # answer itself is sent (a correction the vehicle needs less of is not held for ever)
    n = flt.config.smooth_hold_calls
    more = [
        flt(back + np.array([0.0, -0.002 * k, 0.0, 0.0, 0.0, 0.0]), FULL_AHEAD, heading)
        for k in range(1, n + 1)
    ]
    assert all(d.u_safe.tolist() == first.u_safe.tolist() and d.smoothed for d in more[:-1])
    assert more[-1].u_safe[0] > first.u_safe[0] and not more[-1].smoothed
    flt.reset()
    flt(NEAR, FULL_AHEAD, heading)
    closer = NEAR + np.array([0.0, 0.02, 0.0, 0.0, 0.05, 0.0])
    d = flt(closer, FULL_AHEAD, heading)
    assert d.u_safe.tolist() != first.u_safe.tolist()
    assert not _clear(flt, flt.predict(closer, first.u_safe, heading).positions)
    assert _clear(flt, d.safe_path)
    with pytest.raises(InvalidInputError, match="smooth_hold"):
        FilterConfig(smooth_hold=-0.01)
    with pytest.raises(InvalidInputError, match="smooth_hold_calls"):
        FilterConfig(smooth_hold_calls=0)
    assert FilterConfig.thesis().smooth_hold == 0.0


def test_the_hold_band_takes_out_the_noise_and_every_held_path_is_clear(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # the disturbed scenarios (campaign noise, the estimate as `fly` feeds it): every
    # correction held has a clear path, and holding them moves the sent input less per tick
    # than answering every tick's noise (README, Measured: Smoothness)
    held = {"n": 0}
    real_held = SafetyFilter._held

    def spy(self: SafetyFilter, *args: object) -> object:
        got = real_held(self, *args)  # type: ignore[arg-type]
        if got is not None:
            assert _clear(self, got[1])
            held["n"] += 1
        return got

    monkeypatch.setattr(SafetyFilter, "_held", spy)
    names = ("edge", "angled-wall")
    with_hold = [fly_scenario(n, seed=s).report for n in names for s in (1, 2, 3)]
    assert held["n"] > 100, held
    _configured(monkeypatch, smooth_hold=0.0)
    without = [fly_scenario(n, seed=s).report for n in names for s in (1, 2, 3)]
    for a, b in zip(with_hold, without, strict=True):
        assert a["smoothness"]["mean_step"] < 0.85 * b["smoothness"]["mean_step"], (a, b)  # type: ignore[index]
        assert not a["collided"] and not b["collided"]


def test_campaign_flights_jump_less_from_inside_the_clearance_and_every_eased_path_leaves(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # the campaign's first 40 AR.Drone flights in the lab (its seeds, its disturbances): most
    # of the jumps over a quarter left came from inside the clearance, where nothing was
    # eased. Every input eased there leaves as an eased input must (checked on its path
    # against the answer it replaced); the jumps fall by 40 % or more; nothing collides.
    seeds = [int(s) for s in np.random.SeedSequence(11).generate_state(40, dtype=np.uint32)]
    checked = [0]
    real = SafetyFilter._eased_inside

    def spy(self: SafetyFilter, *args: object) -> object:
        found = real(self, *args)  # type: ignore[arg-type]
        if found is not None:
            rho, k = self.config.clearance_m, self._exit_k
            answer = np.asarray(args[7])
            floor = min(self.world.distance(p, rho) for p in answer[: k + 1])
            floor = max(floor - self.config.smooth_tolerance_m, self.config.radius_m)
            assert _leaves_as_an_eased_input_must(self, found[1], floor)
            checked[0] += 1
        return found

    def jumps() -> tuple[int, bool]:
        runs = [campaign.fly_flight("lab", "best", s)[0] for s in seeds]
        return sum(r.jumps_over_quarter for r in runs), any(r.collided for r in runs)

    monkeypatch.setattr(SafetyFilter, "_eased_inside", spy)
    eased, eased_hit = jumps()
    assert checked[0] > 10, checked
    _configured(monkeypatch, smooth_inside=False)
    plain, plain_hit = jumps()
    # README, Measured: Smoothness ("From inside the clearance": 14 to 6 on these seeds)
    assert eased <= 0.6 * plain, (eased, plain)
    assert not eased_hit and not plain_hit
