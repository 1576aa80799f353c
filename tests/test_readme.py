"""The README's Quick start is what CI runs."""

from __future__ import annotations

import re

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
