"""`groundstation` as a user runs it, from the tests: as a process, with the repository on
its path, in a folder of the test's choosing (where a flight's logs land)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from tests.conftest import REPO

ENV = {**os.environ, "PYTHONPATH": str(REPO)}


def run_gs(*args: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    """`groundstation ARGS` to its end."""
    return subprocess.run(
        [sys.executable, "-m", "groundstation", *args],
        cwd=cwd,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def popen_gs(*args: str, cwd: Path) -> subprocess.Popen[str]:
    """`groundstation ARGS` started; its stdout and stderr are pipes."""
    return subprocess.Popen(
        [sys.executable, "-m", "groundstation", *args],
        cwd=cwd,
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def wait_for_event(proc: subprocess.Popen[str], name: str) -> dict[str, Any]:
    """Read a `--json` process's lines until the event `name` (AssertionError if it ends
    first)."""
    assert proc.stdout is not None
    for line in proc.stdout:
        e = json.loads(line)
        if e.get("event") == name:
            return dict(e)
    raise AssertionError(f"the process ended before the event {name!r}")


@contextmanager
def gs_process(*args: str, cwd: Path) -> Iterator[tuple[subprocess.Popen[str], dict[str, Any]]]:
    """A `groundstation ...` process that prints a ready line first (an emulator): yields it
    and the line; SIGTERM at the end."""
    proc = popen_gs(*args, cwd=cwd)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line, proc.stderr.read() if proc.stderr else "no ready line"
        yield proc, json.loads(line)
    finally:
        if proc.poll() is None:
            proc.terminate()
        proc.communicate(timeout=30)
