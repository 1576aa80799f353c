"""The dependency rule of ARCHITECTURE.md, checked on the source's imports."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
OURS = {"avoidance", "drivers", "estimation", "groundstation", "logs"}
# what each package may import of ours, beside itself
ALLOWED = {
    "avoidance": set(),
    "estimation": set(),
    "drivers": {"estimation"},
    "logs": {"avoidance", "estimation"},
    "groundstation": OURS,
}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module.split(".")[0])
    return found & OURS


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_package_imports_only_what_the_architecture_allows(package: str) -> None:
    files = sorted((REPO / package).rglob("*.py"))
    assert files, f"{package}/ has no modules"
    for f in files:
        bad = _imports(f) - ALLOWED[package] - {package}
        assert not bad, f"{f.relative_to(REPO)} imports {sorted(bad)}"


@pytest.mark.parametrize("package", ["avoidance", "estimation"])
def test_the_pure_packages_do_no_io(package: str) -> None:
    banned = {"socket", "asyncio", "time", "subprocess", "threading", "urllib", "http"}
    for f in sorted((REPO / package).rglob("*.py")):
        tree = ast.parse(f.read_text())
        names = {
            a.name.split(".")[0]
            for n in ast.walk(tree)
            if isinstance(n, ast.Import)
            for a in n.names
        }
        names |= {
            n.module.split(".")[0]
            for n in ast.walk(tree)
            if isinstance(n, ast.ImportFrom) and n.module
        }
        assert not names & banned, f"{f.name} imports {sorted(names & banned)}"
