"""Shared fixtures and settings for the test suite."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci",
    max_examples=200,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=True,
)
settings.register_profile("dev", max_examples=60, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


def json_from_process(
    argv: list[str],
    cache: Path,
    *,
    path: list[Path] | None = None,
    env: dict[str, str] | None = None,
) -> Any:
    """Run `python ARGV...` in a fresh interpreter with numba's cache in `cache` (and the
    repository, then `path`, on PYTHONPATH); the JSON on the last line of its stdout."""
    full = {**os.environ, **(env or {}), "NUMBA_CACHE_DIR": str(cache)}
    full["PYTHONPATH"] = os.pathsep.join(str(p) for p in [REPO, *(path or [])])
    proc = subprocess.run(
        [sys.executable, *argv], cwd=REPO, env=full, capture_output=True, text=True, timeout=900
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def side_by_side(*chains: Callable[[], Any]) -> list[Any]:
    """Run independent chains of processes (each a function that runs its processes in turn,
    on a numba cache of its own) two at a time, and return their results in order. A chain that
    compiles on a cold cache is a CPU-bound process of its own: run one after the other, the
    suite's cold-cache tests left the machine's second core idle for minutes."""
    with ThreadPoolExecutor(max_workers=2) as pool:
        futures = [pool.submit(chain) for chain in chains]
        return [f.result() for f in futures]


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
