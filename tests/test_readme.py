"""The README's Quick start is what CI runs."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

from tests.conftest import REPO


def _quick_start_commands() -> list[str]:
    text = (REPO / "README.md").read_text()
    section = re.search(r"^## Quick start$(.*?)(?=^## )", text, re.M | re.S)
    assert section, "README has no Quick start section"
    blocks = re.findall(r"```[a-z]*\n(.*?)```", section.group(1), re.S)
    return [line for b in blocks for line in b.splitlines() if line.strip()]


def test_quick_start_has_three_commands_and_ci_runs_the_test_ones_in_order() -> None:
    commands = _quick_start_commands()
    assert len(commands) == 3
    assert "groundstation" in commands[0]
    assert "ruff" in commands[1] and "mypy" in commands[1]
    assert commands[2] == "python -m pytest"
    ci = (REPO / ".ci" / "run").read_text().splitlines()
    # verbatim, each on a line of its own, the checks before the suite
    assert commands[1] in ci and commands[2] in ci
    assert ci.index(commands[1]) < ci.index(commands[2])


def test_ci_fails_when_the_checks_line_fails(tmp_path: Path) -> None:
    """`set -e` does not stop on a failure inside a && list, so the checks line alone would
    let CI go on to the suite and pass: .ci/run, with the Quick-start lines replaced by a
    failing check and a suite that passes, must exit non-zero before the suite."""
    commands = _quick_start_commands()
    script = (REPO / ".ci" / "run").read_text()
    script = script.replace(commands[1], "true && false && true")
    script = script.replace(commands[2], "echo SUITE-RAN")
    start = script.index("true && false && true")  # from the checks on (no venv, no pip)
    run = tmp_path / "run"
    run.write_text("set -euo pipefail\n" + script[start:])
    r = subprocess.run(["bash", str(run)], capture_output=True, text=True, timeout=30)
    assert r.returncode != 0 and "SUITE-RAN" not in r.stdout, (r.returncode, r.stdout)
    ok = tmp_path / "ok"
    ok.write_text(run.read_text().replace("true && false && true", "true && true"))
    r = subprocess.run(["bash", str(ok)], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0 and "SUITE-RAN" in r.stdout, (r.returncode, r.stdout, r.stderr)
