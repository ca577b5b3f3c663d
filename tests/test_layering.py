"""The design's layering: transport <- agents, scenarios <- swarm (imports flow one way)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OURS = {"swarm", "agents", "transport", "scenarios"}
ALLOWED = {
    "transport": set(),
    "agents": {"transport"},
    "scenarios": {"transport"},
    "swarm": {"transport", "agents", "scenarios"},
}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add(node.module.split(".")[0])
    return found & OURS


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_package_imports_only_lower_layers(package: str) -> None:
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"no modules found in {package}/"
    bad = {}
    for path in files:
        extra = _imports(path) - ALLOWED[package] - {package}
        if extra:
            bad[str(path.relative_to(ROOT))] = sorted(extra)
    assert bad == {}, f"layering violated: {bad}"


def test_agents_never_import_ground_truth() -> None:
    for path in (ROOT / "agents").rglob("*.py"):
        assert "scenarios" not in _imports(path), path
