"""The commands a user runs give the same numbers with a cold, a warm and a mixed numba cache.

A cache that handed one model another model's machine code changed what `scenario` and
`campaign` reported depending on what had run before. Here the AR.Drone scenario and the
velocity vehicle's campaign of every filter run in both orders from two empty caches, then again
on a warm one; every figure but the wall-clock ones must agree.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from tests.conftest import REPO

SCENARIO = ["scenario", "wall", "--seed", "1", "--json"]
CAMPAIGN = [
    "campaign", "--vehicle", "velocity", "--filter", "all", "--runs", "3", "--jobs", "1",
    "--seed", "5", "--json", "--quiet",
]  # fmt: skip
CLOCKS = {"realtime_factor", "wall_s", "warmup_s", "warmup_cold"}


def _run(cache: Path, args: list[str]) -> dict[str, object]:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "PYTHONPATH": str(REPO)}
    proc = subprocess.run(
        [sys.executable, "-m", "groundstation", *args],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return _without_clocks(json.loads(proc.stdout.strip().splitlines()[-1]))


def _without_clocks(value: object) -> object:
    if isinstance(value, dict):
        return {k: _without_clocks(v) for k, v in value.items() if k not in CLOCKS}
    if isinstance(value, list):
        return [_without_clocks(v) for v in value]
    return value


def test_scenario_and_campaign_agree_on_cold_mixed_and_warm_caches(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    cold_a = (_run(a, SCENARIO), _run(a, CAMPAIGN))
    cold_b = (_run(b, CAMPAIGN), _run(b, SCENARIO))[::-1]
    warm = (_run(a, SCENARIO), _run(a, CAMPAIGN))
    assert cold_a == cold_b == warm
    report = cold_a[1]
    assert isinstance(report, dict) and set(report["filters"]) >= {"best", "thesis", "none"}
