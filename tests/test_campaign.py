"""`groundstation campaign`: randomized adversarial flights under model error and noise."""

from __future__ import annotations

import json

import pytest

from groundstation.campaign import fly_one
from groundstation.cli import main


def _campaign(capsys: pytest.CaptureFixture[str], *args: str) -> dict[str, object]:
    assert main(["campaign", *args, "--json", "--quiet"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1
    return dict(json.loads(out[0]))


def test_without_the_filter_the_adversary_crashes(capsys: pytest.CaptureFixture[str]) -> None:
    r = _campaign(capsys, "--runs", "30", "--seed", "5", "--filter", "none", "--jobs", "2")
    assert r["collisions"] >= 25  # type: ignore[operator]
    assert len(r["collided_seeds"]) == r["collisions"]  # type: ignore[arg-type]


def test_with_the_filter_no_run_collides(capsys: pytest.CaptureFixture[str]) -> None:
    r = _campaign(capsys, "--runs", "120", "--seed", "5", "--jobs", "2")
    assert r["runs"] == 120
    assert r["collisions"] == 0, r["collided_seeds"]
    assert r["worst_min_clearance_m"] >= 0.0  # type: ignore[operator]
    assert 0.0 < r["mean_override"]  # type: ignore[operator]
    smooth = r["smoothness"]
    assert 0.0 < smooth["mean_step"] <= smooth["max_step_p99"] <= 1.0  # type: ignore[index]
    assert smooth["max_step_p50"] <= smooth["max_step_p99"]  # type: ignore[index]
    assert smooth["jumps_over_quarter"] >= smooth["jumps_over_half"] >= 0  # type: ignore[index]
    # the nearest call replays exactly
    worst = fly_one("lab", "best", r["worst_seed"])  # type: ignore[arg-type]
    assert worst.min_clearance_m == r["worst_min_clearance_m"]


def test_the_horizon_is_each_filters_unless_given(capsys: pytest.CaptureFixture[str]) -> None:
    common = ("--runs", "2", "--seed", "3", "--jobs", "1", "--vehicle", "velocity")
    assert _campaign(capsys, *common)["tau_s"] == 1.0
    assert _campaign(capsys, *common, "--filter", "thesis")["tau_s"] == 1.25
    given = _campaign(capsys, *common, "--tau", "0.75")
    assert given["tau_s"] == 0.75
    # the horizon reaches the filter: a shorter one lets the vehicle come nearer
    a = fly_one("lab", "best", 77, duration_s=4.0, vehicle="velocity", tau_s=0.75)
    b = fly_one("lab", "best", 77, duration_s=4.0, vehicle="velocity", tau_s=1.5)
    assert a != b
    with pytest.raises(SystemExit) as exc:
        main(["campaign", "--runs", "2", "--tau", "0", "--quiet"])
    assert exc.value.code == 2
    assert "--tau: must be a finite number of seconds > 0" in capsys.readouterr().err


def test_a_run_is_replayed_exactly_from_its_seed() -> None:
    a = fly_one("lab", "best", 1234, duration_s=3.0)
    b = fly_one("lab", "best", 1234, duration_s=3.0)
    assert a == b
    c = fly_one("lab", "best", 1235, duration_s=3.0)
    assert c != a


def test_bad_world_is_named(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["campaign", "--world", "nowhere.toml", "--runs", "2"]) == 2
    assert "nowhere.toml: no such file" in capsys.readouterr().err


def test_velocity_vehicle_all_filters_on_the_same_seeds(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert (
        main(
            [
                "campaign",
                "--runs",
                "40",
                "--seed",
                "1",
                "--vehicle",
                "velocity",
                "--filter",
                "all",
                "--jobs",
                "2",
                "--json",
                "--quiet",
            ]
        )
        == 0
    )
    table = json.loads(capsys.readouterr().out)["filters"]
    assert set(table) == {"best", "thesis", "stop-slide", "none"}
    assert all(r["vehicle"] == "velocity" and r["runs"] == 40 for r in table.values())
    assert table["best"]["collisions"] == 0, table["best"]["collided_seeds"]
    assert table["none"]["collisions"] >= 30
    # ArduPilot's velocity limiting does not predict: it crashes where ours does not
    assert table["stop-slide"]["collisions"] > table["best"]["collisions"]
    # and ours changes the operator's input about as much, on the same seeds (measured: 0.757
    # against 0.743; less before its horizon grew with the speed, FilterConfig.stop_margin_s,
    # which took the velocity vehicle's collisions at short horizons and high speeds to none)
    assert table["best"]["mean_override"] < 1.05 * table["stop-slide"]["mean_override"]


def test_stop_slide_needs_the_velocity_vehicle(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["campaign", "--runs", "2", "--filter", "stop-slide"]) == 2
    assert "use --vehicle velocity" in capsys.readouterr().err


def test_the_campaign_flies_arducopters_shaping_on_plant_and_model(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """--shaping arducopter: the velocity vehicle, plant and filter's model, shares out its
    acceleration limit as ArduCopter does (VelocityParams.shaping): the same seeds fly other
    flights, and none collides (200 runs at 2 and 7 m/s in the lab and wedge-30: none)."""
    from groundstation.campaign import make_vehicle

    model, plant = make_vehicle("velocity", shaping="arducopter")
    assert model.params.shaping == plant.params.shaping == "arducopter"  # type: ignore[attr-defined]
    base = ["--vehicle", "velocity", "--runs", "16", "--seed", "7", "--jobs", "2"]
    base += ["--sweep", "speed=7"]
    clip = _campaign(capsys, *base)["sweep"]["cases"][0]  # type: ignore[index]
    shaped = _campaign(capsys, *base, "--shaping", "arducopter")["sweep"]["cases"][0]  # type: ignore[index]
    assert clip["shaping"] == "clip" and shaped["shaping"] == "arducopter"
    assert shaped["collisions"] == 0
    assert shaped["worst_min_clearance_m"] != clip["worst_min_clearance_m"]
    assert shaped["mean_override"] != clip["mean_override"]


def test_the_shaping_is_the_velocity_vehicles(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["campaign", "--runs", "2", "--shaping", "arducopter"]) == 2
    assert "a shaping is the velocity vehicle's" in capsys.readouterr().err


@pytest.mark.parametrize("seed", [4082364412, 2643319842, 499980318])
def test_corner_runs_that_once_collided(seed: int) -> None:
    # found by a 10,000-run lab campaign (seed 2026): in a three-wall corner with latency the
    # wall that could not be cleared in time hid the others, and the least-violating input
    # flew into them
    r = fly_one("lab", "best", seed)
    assert not r.collided, r
    assert r.min_clearance_m > 0.05


def test_flown_by_fly_s_own_loop_the_report_is_the_same(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """`campaign --loop fly` (each run through groundstation fly's loop over sim://, in
    simulated time) reports what the closed loop reports, figure for figure, and says so; the
    newest pose sample is not what fly flies, so --raw-pose with it is refused."""
    args = ("--runs", "4", "--seed", "8", "--vehicle", "velocity", "--jobs", "2")
    closed = _campaign(capsys, *args)
    fly = _campaign(capsys, *args, "--loop", "fly")
    assert closed["loop"] == "closed" and fly["loop"] == "fly"
    assert closed["estimate"] is True and fly["estimate"] is True  # (the default)
    keep = set(closed) - {"loop", "wall_s"}
    assert {k: fly[k] for k in keep} == {k: closed[k] for k in keep}
    assert main(["campaign", *args, "--loop", "fly", "--raw-pose", "--quiet"]) == 2
    assert "--raw-pose" in capsys.readouterr().err
