"""The bench says which of its targets it met, from the figures it measured."""

from __future__ import annotations

from typing import Any

from groundstation.bench import TARGETS, check_targets, format_table


def _case(name: str, p99_s: float, max_s: float) -> dict[str, Any]:
    return {
        "name": name,
        "model": "ardrone",
        "triangles": 10,
        "median_s": p99_s / 2,
        "p99_s": p99_s,
        "max_s": max_s,
        "iterations": 2.0,
        "statuses": {"constrained": 3},
    }


def _result() -> dict[str, Any]:
    return {
        "cases": [
            _case("lab-ardrone", 0.4e-3, 0.9e-3),  # within its 1 ms
            _case("lab-ardrone-random-states", 0.8e-3, 2.5e-3),  # p99 within, max not
            _case("indoor-mesh-ardrone", 2.0e-3, 3e-3),  # exactly at its 2 ms: met
        ],
        "compiled_speedup": 2.0,
        "scenarios": {"wall": 150.0, "edge": 80.0},
        "estimator": {"assembler_6_median_s": 2e-5},
        "peers": [],
        "targets": {
            "lab-ardrone_p99_s": 1e-3,
            "lab-ardrone-random-states_p99_s": 1e-3,
            "lab-ardrone-random-states_max_s": 2e-3,
            "indoor-mesh-ardrone_p99_s": 2e-3,
            "apex-30-arducopter_p99_s": 1e-3,  # its case is missing
            "scenario_realtime_factor": 100.0,
        },
    }


def test_each_target_is_judged_on_its_own_figure() -> None:
    got = {r["target"]: r for r in check_targets(_result())}
    assert list(got) == list(_result()["targets"])
    assert got["lab-ardrone_p99_s"]["measured"] == 0.4e-3 and got["lab-ardrone_p99_s"]["met"]
    assert got["lab-ardrone-random-states_p99_s"]["met"] is True
    max_s = got["lab-ardrone-random-states_max_s"]
    assert max_s["measured"] == 2.5e-3 and max_s["met"] is False  # the slowest call, not p99
    assert got["indoor-mesh-ardrone_p99_s"]["met"] is True
    missing = got["apex-30-arducopter_p99_s"]
    assert missing["measured"] is None and missing["met"] is False
    rtf = got["scenario_realtime_factor"]
    # the slowest scenario decides, and names itself
    assert rtf["measured"] == 80.0 and rtf["met"] is False and "edge" in str(rtf["what"])


def test_the_table_names_every_missed_target() -> None:
    result = _result()
    result["target_results"] = check_targets(result)
    table = format_table(result)
    assert "targets met: 3 of 6" in table
    missed = [line for line in table.splitlines() if line.startswith("  missed ")]
    assert len(missed) == 3
    assert any("lab-ardrone-random-states_max_s: 2.500 ms, target 2 ms" in m for m in missed)
    assert any("apex-30-arducopter_p99_s: not measured" in m for m in missed)
    assert any("scenario_realtime_factor: 80.000x, target 100x" in m for m in missed)


def test_the_bench_checks_every_target_it_sets() -> None:
    """Every target names a figure the bench measures (a case's, or the scenarios')."""
    assert "scenario_realtime_factor" in TARGETS
    for name in TARGETS:
        assert name == "scenario_realtime_factor" or name.endswith(("_p99_s", "_max_s")), name
