"""The commands a user runs give the same numbers with a cold, a warm and a mixed numba cache.

A cache that handed one model another model's machine code changed what `scenario` and
`campaign` reported depending on what had run before. Here the AR.Drone scenario and the
velocity vehicle's campaign of every filter run in both orders from two empty caches, then again
on a warm one; every figure but the wall-clock ones must agree.
"""

from __future__ import annotations

from pathlib import Path

from tests.conftest import json_from_process, side_by_side

SCENARIO = ["scenario", "wall", "--seed", "1", "--json"]
CAMPAIGN = [
    "campaign", "--vehicle", "velocity", "--filter", "all", "--runs", "3", "--jobs", "1",
    "--seed", "5", "--json", "--quiet",
]  # fmt: skip
CLOCKS = {"realtime_factor", "wall_s", "warmup_s", "warmup_cold"}


def _run(cache: Path, args: list[str]) -> object:
    return _without_clocks(json_from_process(["-m", "groundstation", *args], cache))


def _without_clocks(value: object) -> object:
    if isinstance(value, dict):
        return {k: _without_clocks(v) for k, v in value.items() if k not in CLOCKS}
    if isinstance(value, list):
        return [_without_clocks(v) for v in value]
    return value


def test_scenario_and_campaign_agree_on_cold_mixed_and_warm_caches(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    # (the two empty caches are filled at the same time, each by its own processes in turn)
    cold_a, cold_b = side_by_side(
        lambda: (_run(a, SCENARIO), _run(a, CAMPAIGN)),
        lambda: (_run(b, CAMPAIGN), _run(b, SCENARIO))[::-1],
    )
    warm = (_run(a, SCENARIO), _run(a, CAMPAIGN))
    assert cold_a == cold_b == warm
    report = cold_a[1]
    assert isinstance(report, dict) and set(report["filters"]) >= {"best", "thesis", "none"}
