"""`groundstation trial` on the project's simulated vehicle (the same command flies real
ArduCopter SITL: tests/test_arducopter.py): the filtered stick stops at the clearance, the
unfiltered one goes through (so the first can fail), and bad arguments are named."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from groundstation.arducopter import with_profile
from groundstation.cli import main

# the vehicle 3 m short of square-20's east wall, facing it (the sim's heading is east), up
# to 3 m and down again at 1 m/s (the defaults' 0.5 and 0.4 took 13 s of each trial)
SIM = "sim://square-20?model=velocity&speed=3&takeoff_m=3&x=7&y=0&takeoff_speed=1&landing_speed=1"


@pytest.mark.parametrize("filtered", [True, False])
def test_trial_on_the_simulated_vehicle(filtered: bool, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["trial", "--vehicle", SIM, "--world", "square-20", "--clearance", "1.0"]
    args += ["--duration", "4", "--json"] + ([] if filtered else ["--unfiltered"])
    code = main(args)
    r = json.loads(capsys.readouterr().out)
    assert r["vehicle"] == SIM and r["ticks"] >= 60
    if filtered:
        assert code == 0 and not r["breached"]
        assert r["max_into_clearance_m"] <= 0.02  # held at x = 9 (the wall less 1 m)
        assert r["final_position_m"][0] > 8.5  # and not far short of it
        assert r["hover_tick_fraction"] == 0.0
    else:
        assert code == 1 and r["breached"] and r["max_into_clearance_m"] > 0.7


def test_the_profiles_time_constant_reaches_the_uri_flown(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """--time-constant sets the profile's `time_constant` in the URI flown (the filter's model
    and the driver read it there), unless the URI names one itself."""
    assert with_profile("mavlink:tcp:127.0.0.1:5760", 7.0, 0.8) == (
        "mavlink:tcp:127.0.0.1:5760?speed=7&time_constant=0.8"
    )
    assert with_profile("sim://lab?time_constant=0.5&speed=2", 7.0, 0.8) == (
        "sim://lab?time_constant=0.5&speed=2"
    )
    assert with_profile("sim://lab?max_speed=1", None, None) == "sim://lab?max_speed=1"
    args = ["trial", "--vehicle", SIM, "--world", "square-20", "--clearance", "1.0"]
    code = main([*args, "--duration", "2", "--time-constant", "0.8", "--json"])
    r = json.loads(capsys.readouterr().out)
    assert code == 0 and r["vehicle"] == SIM + "&time_constant=0.8" and not r["breached"]
    with pytest.raises(SystemExit) as exited:
        main([*args, "--time-constant", "0"])
    assert exited.value.code == 2
    assert "--time-constant: must be a finite number of seconds > 0" in capsys.readouterr().err


def test_trial_names_what_is_missing(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("ARDUCOPTER", raising=False)
    monkeypatch.setenv("PATH", "")
    assert main(["trial", "--arducopter"]) == 2
    assert "--arducopter [BINARY], or set ARDUCOPTER" in capsys.readouterr().err
    assert main(["trial", "--vehicle", "sim://moon?model=velocity"]) == 2
    assert "moon" in capsys.readouterr().err
    assert main(["trial", "--vehicle", "sim://lab?model=velocity&speed=-1"]) == 2
    assert "speed must be a number > 0" in capsys.readouterr().err


@pytest.mark.parametrize("told", [True, False])
def test_a_vehicle_late_by_its_delay_keeps_the_margin_when_the_profile_says_so(
    told: bool, capsys: pytest.CaptureFixture[str]
) -> None:
    """Full stick at 7 m/s at the east wall 17 m ahead on a simulated vehicle that follows
    each setpoint 0.5 s late: `--delay 0.5` puts the delay in the profile (the vehicle has it,
    and the filter's model knows it); `latency_s=0.5` gives the vehicle the same lateness
    unknown to the filter, which then goes into the clearance (so the check can fail)."""
    sim = "sim://square-20?model=velocity&speed=7&takeoff_m=3&x=-8&y=0&speedup=4"
    args = ["trial", "--world", "square-20", "--clearance", "1.0", "--duration", "7", "--json"]
    if told:
        args += ["--vehicle", sim, "--delay", "0.5"]
    else:
        args += ["--vehicle", sim + "&latency_s=0.5"]
    code = main(args)
    r = json.loads(capsys.readouterr().out)
    assert code == 0 and not r["breached"] and r["top_speed_m_s"] > 4.0
    if told:
        assert r["vehicle"] == sim + "&delay=0.5"
        assert r["max_into_clearance_m"] <= 0.01
        # at the clearance (x = 9), not short of it: the flight is real-time (4x), and where
        # it ends varies with the machine's load (on 5694e23, 12 flights: 8.73-9.00 m, three
        # at or under 8.8; one CI run under load ended at 8.77)
        assert r["final_position_m"][0] > 8.6
    else:
        assert r["max_into_clearance_m"] > 0.02


def test_on_a_cold_kernel_cache_the_trial_warms_up_before_it_takes_off(tmp_path: Path) -> None:
    """The kernels compiled on the event loop after take-off (27 s on a cold cache, seen on
    ArduCopter SITL): the link was not read meanwhile, the first tick found the position 27 s
    stale and the failsafe landed the vehicle; the trial reported one tick and no breach. The
    built-in SITL in its own process, `groundstation trial` against it on an empty cache."""
    from tests.test_ardrone_cli import _line, _stop

    sitl = subprocess.Popen(
        [sys.executable, "-m", "groundstation", "sitl", "--listen", "tcp:127.0.0.1:0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        ready = _line(sitl.stdout, 120.0)  # type: ignore[arg-type]
        uri = f"mavlink:{ready['listen']}"
        env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cold"))
        args = ["trial", "--vehicle", uri, "--world", "lab", "--altitude", "1.2"]
        args += ["--clearance", "0.6", "--duration", "4", "--json"]
        out = subprocess.run(
            [sys.executable, "-m", "groundstation", *args],
            capture_output=True,
            text=True,
            env=env,
            timeout=400,
        )
        assert out.returncode == 0, out.stderr[-2000:]
        r = json.loads(out.stdout.strip().splitlines()[-1])
        assert r["warmup_s"] > 1.0, r  # (the cache was cold: the kernels were compiled)
        assert r["ticks"] >= 60, r  # 4 s at 20 Hz, flown
        assert not any(s.startswith("land") for s in r["status"]), r["status"]
        assert not r["breached"] and r["max_into_clearance_m"] <= 0.02, r  # and held the wall
    finally:
        _stop(sitl)


def test_a_trial_the_failsafe_cut_short_fails_and_says_why() -> None:
    """A frozen link mid-flight (the built-in SITL stopped with SIGSTOP for 4.5 s, as a radio
    dropout or a blocked ground station leaves it): the position goes stale, the policy
    hovers, then lands after 3 s. Such a flight flew a few seconds of a 30 s trial and reported
    no breach with exit status 0, as if the trial had passed (seen on ArduCopter SITL): it
    must fail and name the failsafe."""
    import signal

    from tests.test_ardrone_cli import _line, _stop

    sitl = subprocess.Popen(
        [sys.executable, "-m", "groundstation", "sitl", "--listen", "tcp:127.0.0.1:0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    trial = None
    try:
        ready = _line(sitl.stdout, 120.0)  # type: ignore[arg-type]
        args = ["trial", "--vehicle", f"mavlink:{ready['listen']}", "--world", "lab"]
        args += ["--altitude", "1.2", "--clearance", "0.6", "--duration", "30", "--json"]
        trial = subprocess.Popen(
            [sys.executable, "-m", "groundstation", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert trial.stderr is not None
        seen = []
        while not any("airborne" in line for line in seen):  # the progress lines on stderr
            line = trial.stderr.readline()
            assert line, f"the trial ended before it took off: {seen}"
            seen.append(line)
        os.kill(sitl.pid, signal.SIGSTOP)
        try:
            import time

            time.sleep(4.5)  # past the policy's 3 s bound for landing on a stale position
        finally:
            os.kill(sitl.pid, signal.SIGCONT)
        out, err = trial.communicate(timeout=120)
        assert trial.returncode == 1, (trial.returncode, err[-2000:])
        r = json.loads(out.strip().splitlines()[-1])
        assert not r["breached"], r  # it failed for being cut short, not for a breach
        assert r["ended_early"] is not None and "stale position" in r["ended_early"], r
        assert r["flown_s"] < 20.0 and r["duration_s"] == 30.0, r
        assert "failsafe ended the flight" in err, err[-2000:]
        # the policy's reasons counted by kind, not one entry per age of the position
        assert r["status"]["hover: stale position"] >= 40, r["status"]
    finally:
        if trial is not None and trial.poll() is None:
            trial.kill()
        _stop(sitl)


def test_a_trial_on_a_vehicle_whose_position_is_seconds_old_lands_and_fails(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """The sim vehicle's pose arrives 5 s old: the first ticks hover, then the failsafe lands
    it. The report says so (ENDED EARLY, the reason) and the command fails (exit status 1)."""
    uri = "sim://square-20?model=velocity&pose_delay_s=5&speed=3"
    assert main(["trial", "--vehicle", uri, "--world", "square-20", "--duration", "5"]) == 1
    out = capsys.readouterr()
    assert "ENDED EARLY" in out.out and "stale position" in out.out, out.out
    assert "breached: no" in out.out, out.out  # it fails for being cut short, not a breach
    assert "airborne" in out.err and "failsafe ended the flight" in out.err, out.err


def test_a_trial_of_arducopters_own_avoidance_names_what_it_needs(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """--ac-avoid flies ArduPilot's AC_Avoid (tests/test_arducopter.py flies it): it needs a
    MAVLink vehicle, a world that is a fence, and the vehicle's origin to map it; each missing
    one is named before anything connects (nothing listens on port 9)."""
    mav_uri = "mavlink:tcp:127.0.0.1:9"
    cases = [
        (["--vehicle", SIM, "--world", "square-20"], "needs a MAVLink vehicle, not sim://"),
        (
            ["--vehicle", mav_uri, "--world", "lab", "--origin=-35.36,149.16"],
            "world 'lab' is not one (the fences: apex-30, square-20)",
        ),
        (["--vehicle", mav_uri, "--world", "apex-30"], "needs the vehicle's EKF origin"),
    ]
    for extra, why in cases:
        assert main(["trial", *extra, "--ac-avoid"]) == 2
        assert why in capsys.readouterr().err
    for bad, why in [
        (["--ac-avoid", "--unfiltered"], "not allowed with argument"),
        (["--ac-avoid", "--origin", "95,10"], "is not a latitude and longitude"),
        (["--ac-avoid", "--origin", "north"], "expected LAT,LON in degrees"),
    ]:
        with pytest.raises(SystemExit) as exited:
            main(["trial", "--vehicle", mav_uri, *bad])
        assert exited.value.code == 2 and why in capsys.readouterr().err


@pytest.mark.asyncio
@pytest.mark.parametrize(
    ("delay", "expected"), [(None, "&delay=0.3"), (0.0, "&delay=0"), (0.5, "&delay=0.5")]
)
async def test_arducopter_sitl_is_flown_with_its_command_delay_unless_one_is_named(
    monkeypatch: pytest.MonkeyPatch, delay: float | None, expected: str
) -> None:
    """On ArduCopter SITL the filter's model is told ArduCopter's command delay
    (ARDUCOPTER_DELAY_S) unless --delay names one; a vehicle URI keeps the profile's own (0).
    (The launcher is replaced by one that yields SITL's URI: the flights themselves are
    tests/test_arducopter.py's, where a binary is.)"""
    import contextlib
    from pathlib import Path

    from groundstation import arducopter as ac

    @contextlib.asynccontextmanager
    async def sitl(binary, defaults=None):  # type: ignore[no-untyped-def]
        yield "mavlink:tcp:127.0.0.1:5760"

    monkeypatch.setattr(ac, "arducopter", sitl)

    async def job(uri: str) -> str:
        return uri

    where, flown = await ac.on_vehicle(job, binary=Path("arducopter"), speed_m_s=7.0, delay_s=delay)
    assert flown == "mavlink:tcp:127.0.0.1:5760?speed=7" + expected
    assert where == f"arducopter SITL, {flown}"
    uri, _ = await ac.on_vehicle(job, uri="mavlink:tcp:127.0.0.1:5760", speed_m_s=7.0)
    assert uri == "mavlink:tcp:127.0.0.1:5760?speed=7"
