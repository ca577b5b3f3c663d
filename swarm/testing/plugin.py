"""The pytest plugin: fixtures for async integration tests of missions, policies and agents.

Registered through the ``pytest11`` entry point, so installing the package makes the fixtures
available to any test suite; a suite that uses none of them runs as before (this module imports
only pytest: Zenoh, numpy and the runtime load inside the fixtures). See ``docs/testing.md``.

Fixtures:

- ``swarm_hub``: a Zenoh router in this process on a free loopback port (multicast scouting
  off); the value is its endpoint, ``"tcp/127.0.0.1:PORT"``; closed after the test.
- ``mission``: ``await mission(scenario, *, robots, seed, policy, params, faults, processes,
  clock, hub, ...) -> MissionResult`` (``mission.sync(...)`` from a plain test).
- ``spawn_agents`` / ``spawn_simulator``: ``swarm agents`` / ``swarm sim`` as real processes
  against a hub; handles with ``wait()``, ``result()``, ``kill()``; stopped after the test,
  even when it fails.
- ``spawn_hub``: a ``swarm hub`` process (to kill and restart a hub mid-mission).
- ``swarm_processes``: the :class:`~swarm.testing.ProcessGroup` behind the three above.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

__all__ = [
    "mission",
    "spawn_agents",
    "spawn_hub",
    "spawn_simulator",
    "swarm_hub",
    "swarm_processes",
]


@pytest.fixture
def swarm_hub() -> Iterator[str]:
    """A Zenoh router on a free loopback port for this test; yields its endpoint."""
    from swarm.testing.hub import open_hub

    hub = open_hub()
    try:
        yield hub.endpoint
    finally:
        hub.close()


@pytest.fixture
def mission() -> Any:
    """Run missions: ``result = await mission("smoke", seed=1, processes=2)``.

    Returns a :class:`~swarm.testing.MissionRunner`; its ``outcomes`` keep every run's
    outcome (legs, knowledge, reports).
    """
    from swarm.testing.missions import MissionRunner

    return MissionRunner()


@pytest.fixture
def swarm_processes(tmp_path: Path) -> Iterator[Any]:
    """The processes this test starts (their output under ``tmp_path``); every one still
    running is stopped at teardown, and their stderr tails are printed (pytest shows them when
    the test fails)."""
    from swarm.testing.procs import ProcessGroup

    group = ProcessGroup(tmp_path / "swarm-processes")
    try:
        yield group
    finally:
        group.stop_all()
        if group.processes:
            print(group.report())


@pytest.fixture
def spawn_agents(swarm_processes: Any) -> Callable[..., Any]:
    """``spawn_agents(hub, scenario, run, robots="0-4", **mission options)``: a ``swarm
    agents`` process hosting those robot ids (default: all) against ``hub``."""
    return swarm_processes.agents


@pytest.fixture
def spawn_simulator(swarm_processes: Any) -> Callable[..., Any]:
    """``spawn_simulator(hub, scenario, run=None, **mission options)``: a ``swarm sim`` process
    (simulator, clock coordinator, referee) against ``hub``; ``.run`` is its run id and
    ``.result()`` its parsed ``--json`` result."""
    return swarm_processes.simulator


@pytest.fixture
def spawn_hub(swarm_processes: Any) -> Callable[..., Any]:
    """``spawn_hub(*args, endpoint=None)``: a ``swarm hub`` process, listening once returned;
    ``.endpoint``, ``.kill()``, ``.restart()``."""
    return swarm_processes.hub
