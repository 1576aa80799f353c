"""Campaigns on Ray (a real local Ray instance) and sweeps: the same flights as the local
engine, run for run; a worker that dies is retried; a sweep flies every case on the same
seeds."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest

from groundstation.campaign import (
    Case,
    RunResult,
    campaign_work,
    execute,
    fly_one,
    parse_sweep,
    run_campaign,
    run_sweep,
)
from groundstation.cli import main

WORLD = "lab"


@pytest.fixture(scope="module")
def ray_local():  # type: ignore[no-untyped-def]
    ray = pytest.importorskip("ray", reason="Ray is not installed: pip install '.[cluster]'")
    from groundstation import cluster

    with cluster.session("auto", workers=2):
        # this module's helpers travel to the workers by value (tests/ is not a package there)
        ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
        yield ray
    assert not ray.is_initialized()  # the session stopped the instance it started


def test_ray_flies_the_local_engines_flights_run_for_run(ray_local) -> None:  # type: ignore[no-untyped-def]
    work = campaign_work(WORLD, 10, 7, Case(), "ardrone", 2.0, "brake")
    local = execute(work, 1)
    seen: list[tuple[int, int]] = []
    on_ray = execute(work, 2, lambda d, t: seen.append((d, t)), cluster="auto")
    assert on_ray == local  # every RunResult, every float, in the order of the seeds
    assert all(isinstance(r, RunResult) for r in on_ray)
    assert seen and seen[-1] == (10, 10)  # progress reached the end
    report = run_campaign(WORLD, 10, 7, duration_s=2.0, cluster="auto")
    assert report["engine"] == "ray:auto"
    assert report["collided_seeds"] == [r.seed for r in local if r.collided]
    assert report["worst_min_clearance_m"] == min(r.min_clearance_m for r in local)


def _die_once(args: tuple[object, ...]) -> RunResult:
    """fly_one, but the first attempt of a run whose marker file is missing kills its
    worker process (as a machine lost from a cluster would)."""
    marker = Path(str(args[-1]))
    if not marker.exists():
        marker.write_text("died once")
        os._exit(1)
    return fly_one(*args[:-1])  # type: ignore[arg-type]


def test_a_worker_that_dies_is_retried(ray_local, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    from groundstation.cluster import run_on_ray

    work = campaign_work(WORLD, 4, 11, Case(), "ardrone", 1.0, "brake")
    marked = [(*w, str(tmp_path / "dies")) for w in work]
    got = run_on_ray("auto", _die_once, marked, batch=2)
    assert (tmp_path / "dies").read_text() == "died once"  # a worker did die
    assert got == execute(work, 1)


def test_a_bad_cluster_address_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["campaign", "--runs", "2", "--cluster", "localhost:10001", "--quiet"])
    assert code == 2
    assert "--cluster must be auto" in capsys.readouterr().err


def test_a_sweep_flies_every_case_on_the_same_seeds(capsys: pytest.CaptureFixture[str]) -> None:
    args = ["campaign", "--vehicle", "velocity", "--runs", "3", "--seed", "4", "--jobs", "2"]
    args += ["--sweep", "tau=0.75,1.5", "--sweep", "speed=1,3", "--json", "--quiet"]
    assert main(args) == 0
    sweep = json.loads(capsys.readouterr().out)["sweep"]
    assert sweep["axes"] == {"tau": [0.75, 1.5], "speed": [1.0, 3.0]}
    cases = sweep["cases"]
    assert [(c["tau_s"], c["speed_m_s"]) for c in cases] == [
        (0.75, 1.0),
        (0.75, 3.0),
        (1.5, 1.0),
        (1.5, 3.0),
    ]
    # each case is the campaign of those values, on the campaign's seeds
    one = run_campaign(WORLD, 3, 4, jobs=1, vehicle="velocity", tau_s=1.5, speed_m_s=3.0)
    for key in ("collisions", "worst_min_clearance_m", "worst_seed", "mean_override"):
        assert cases[3][key] == one[key]
    # the speed reached the vehicle: full stick is faster, and the filter overrides more
    assert cases[1]["mean_override"] != cases[0]["mean_override"]
    # the table without --json: one row per case
    assert main([*args[:-2], "--quiet"]) == 0
    rows = capsys.readouterr().out.strip().splitlines()
    assert len(rows) == 1 + 4 and rows[0].split()[:2] == ["tau", "s"]


def test_the_gusts_bound_reaches_the_simulator() -> None:
    """gust=0 flies the campaign's seeds without wind: every other draw the same, so only the
    gusts differ (and a stronger bound pushes the vehicle nearer the walls)."""
    r = run_sweep(WORLD, 4, 2, {"gust": [0.0, 0.5]}, jobs=1, duration_s=3.0)
    calm, windy = r["cases"]  # type: ignore[misc]
    assert calm["gust_max_m_s2"] == 0.0 and windy["gust_max_m_s2"] == 0.5
    assert calm["worst_min_clearance_m"] != windy["worst_min_clearance_m"]
    assert calm["collisions_by_policy"].keys() == windy["collisions_by_policy"].keys()


def test_a_command_delay_the_model_knows_and_a_latency_it_does_not_reach_the_simulator() -> None:
    """delay=S: the velocity vehicle follows each command S late and its model knows it;
    latency=S: the same lateness, unknown to the filter. Each flies the same seeds
    differently from the campaign's own (and from each other)."""
    axes = {"delay": [0.0, 0.3], "latency": [0.0, 0.3]}
    r = run_sweep(WORLD, 3, 2, axes, jobs=1, duration_s=3.0, vehicle="velocity")
    cases = r["cases"]  # type: ignore[index]
    assert [(c["delay_s"], c["latency_s"]) for c in cases] == [  # type: ignore[index]
        (0.0, 0.0),
        (0.0, 0.3),
        (0.3, 0.0),
        (0.3, 0.3),
    ]
    worst = [c["worst_min_clearance_m"] for c in cases]  # type: ignore[index]
    assert len(set(worst)) == 4
    with pytest.raises(ValueError, match="the velocity vehicle's"):
        run_sweep(WORLD, 2, 1, {"delay": [0.3]}, jobs=1)  # the AR.Drone
    with pytest.raises(ValueError, match="delay must be in"):
        run_sweep(WORLD, 2, 1, {"delay": [-0.1]}, jobs=1, vehicle="velocity")
    with pytest.raises(ValueError, match="latency must be"):
        run_sweep(WORLD, 2, 1, {"latency": [-0.1]}, jobs=1, vehicle="velocity")


def test_the_ardrones_speed_is_its_tilt_limit() -> None:
    """speed on the AR.Drone sets the tilt limit whose steady speed it is (filter and plant)."""
    r = run_sweep(WORLD, 2, 1, {"speed": [2.0, 6.0]}, jobs=1, duration_s=1.0)
    assert [c["speed_m_s"] for c in r["cases"]] == pytest.approx([2.0, 6.0])  # type: ignore[index]


def test_bad_sweeps_are_named() -> None:
    for spec, message in (
        (["colour=1"], "KEY one of tau, speed, mismatch, gust, delay, latency"),
        (["tau"], "KEY=V1"),
        (["tau=a,b"], "must be numbers"),
        (["tau=1", "tau=2"], "given twice"),
        (["mismatch=nan"], "finite"),
    ):
        with pytest.raises(ValueError, match=message):
            parse_sweep(spec)
    with pytest.raises(ValueError, match=r"the AR\.Drone allows 0\.52 rad"):
        run_sweep(WORLD, 2, 1, {"speed": [20.0]}, jobs=1)
    with pytest.raises(ValueError, match="mismatch must be"):
        run_sweep(WORLD, 2, 1, {"mismatch": [1.5]}, jobs=1)
    with pytest.raises(ValueError, match="gust must be"):
        run_sweep(WORLD, 2, 1, {"gust": [-0.1]}, jobs=1)
