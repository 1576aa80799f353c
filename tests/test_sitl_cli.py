"""End to end: `groundstation sitl` and `groundstation link mavlink:...` as two processes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from tests.test_ardrone_cli import _line, _start, _stop


def test_link_takes_off_from_the_sitl_and_ctrl_c_lands_it(tmp_path: Path) -> None:
    key = tmp_path / "signing.key"
    key.write_text("ab" * 32)
    sitl = _start("sitl", "--listen", "tcp:127.0.0.1:0", "--key", str(key), "--ready-s", "0.5")
    try:
        ready = _line(sitl.stdout, 120.0)  # type: ignore[arg-type]
        assert ready["sitl"] == "arducopter" and ready["signed"] is True
        assert ready["model"] == "velocity" and ready["world"] == "lab"
        uri = f"mavlink:{ready['listen']}?key={key}"
        link = _start("link", uri, "--takeoff", "--hover-s", "60", "--json")
        try:
            first = _line(link.stdout, 60.0)  # type: ignore[arg-type]
            assert first["event"] == "connected" and first["mode"] == "STABILIZE"
            airborne = _line(link.stdout, 30.0)  # type: ignore[arg-type]
            assert airborne["event"] == "airborne" and airborne["mode"] == "GUIDED"
            assert airborne["armed"] is True and float(airborne["altitude_m"]) > 0.85  # type: ignore[arg-type]
            assert _stop(link, 20.0) == 130
            rest = [json.loads(x) for x in link.stdout.read().splitlines()]  # type: ignore[union-attr]
            assert rest[-1]["event"] == "closed" and rest[-1]["armed"] is False
            assert rest[-1]["mode"] == "LAND"
        finally:
            _stop(link)
        assert _stop(sitl) == 0
        summary = json.loads(sitl.stdout.read().strip().splitlines()[-1])  # type: ignore[union-attr]
        assert summary["armed"] is False and summary["mode"] == "LAND"
        assert summary["rejected"] == {}
        assert summary["commands"]["22:0"] == 1  # one accepted take-off
    finally:
        _stop(sitl)


def test_sitl_with_bad_arguments_says_what_is_wrong(tmp_path: Path) -> None:
    for args, expect in (
        (["--key", str(tmp_path / "absent.key")], "absent.key"),
        (["--listen", "serial:/dev/ttyS0"], "unknown link"),
        (["--world", "nowhere"], "nowhere"),
    ):
        out = subprocess.run(
            [sys.executable, "-m", "groundstation", "sitl", *args],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert out.returncode == 2 and expect in out.stderr, out.stderr
