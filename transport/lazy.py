"""Packages whose ``__init__`` re-exports names without importing them up front (PEP 562).

A package's public names are listed once, with the module each comes from; a name is imported
on first use. So ``import agents.brain`` or ``import transport.geometry`` never runs the
runtime's imports (Zenoh, asyncio) that other names of the same package need.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["lazy_exports"]


def lazy_exports(
    package: str, exports: Mapping[str, str], namespace: dict[str, Any]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for ``package``, loading ``exports[name]`` on first use.

    Args:
        package: the package's ``__name__`` (for error messages).
        exports: public name -> the module that defines it.
        namespace: the package's ``globals()``; a loaded name is cached there.
    """

    def __getattr__(name: str) -> Any:
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(exports))

    return __getattr__, __dir__
