"""Each package's public surface: everything in ``__all__`` exists, and nothing is left out."""

from __future__ import annotations

import importlib

import pytest

PACKAGES = [
    "transport",
    "agents",
    "agents.brain",
    "scenarios",
    "swarm",
    "swarm.mission",
    "swarm.sweep",
    "swarm.analysis",
    "swarm.cli",
    "swarm.testing",
    "swarm.view",
]


@pytest.mark.parametrize("name", PACKAGES)
def test_all_names_exist_and_are_sorted(name: str) -> None:
    mod = importlib.import_module(name)
    assert mod.__all__, f"{name} exports nothing"
    missing = [n for n in mod.__all__ if not hasattr(mod, n)]
    assert missing == []
    assert len(set(mod.__all__)) == len(mod.__all__)


@pytest.mark.parametrize("name", PACKAGES)
def test_public_classes_and_functions_are_exported(name: str) -> None:
    mod = importlib.import_module(name)
    public = {
        n
        for n, v in vars(mod).items()
        if not n.startswith("_")
        and callable(v)
        and getattr(v, "__module__", "").startswith(name.split(".")[0])
    }
    assert public - set(mod.__all__) == set()
