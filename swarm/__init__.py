"""Orchestration: missions, results, outputs, plots, sweeps, benchmarks and the ``swarm`` CLI.

Sub-packages show the architecture: :mod:`swarm.mission` (spec, placements, runner, result,
files), :mod:`swarm.sweep` (grids, execution, the results table, studies),
:mod:`swarm.analysis` (figures and the report), :mod:`swarm.cli` (the command line). Names load
on first use, so importing a pure part (``swarm.sweep.grid``) does not start the runtime.
"""

from __future__ import annotations

from transport.lazy import lazy_exports as _lazy_exports

_EXPORTS: dict[str, str] = {
    "VARYING_FIELDS": "swarm.mission.result",
    "WALL_TIME_FIELDS": "swarm.mission.result",
    "BadInput": "swarm.errors",
    "External": "swarm.mission.placement",
    "InProcess": "swarm.mission.placement",
    "MissionOutcome": "swarm.mission.runner",
    "MissionResult": "swarm.mission.result",
    "MissionSpec": "swarm.mission.spec",
    "MissionSpecError": "swarm.errors",
    "OutputError": "swarm.errors",
    "PartLost": "swarm.errors",
    "Placement": "swarm.mission.placement",
    "RunFailed": "swarm.errors",
    "SpawnedWorkers": "swarm.mission.placement",
    "WorkersOnHub": "swarm.mission.placement",
    "SwarmError": "swarm.errors",
    "SweepError": "swarm.errors",
    "UsageError": "swarm.errors",
    "assemble_result": "swarm.mission.result",
    "build_mission_spec": "swarm.mission.spec",
    "run_mission": "swarm.mission.runner",
    "run_mission_sync": "swarm.mission.runner",
}

__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = _lazy_exports(__name__, _EXPORTS, globals())
