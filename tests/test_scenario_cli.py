"""`groundstation scenario` as a user runs it, checked through its JSON."""

from __future__ import annotations

import json
from pathlib import Path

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


@pytest.mark.parametrize("name", sorted(set(SCENARIOS) - {"replay"}))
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
    assert "invalid choice: 'moon'" in err and "seconds > 0, got 0" in err and "'magic'" in err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["scenario", "wall", "--tau", "inf"], "--tau: must be a finite number of seconds > 0"),
        (["scenario", "wall", "--tau", "nan"], "--tau: must be a finite number of seconds > 0"),
        (["scenario", "wall", "--tau", "soon"], "--tau: must be a number, got 'soon'"),
        (["sitl", "--sysid", "999"], "--sysid: must be a MAVLink system id in 1-255, got 999"),
        (["sitl", "--sysid", "0"], "--sysid: must be a MAVLink system id in 1-255, got 0"),
        (["sitl", "--speedup", "0"], "--speedup: must be a finite factor > 0, got 0"),
        (["sitl", "--ready-s", "-1"], "--ready-s: must be a finite number of seconds >= 0"),
        (["campaign", "--on-uncleared", "pray"], "--on-uncleared: invalid choice: 'pray'"),
    ],
)
def test_out_of_range_arguments_are_refused_at_the_cli(
    capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    """Refused before anything starts (a sysid of 999 used to kill the link task with a struct
    error that showed only at Ctrl-C)."""
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_record_then_replay_flies_the_same(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    # the replay flies in the recorded flight's world (`wall`'s is the lab without the bump
    # and the post): the filter's one-sided disturbance looks at every obstacle near the
    # vehicle, so another world flies another flight even where it never constrains
    rec = tmp_path / "wall.csv"
    a = _run(capsys, "wall", "--record", str(rec))
    header = rec.read_text().splitlines()[0]
    assert header == "t_s,vz_cmd_m_s,roll_rad,pitch_rad"
    b = _run(capsys, "replay", "--replay", str(rec), "--world", "lab-empty")
    assert b["scenario"] == "replay" and b["duration_s"] == a["duration_s"]
    for key in ("min_clearance_m", "mean_override", "approach_s", "final_position_m"):
        assert b[key] == a[key], key


def test_bad_replays_are_named(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    for text, message in (
        ("t,a,b,c\n0,0,0,0\n1,0,0,0\n", "header must be t_s,vz_cmd_m_s,roll_rad,pitch_rad"),
        ("t_s,vz_cmd_m_s,roll_rad,pitch_rad\n0,0,0,x\n1,0,0,0\n", "line 2: not numbers"),
        ("t_s,vz_cmd_m_s,roll_rad,pitch_rad\n0,0,0,0\n", "at least two rows"),
        ("t_s,vz_cmd_m_s,roll_rad,pitch_rad\n0,0,0,0\n0,0,0,0\n", "increase"),
    ):
        bad.write_text(text)
        assert main(["scenario", "replay", "--replay", str(bad)]) == 2
        err = capsys.readouterr().err
        assert str(bad) in err and message in err, err
    assert main(["scenario", "replay"]) == 2
    assert "needs --replay FILE" in capsys.readouterr().err


def test_a_seed_brings_model_error_and_noise_and_replays_exactly(
    capsys: pytest.CaptureFixture[str],
) -> None:
    a = _run(capsys, "edge", "--seed", "7")
    b = _run(capsys, "edge", "--seed", "7")
    c = _run(capsys, "edge")
    assert a["seed"] == 7 and c["seed"] is None
    clocks = ("realtime_factor", "warmup_s", "warmup_cold")
    assert {k: v for k, v in a.items() if k not in clocks} == {
        k: v for k, v in b.items() if k not in clocks
    }
    assert a["final_position_m"] != c["final_position_m"]
    assert a["collided"] is False


def test_velocity_vehicle_and_the_stop_slide_baseline(capsys: pytest.CaptureFixture[str]) -> None:
    best = _run(capsys, "wall", "--vehicle", "velocity")
    base = _run(capsys, "wall", "--vehicle", "velocity", "--filter", "stop-slide")
    assert best["vehicle"] == base["vehicle"] == "velocity"
    assert best["collided"] is False and base["filter"] == "stop-slide"
    assert base["overshoot_m"] > best["overshoot_m"]  # it lets the vehicle past the margin
    assert main(["scenario", "wall", "--filter", "stop-slide"]) == 2
    assert "use --vehicle velocity" in capsys.readouterr().err


def test_plot_writes_a_figure(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    import matplotlib.image as mpimg  # the test extra installs it

    out = tmp_path / "wall.png"
    _run(capsys, "wall", "--plot", str(out))
    img = mpimg.imread(out)
    assert img.shape[0] > 400 and img.shape[1] > 400
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_tau_study_shows_the_thesis_damping_regimes(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    assert main(["tau-study", "--json", "--plot", str(tmp_path / "tau.png")]) == 0
    result = json.loads(capsys.readouterr().out)
    rows = {(r["options"], r["tau_s"]): r for r in result["runs"]}
    # section 4.7 with the thesis's options: under-, critically and over-damped
    assert [rows["thesis", t]["regime"] for t in (0.75, 1.25, 1.75)] == [
        "under-damped",
        "critically damped",
        "over-damped",
    ]
    assert rows["thesis", 0.75]["overshoot_m"] > 0.01
    # with the project's options no horizon overshoots
    assert all(rows["best", t]["overshoot_m"] < 0.005 for t in (0.75, 1.25, 1.75))
    # the longer the horizon, the slower the approach
    assert rows["thesis", 0.75]["approach_s"] < rows["thesis", 1.25]["approach_s"]
    assert rows["thesis", 1.25]["approach_s"] < rows["thesis", 1.75]["approach_s"]
    assert (tmp_path / "tau.png").read_bytes()[:4] == b"\x89PNG"


def test_tau_study_with_the_velocity_vehicle_and_another_world(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["tau-study", "--json", "--vehicle", "velocity"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["conditions"]["vehicle"] == "velocity"
    best = [r for r in result["runs"] if r["options"] == "best"]
    assert len(best) == 3 and all(r["overshoot_m"] < 0.005 for r in best)
    assert all(r["approach_s"] is not None for r in best)  # it does reach the wall
    # the horizon still orders the approach
    assert best[0]["approach_s"] < best[1]["approach_s"] < best[2]["approach_s"]
    assert main(["tau-study", "--json", "--world", "corridor"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["conditions"]["world"] == "corridor"
    assert "wall_x_m" not in result["conditions"]  # the lab's far wall is not this world's
    # a world whose free space does not hold the start: exit 2, the world named
    assert main(["tau-study", "--world", "clutter"]) == 2
    err = capsys.readouterr().err
    assert "clutter" in err and "within 0.4 m" in err
