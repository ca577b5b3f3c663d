"""The design's layering, enforced.

- Packages: imports flow one way, ``transport`` <- ``agents``, ``scenarios`` <- ``swarm``;
  ``agents`` never imports ``scenarios`` (a robot cannot see the ground truth).
- Pure modules (the brain, the geometry, the wire format, the fault model, the scenario schema
  and fields, the sweep expansion) import no asyncio, no Zenoh, and none of our I/O modules (the
  bus, the clocks, the robot runtime, the simulator service, the mission runner) - neither
  directly nor through another of our modules, and not at run time either.
- No import cycle between our modules.
"""

from __future__ import annotations

import ast
import subprocess
import sys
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
PURE = [
    "agents.brain",
    "agents.errors",
    "agents.policies",
    "scenarios.errors",
    "scenarios.fields",
    "scenarios.loader",
    "scenarios.schema",
    "swarm.errors",
    "swarm.sweep.grid",
    "transport.codec",
    "transport.errors",
    "transport.faults",
    "transport.framing",
    "transport.geometry",
    "transport.keys",
    "transport.messages",
    "transport.rng",
    "transport.schedule",
]
"""Modules (and packages: every module under them) that must stay free of I/O."""
IMPURE = {"asyncio", "zenoh", "multiprocessing", "threading"}
RUNTIME_IMPURE = {"asyncio", "zenoh"}  # the standard library's logging imports threading
IO_MODULES = {
    "transport.barrier",
    "transport.bus",
    "transport.clock",
    "transport.clock_host",
    "transport.observe",
    "transport.presence",
    "transport.store",
    "transport.vclock",
    "transport.bench",
    "agents.robot",
    "scenarios.simulator",
    "swarm.mission.runner",
    "swarm.mission.placement",
    "swarm.mission.hosting",
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _all_modules() -> dict[str, Path]:
    out = {}
    for pkg in OURS:
        for path in (ROOT / pkg).rglob("*.py"):
            out[_module_name(path)] = path
    return out


MODULES = _all_modules()


def _imported_names(path: Path, *, top_level_only: bool = False) -> set[str]:
    """Dotted names imported by a module (``from a.b import c`` gives ``a.b`` and ``a.b.c``)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    found: set[str] = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add(node.module)
            found.update(f"{node.module}.{alias.name}" for alias in node.names)
    return found


def _ours(names: set[str]) -> set[str]:
    return {n for n in names if n in MODULES}


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_package_imports_only_lower_layers(package: str) -> None:
    bad = {}
    for name, path in MODULES.items():
        if name.split(".")[0] != package:
            continue
        tops = {n.split(".")[0] for n in _imported_names(path)} & OURS
        extra = tops - ALLOWED[package] - {package}
        if extra:
            bad[str(path.relative_to(ROOT))] = sorted(extra)
    assert bad == {}, f"layering violated: {bad}"


def test_agents_never_import_ground_truth() -> None:
    for name, path in MODULES.items():
        if name.startswith("agents"):
            assert "scenarios" not in {n.split(".")[0] for n in _imported_names(path)}, path


def _pure_modules() -> list[str]:
    return sorted(n for n in MODULES if any(n == p or n.startswith(p + ".") for p in PURE))


@pytest.mark.parametrize("name", _pure_modules())
def test_pure_modules_reach_no_io(name: str) -> None:
    # Module-level imports only: what importing the module runs (a function may import the
    # runtime lazily, e.g. the policy registry building a robot's policy does not).
    seen: set[str] = set()
    todo = [name]
    while todo:
        mod = todo.pop()
        if mod in seen:
            continue
        seen.add(mod)
        names = _imported_names(MODULES[mod], top_level_only=True)
        impure = {n.split(".")[0] for n in names} & IMPURE
        assert not impure, f"{name} imports {sorted(impure)} (through {mod})"
        io = _ours(names) & IO_MODULES
        assert not io, f"{name} imports the I/O module(s) {sorted(io)} (through {mod})"
        todo.extend(_ours(names))


def test_pure_modules_load_no_io_at_run_time() -> None:
    code = (
        "import sys, importlib\n"
        f"for m in {_pure_modules()!r}: importlib.import_module(m)\n"
        f"bad = sorted(m for m in {sorted(RUNTIME_IMPURE | IO_MODULES)!r} if m in sys.modules)\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    )
    assert out.stdout.strip() == ""


def test_no_import_cycles() -> None:
    graph = {
        name: {n for n in _ours(_imported_names(path, top_level_only=True)) if n != name}
        for name, path in MODULES.items()
    }
    # A package's __init__ re-exporting its modules is not a cycle back into it.
    for name in graph:
        graph[name] = {n for n in graph[name] if not name.startswith(n + ".")}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycle = [*stack[stack.index(nxt) :], nxt]
                raise AssertionError(f"import cycle: {' -> '.join(cycle)}")
            if nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)
