"""The command policy: what is sent from the filter's decision and the health of every input."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from avoidance import FilterConfig, FilterStatus, SafetyFilter, VelocityModel, lab
from avoidance.decision import Decision
from avoidance.errors import InvalidInputError
from avoidance.policy import AGE_TOLERANCE_S, Action, CommandPolicy, Health, PolicyConfig
from drivers.sim import SimConfig
from groundstation.closedloop import run_closed_loop

U_MIN = np.array([-1.0, -2.0, -2.0])
U_MAX = -U_MIN
HOVER = np.zeros(3)
FRESH = Health.fresh()


def _decision(status: FilterStatus, u_safe: object, u_op: object = (0.5, 0.5, 0.5)) -> Decision:
    path = np.zeros((2, 3))
    return Decision(
        u_operator=np.asarray(u_op, dtype=float),
        u_safe=np.asarray(u_safe, dtype=float),
        changed=True,
        clipped=False,
        status=status,
        constraints=(),
        times=np.array([0.0, 1.0]),
        nominal_path=path,
        safe_path=path,
        iterations=1,
        max_violation_m=0.0,
    )


def _policy(**kw: object) -> CommandPolicy:
    return CommandPolicy(U_MIN, U_MAX, HOVER, PolicyConfig(**kw))  # type: ignore[arg-type]


def test_a_cleared_decision_sends_its_input() -> None:
    for status in (FilterStatus.FREE, FilterStatus.CONSTRAINED):
        cmd = _policy()(_decision(status, [0.1, 0.2, 0.3]), np.zeros(3), FRESH, 0.0)
        assert cmd.action is Action.SEND
        assert np.array_equal(cmd.u, [0.1, 0.2, 0.3])
        assert cmd.reason == status.value


@pytest.mark.parametrize("status", [FilterStatus.INFEASIBLE, FilterStatus.UNRESOLVED])
def test_uncleared_decisions_follow_the_configured_choice(status: FilterStatus) -> None:
    brake = [-1.0, 0.0, 0.0]
    cmd = _policy(on_uncleared="brake")(_decision(status, brake), np.zeros(3), FRESH, 0.0)
    assert cmd.action is Action.SEND and np.array_equal(cmd.u, brake)
    assert cmd.reason == f"{status.value}: brake"
    cmd = _policy(on_uncleared="hover")(_decision(status, brake), np.zeros(3), FRESH, 0.0)
    assert cmd.action is Action.HOVER
    p = _policy(on_uncleared="last", last_for_s=0.2)
    p(_decision(FilterStatus.CONSTRAINED, [0.3, 0.0, 0.0]), np.zeros(3), FRESH, 1.0)
    cmd = p(_decision(status, brake), np.zeros(3), FRESH, 1.1)
    assert cmd.action is Action.SEND and np.array_equal(cmd.u, [0.3, 0.0, 0.0])
    cmd = p(_decision(status, brake), np.zeros(3), FRESH, 1.5)  # too long ago: brake
    assert np.array_equal(cmd.u, brake)
    p.reset()
    cmd = p(_decision(status, brake), np.zeros(3), FRESH, 1.1)
    assert np.array_equal(cmd.u, brake)


def test_nonfinite_and_errors_always_hover() -> None:
    for choice in ("brake", "hover", "last"):
        p = _policy(on_uncleared=choice)
        cmd = p(_decision(FilterStatus.NONFINITE, HOVER), np.ones(3), FRESH, 0.0)
        assert cmd.action is Action.HOVER
        cmd = p(None, np.ones(3), FRESH, 0.0, error="state is not finite")
        assert cmd.action is Action.HOVER and "state is not finite" in cmd.reason


def test_a_nan_answer_never_leaves() -> None:
    cmd = _policy()(_decision(FilterStatus.CONSTRAINED, [np.nan, 0, 0]), np.zeros(3), FRESH, 0.0)
    assert cmd.action is Action.HOVER
    cmd = _policy()(None, np.array([np.nan, 0, 0]), FRESH, 0.0, filter_on=False)
    assert cmd.action is Action.HOVER


def test_stale_inputs_hover_then_land() -> None:
    p = _policy(stale_s=0.5, land_after_s=2.0, input_stale_s=0.3)
    d = _decision(FilterStatus.FREE, [0.1, 0, 0])
    assert p(d, np.zeros(3), Health(0.4, 0.4, 0.0), 0.0).action is Action.SEND
    cmd = p(d, np.zeros(3), Health(0.6, 0.0, 0.0), 0.0)
    assert cmd.action is Action.HOVER and cmd.reason.startswith("stale position")
    cmd = p(d, np.zeros(3), Health(0.0, 0.7, 0.0), 0.0)
    assert cmd.action is Action.HOVER and cmd.reason.startswith("stale velocity")
    assert p(d, np.zeros(3), Health(2.5, 0.0, 0.0), 0.0).action is Action.LAND
    assert p(d, np.zeros(3), Health(None, 0.0, 0.0), 0.0).reason == "no position"
    cmd = p(d, np.zeros(3), Health(0.0, 0.0, 0.35), 0.0)  # the gamepad went quiet
    assert cmd.action is Action.HOVER and cmd.reason.startswith("stale input")


def test_filter_off_sends_the_operator_input_clipped() -> None:
    cmd = _policy()(None, np.array([5.0, -0.5, 0.0]), FRESH, 0.0, filter_on=False)
    assert cmd.action is Action.SEND and np.array_equal(cmd.u, [1.0, -0.5, 0.0])


def test_bad_configs_name_the_key() -> None:
    with pytest.raises(InvalidInputError, match="on_uncleared"):
        PolicyConfig(on_uncleared="pray")
    with pytest.raises(InvalidInputError, match="stale_s"):
        PolicyConfig(stale_s=float("inf"))
    with pytest.raises(InvalidInputError, match="land_after_s"):
        PolicyConfig(stale_s=1.0, land_after_s=0.5)


@given(
    status=st.sampled_from(list(FilterStatus)),
    u_safe=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=3, max_size=3),
    age=st.one_of(st.none(), st.floats(0.0, 10.0)),
    choice=st.sampled_from(["brake", "hover", "last"]),
)
def test_whatever_comes_in_a_send_is_finite_and_bounded(
    status: FilterStatus, u_safe: list[float], age: float | None, choice: str
) -> None:
    p = _policy(on_uncleared=choice)
    cmd = p(_decision(status, u_safe), np.zeros(3), Health(age, age, 0.0), 0.0)
    if cmd.action is Action.SEND:
        assert np.isfinite(cmd.u).all()
        assert (cmd.u >= U_MIN).all() and (cmd.u <= U_MAX).all()
        assert age is not None and age <= 0.5 + AGE_TOLERANCE_S  # (rounding of clocks)
        assert status is not FilterStatus.NONFINITE
        if choice == "hover":
            assert status.cleared


def test_the_closed_loop_flies_the_policy() -> None:
    """The simulator sends what the policy says: with "hover", no infeasible answer reaches the
    plant; with a pose that stops arriving (dropout near 1), it hovers."""
    flt = SafetyFilter(VelocityModel(), lab(), FilterConfig(tau_s=1.0))
    x0 = np.zeros(6)
    x0[:3] = [2.2, 0.0, 1.2]
    x0[3] = 2.0  # 0.4 m from the far wall's clearance, too fast to stop: infeasible ticks
    forward = np.array([2.0, 0.0, 0.0])

    def op(_t: float, _x: np.ndarray) -> np.ndarray:
        return forward

    run = run_closed_loop(flt, x0, op, 1.0, policy=PolicyConfig(on_uncleared="hover"))
    assert "infeasible" in run.status
    for st_, r, u in zip(run.status, run.reasons, run.u_safe, strict=True):
        if st_ == "infeasible":
            assert r == "hover: infeasible: hover" and np.array_equal(u, np.zeros(3))
    run = run_closed_loop(
        flt, x0 * [1, 1, 1, 0, 0, 0], op, 2.0, sim=SimConfig(pose_dropout=0.999, floor_z_m=None)
    )
    late = [r for t, r in zip(run.t, run.reasons, strict=False) if t > 0.6]
    assert late and all(r.startswith("hover: stale position") for r in late)


def test_the_operator_input_has_its_own_land_bound() -> None:
    from avoidance.policy import Action, CommandPolicy, Health, PolicyConfig

    p = CommandPolicy(
        np.full(3, -1.0),
        np.ones(3),
        np.zeros(3),
        PolicyConfig(stale_s=0.3, land_after_s=3.0, input_stale_s=0.2, input_land_after_s=1.0),
    )
    u = np.zeros(3)
    assert p(None, u, Health(0.0, 0.0, 0.5), 0.0, filter_on=False).action is Action.HOVER
    assert p(None, u, Health(0.0, 0.0, 1.1), 0.0, filter_on=False).action is Action.LAND
    # the pose keeps its own: 1.1 s is only hover for it
    assert p(None, u, Health(1.1, 1.1, 0.0), 0.0, filter_on=False).action is Action.HOVER
    with pytest.raises(Exception, match="input_land_after_s must be at least input_stale_s"):
        PolicyConfig(input_stale_s=0.5, input_land_after_s=0.2)
