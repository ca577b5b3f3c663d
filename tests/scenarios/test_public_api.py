"""The public surface of ``scenarios``: every exported name exists, nothing public is hidden."""

from __future__ import annotations

import importlib

import pytest

import scenarios

SUBMODULES = ["scenarios.errors", "scenarios.fields", "scenarios.loader", "scenarios.schema"]


def test_all_names_exist() -> None:
    for name in scenarios.__all__:
        assert getattr(scenarios, name) is not None, name


def test_all_is_unique() -> None:
    assert len(set(scenarios.__all__)) == len(scenarios.__all__)


@pytest.mark.parametrize("module_name", SUBMODULES)
def test_submodule_exports_are_reexported(module_name: str) -> None:
    module = importlib.import_module(module_name)
    for name in module.__all__:
        assert hasattr(module, name), f"{module_name}.{name} in __all__ but missing"
        assert name in scenarios.__all__, f"{module_name}.{name} not re-exported by scenarios"
        assert getattr(scenarios, name) is getattr(module, name)


def test_exports_carry_docstrings() -> None:
    for name in scenarios.__all__:
        obj = getattr(scenarios, name)
        if callable(obj):
            assert obj.__doc__, f"scenarios.{name} has no docstring"
