"""`groundstation scenario` as a user runs it, checked through its JSON."""

from __future__ import annotations

import json

import pytest

from groundstation.cli import main
from groundstation.scenarios import SCENARIOS

KEYS = {
    "collided",
    "min_clearance_m",
    "overshoot_m",
    "override_fraction",
    "mean_override",
    "approach_s",
    "duration_s",
    "realtime_factor",
}


def _run(capsys: pytest.CaptureFixture[str], *args: str) -> dict[str, object]:
    assert main(["scenario", *args, "--json"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1
    return dict(json.loads(out[0]))


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_every_scenario_is_flown_without_collision(
    capsys: pytest.CaptureFixture[str], name: str
) -> None:
    r = _run(capsys, name)
    assert KEYS <= set(r)
    assert r["collided"] is False and r["min_clearance_m"] >= 0.0  # type: ignore[operator]
    assert r["overshoot_m"] < 0.005  # type: ignore[operator]
    assert 0.0 < r["override_fraction"] <= 1.0  # type: ignore[operator]
    assert r["approach_s"] is not None


def test_without_the_filter_the_wall_is_hit(capsys: pytest.CaptureFixture[str]) -> None:
    r = _run(capsys, "wall", "--filter", "none")
    assert r["collided"] is True
    assert r["override_fraction"] == 0.0 and r["mean_override"] == 0.0


def test_thesis_options_overshoot_at_the_short_horizon(capsys: pytest.CaptureFixture[str]) -> None:
    thesis = _run(capsys, "tau-wall", "--filter", "thesis", "--tau", "0.75")
    best = _run(capsys, "tau-wall", "--tau", "0.75")
    assert thesis["overshoot_m"] > 0.03  # type: ignore[operator]
    assert best["overshoot_m"] < 0.005  # type: ignore[operator]


def test_bad_arguments_are_named(capsys: pytest.CaptureFixture[str]) -> None:
    for args in (
        ["scenario", "moon"],
        ["scenario", "wall", "--tau", "0"],
        ["scenario", "wall", "--filter", "magic"],
    ):
        with pytest.raises(SystemExit) as exc:
            main(args)
        assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'moon'" in err and "positive" in err and "'magic'" in err
