"""Shared fixtures for the scenario tests: the smoke scenario's text and a file writer."""

from __future__ import annotations

from collections.abc import Callable
from importlib import resources
from pathlib import Path

import pytest


@pytest.fixture
def smoke_text() -> str:
    """The built-in smoke scenario as TOML text, a valid base for bad-file mutations."""
    return resources.files("scenarios").joinpath("builtin", "smoke.toml").read_text("utf-8")


@pytest.fixture
def write_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Callable[[str, str], str]:
    """Write text to a file in a fresh working directory; returns the relative name.

    Relative names keep error messages short and exact (``bad.toml: robots.speed: ...``).
    """
    monkeypatch.chdir(tmp_path)

    def write(text: str, name: str = "bad.toml") -> str:
        Path(name).write_text(text, encoding="utf-8")
        return name

    return write
