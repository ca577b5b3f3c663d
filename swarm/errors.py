"""Exceptions of the orchestration layer, and how the CLI reports them.

Hierarchy::

    SwarmError
     ├── BadInput              input that is wrong before any work starts (CLI exit status 2)
     │    ├── UsageError       a command-line option or argument is malformed or contradictory
     │    ├── MissionSpecError the mission's options contradict each other or the scenario
     │    ├── SweepError       a sweep grid, file or output directory is unusable (a ValueError)
     │    └── OutputError      an output directory cannot be used (exists, unwritable)
     └── RunFailed             a mission or a part of it could not run to its end (exit status 1)
          └── PartLost         a part the mission needs (hub, simulator, coordinator, workers)
                               is unreachable or went away

The ``swarm`` CLI prints any of these (and the other packages' input errors: ``ScenarioError``,
``PolicyError``, ``transport.ConfigError``) as one ``error: ...`` line, never a traceback.
"""

from __future__ import annotations

__all__ = [
    "BadInput",
    "MissionSpecError",
    "OutputError",
    "PartLost",
    "RunFailed",
    "SwarmError",
    "SweepError",
    "UsageError",
]


class SwarmError(Exception):
    """Base class of every error raised by the ``swarm`` package."""


class BadInput(SwarmError):
    """Input that is wrong before any work starts; the CLI exits with status 2."""


class UsageError(BadInput):
    """A command-line option or argument is malformed or contradicts another one."""


class MissionSpecError(BadInput, ValueError):
    """The options of a mission contradict each other or the scenario.

    Raised by :func:`swarm.mission.build_mission_spec`, e.g. ``--snapshot-at`` with the wall
    clock, or a snapshot time at or after ``t_max``.
    """


class SweepError(BadInput, ValueError):
    """A bad sweep: a malformed range, a bad grid value or sweep file, or an output directory
    that holds a different sweep."""


class OutputError(BadInput):
    """An output directory cannot be used: not writable, or not a directory."""


class RunFailed(SwarmError):
    """A mission, or a part of one, could not run to its end; the CLI exits with status 1."""


class PartLost(RunFailed):
    """A part the mission needs is unreachable or went away: the hub (nothing listens at the
    endpoint), the simulator or coordinator, or worker processes that never joined."""
