"""Parameter sweeps (being written; see issue 5)."""

from __future__ import annotations

COMMANDS: dict = {}


def add_parser(sub) -> None:
    return None


def plot_dir(path):
    raise NotImplementedError("swarm plot is not implemented yet")
