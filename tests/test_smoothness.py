"""Smoothness of the sent input (issue 17): how it is measured, and that every scenario and
campaign report carries it."""

from __future__ import annotations

import numpy as np
import pytest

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


def test_scenario_reports_carry_it_and_show_the_chatter_under_noise() -> None:
    calm = fly_scenario("edge").report["smoothness"]
    noisy = fly_scenario("edge", seed=3).report["smoothness"]
    assert set(calm) == {"max_step", "mean_step", "jumps_over_half", "jumps_over_quarter"}  # type: ignore[arg-type]
    assert calm["jumps_over_half"] == 0  # type: ignore[index]
    # the chatter of issue 17 (not fixed yet): the disturbed flight jumps, and moves more
    assert noisy["jumps_over_half"] > 0  # type: ignore[index]
    assert noisy["mean_step"] > 2 * calm["mean_step"]  # type: ignore[index]
