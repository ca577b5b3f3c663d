"""Shared fixtures: real Zenoh sessions on loopback, multicast off (no mocks)."""

from __future__ import annotations

import itertools
import os

import pytest

from transport.bus import Bus, BusConfig

_counter = itertools.count()


@pytest.fixture
def run_id() -> str:
    """A run id unique to this test (keys of concurrent test runs never collide)."""
    return f"t{os.getpid()}x{next(_counter)}"


@pytest.fixture
async def bus():
    """An embedded bus: one process, no network."""
    async with await Bus.open(BusConfig.embedded()) as b:
        yield b


@pytest.fixture
async def hub():
    """A hub bus (router mode) listening on a free loopback port; see ``hub.locators``."""
    async with await Bus.open(BusConfig.hub()) as b:
        yield b
