"""The command line as a user runs it: `groundstation bench`, checked through its JSON."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests.conftest import REPO


def _run(*args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run(
        [sys.executable, "-m", "groundstation", *args],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.fixture(scope="module")
def bench_json() -> dict[str, object]:
    proc = _run("bench", "--quick", "--json")
    assert proc.returncode == 0, proc.stderr
    lines = [line for line in proc.stdout.splitlines() if line.strip()]
    assert len(lines) == 1  # one JSON object, nothing else on stdout
    return dict(json.loads(lines[0]))


def test_bench_reports_every_case(bench_json: dict[str, object]) -> None:
    cases = {c["name"]: c for c in bench_json["cases"]}  # type: ignore[attr-defined]
    assert set(cases) >= {"lab-ardrone", "lab-ardrone-linear", "indoor-mesh-ardrone"}
    for c in cases.values():
        assert set(c) >= {"name", "model", "triangles", "median_s", "p99_s", "iterations"}
        assert 0 < c["median_s"] <= c["p99_s"] < 1.0
        assert c["iterations"] >= 1.0  # every sampled state triggered a constraint
    assert cases["indoor-mesh-ardrone"]["triangles"] >= 100_000
    assert cases["lab-ardrone"]["model"] == "ardrone"
    assert cases["lab-ardrone-linear"]["model"] == "ardrone-linear"
    # every target judged on what this run measured (the bench reports; it never fails)
    checked = {r["target"]: r for r in bench_json["target_results"]}  # type: ignore[attr-defined]
    assert set(checked) == set(bench_json["targets"])  # type: ignore[arg-type]
    for name, r in checked.items():
        if name == "scenario_realtime_factor":
            want = min(bench_json["scenarios"].values())  # type: ignore[attr-defined]
            assert r["measured"] == want and r["met"] == (want >= r["value"])
        else:
            case, figure = name.rsplit("_", 2)[0], name.rsplit("_", 2)[1] + "_s"
            assert r["measured"] == cases[case][figure], (name, r)
            assert r["met"] == (cases[case][figure] <= r["value"])


def test_bench_times_a_real_arducopter_flights_states(bench_json: dict[str, object]) -> None:
    """The states real ArduCopter SITL reported flying full stick at 7 m/s into apex-30's apex
    (packaged with the bench: an installed copy has them), replayed through the filter."""
    from groundstation.bench import (
        ARDUCOPTER_TICKS_FIRST_INTERVAL,
        ARDUCOPTER_TICKS_WIDE,
        arducopter_ticks,
    )

    ticks = arducopter_ticks()
    assert len(ticks) == 1250
    assert all(u.tolist() == [7.0, 0.0, 0.0] and x.shape == (6,) for x, u, _ in ticks)
    case = {c["name"]: c for c in bench_json["cases"]}["apex-30-arducopter"]  # type: ignore[attr-defined]
    assert case["model"] == "velocity" and case["triangles"] == 6
    # it flew up to the apex: most of its ticks the filter changed the stick
    assert case["calls"] == 1250  # every tick, --quick too
    assert case["statuses"].get("constrained", 0) > 0.8 * case["calls"], case["statuses"]
    assert "apex-30-arducopter_p99_s" in bench_json["targets"]  # type: ignore[operator]
    # the same command flown with the scaled start's first interval, nearer the apex
    near_ticks = arducopter_ticks(ARDUCOPTER_TICKS_FIRST_INTERVAL)
    assert len(near_ticks) == 1250
    assert all(u.tolist() == [7.0, 0.0, 0.0] for _, u, _ in near_ticks)
    near = {c["name"]: c for c in bench_json["cases"]}["apex-30-arducopter-first-interval"]  # type: ignore[attr-defined]
    assert near["calls"] == 1250 and near["statuses"].get("constrained", 0) > 0.8 * 1250, near
    assert "apex-30-arducopter-first-interval_p99_s" in bench_json["targets"]  # type: ignore[operator]
    # and the flight with a 2 m clearance over tau 1.25 s, where 2 m queries in the fence's
    # 0.25 m grid made the decision's p99 1.8 ms
    wide_ticks = arducopter_ticks(ARDUCOPTER_TICKS_WIDE)
    assert len(wide_ticks) == 600 and all(u.tolist() == [7.0, 0.0, 0.0] for _, u, _ in wide_ticks)
    wide = {c["name"]: c for c in bench_json["cases"]}["apex-30-arducopter-clearance-2"]  # type: ignore[attr-defined]
    assert wide["calls"] == 600 and wide["statuses"].get("constrained", 0) > 0.8 * 600, wide
    assert "apex-30-arducopter-clearance-2_p99_s" in bench_json["targets"]  # type: ignore[operator]


def test_bench_times_the_python_loop_and_the_scenarios(bench_json: dict[str, object]) -> None:
    cases = {c["name"]: c for c in bench_json["cases"]}  # type: ignore[attr-defined]
    py, fast = cases["lab-ardrone-python-loop"], cases["lab-ardrone"]
    # the same samples through both loops: the same steps
    assert py["iterations"] == fast["iterations"] and py["statuses"] == fast["statuses"]
    speeds = bench_json["scenarios"]
    assert set(speeds) == {"wall", "edge", "speed-bump", "angled-wall", "protrusion", "tau-wall"}
    assert all(v > 0 for v in speeds.values())  # type: ignore[attr-defined]


def test_bench_rehearses_as_fly_does(bench_json: dict[str, object]) -> None:
    """The spaced calls once more with fly's rehearsal before each (a twin filter): the same
    300 calls, so the same steps and statuses (the twin changes nothing the filter answers)."""
    cases = {c["name"]: c for c in bench_json["cases"]}  # type: ignore[attr-defined]
    spaced, rehearsed = cases["lab-ardrone-spaced-20ms"], cases["lab-ardrone-spaced-20ms-rehearsed"]
    assert rehearsed["statuses"] == spaced["statuses"]
    assert rehearsed["iterations"] == spaced["iterations"]


def test_bench_times_the_state_estimation(bench_json: dict[str, object]) -> None:
    est = bench_json["estimator"]
    assert set(est) == {  # type: ignore[arg-type]
        "assembler_6_median_s",
        "assembler_12_median_s",
        "filterpy_9_state_median_s",
    }
    assert all(0 < v < 0.01 for v in est.values())  # type: ignore[attr-defined]


def test_bench_times_every_call_it_reports(bench_json: dict[str, object]) -> None:
    """Every call counted once, the worst one included: the statuses add up to the calls, and
    the random states reach the cases a flight rarely does (no bounded input clears the path),
    whose time is the worst case the README bounds."""
    for c in bench_json["cases"]:  # type: ignore[attr-defined]
        # --quick: 300 calls, but a recorded flight's every tick
        assert sum(c["statuses"].values()) == c["calls"]
        flown = {
            "apex-30-arducopter": 1250,
            "apex-30-arducopter-first-interval": 1250,
            "apex-30-arducopter-clearance-2": 600,
        }
        assert c["calls"] == flown.get(c["name"], 300), c["name"]
        assert 0 < c["median_s"] <= c["p99_s"] <= c["max_s"]
    rand = {c["name"]: c for c in bench_json["cases"]}["lab-ardrone-random-states"]  # type: ignore[attr-defined]
    assert rand["statuses"].get("infeasible", 0) > 0


def test_bench_compares_with_generic_solvers(bench_json: dict[str, object]) -> None:
    peers = {p["solver"]: p for p in bench_json["peers"]}  # type: ignore[attr-defined]
    assert {"quadprog", "daqp"} <= set(peers)
    for p in peers.values():
        assert p["median_s"] > 0 and p["ours_median_s"] > 0
        assert p["problems"] > 10
        assert p["max_abs_diff"] is not None and p["max_abs_diff"] < 1e-5  # same answers


def test_unknown_command_is_an_error() -> None:
    proc = _run("fly-to-the-moon", timeout=60)
    assert proc.returncode == 2
    assert "invalid choice" in proc.stderr
