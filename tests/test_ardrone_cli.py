"""End to end: `groundstation emulate ardrone` and `groundstation link` as a user runs them,
as two processes talking UDP on 127.0.0.1, checked through their JSON output."""

from __future__ import annotations

import json
import select
import signal
import subprocess
import sys
import time
from typing import IO

import pytest


def _line(stream: IO[str], timeout_s: float) -> dict[str, object]:
    ready, _, _ = select.select([stream], [], [], timeout_s)
    if not ready:
        raise AssertionError(f"no output within {timeout_s} s")
    text = stream.readline()
    assert text, "the process ended without output"
    return dict(json.loads(text))


def _start(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "groundstation", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _stop(proc: subprocess.Popen[str], timeout_s: float = 15.0) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()


def test_ctrl_c_while_flying_hovers_then_lands() -> None:
    emu = _start("emulate", "ardrone", "--at-port", "0", "--navdata-port", "0", "--world", "lab")
    try:
        ready = _line(emu.stdout, 120.0)  # type: ignore[arg-type]
        assert ready["emulator"] == "ardrone" and ready["world"] == "lab"
        assert ready["start_m"] == [0.0, 0.0, 0.0]
        uri = (
            f"ardrone://127.0.0.1?at_port={ready['at_port']}&navdata_port="
            f"{ready['navdata_port']}&local_navdata_port=0"
        )
        link = _start("link", uri, "--takeoff", "--hover-s", "60", "--json")
        try:
            events = [_line(link.stdout, 60.0)]  # type: ignore[arg-type]
            assert events[0]["event"] == "connected" and events[0]["flight_state"] == "landed"
            events.append(_line(link.stdout, 20.0))  # type: ignore[arg-type]
            assert events[1]["event"] == "airborne"
            assert float(events[1]["altitude_m"]) > 0.7  # type: ignore[arg-type]
            started = time.monotonic()
            assert _stop(link) == 130
            assert time.monotonic() - started < 15.0
            rest = [json.loads(x) for x in link.stdout.read().splitlines()]  # type: ignore[union-attr]
            assert rest[-1]["event"] == "closed" and rest[-1]["flight_state"] == "landed"
        finally:
            _stop(link)
        assert _stop(emu) == 0
        summary = json.loads(emu.stdout.read().strip().splitlines()[-1])  # type: ignore[union-attr]
        assert summary["state"] == "LANDED"
        assert summary["stale_sequence"] == 0 and summary["at_dropped"] == {}
        assert summary["configs"] == 4 and summary["configs_rejected"] == []
        assert summary["min_flying_clearance_m"] > 0.5
    finally:
        _stop(emu)


def test_unknown_vehicle_scheme_names_the_known_ones() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "groundstation", "link", "parrot://1.2.3.4"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2
    assert "unknown vehicle URI 'parrot://1.2.3.4'" in out.stderr
    assert "ardrone:" in out.stderr and "mavlink:" in out.stderr


@pytest.mark.parametrize("world", ["no-such-world", "missing.toml"])
def test_emulator_with_a_bad_world_says_so(world: str) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "groundstation", "emulate", "ardrone", "--world", world],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2 and world in out.stderr
