"""Orchestration: missions, results, outputs, plots, sweeps, benchmarks and the ``swarm`` CLI.

Sub-packages show the architecture: :mod:`swarm.mission` (spec, placements, runner, result,
files), :mod:`swarm.sweep` (grids, execution, the results table, studies),
:mod:`swarm.analysis` (figures and the report), :mod:`swarm.cli` (the command line).
"""

from swarm.errors import (
    BadInput,
    MissionSpecError,
    OutputError,
    PartLost,
    RunFailed,
    SwarmError,
    SweepError,
    UsageError,
)
from swarm.mission import (
    VARYING_FIELDS,
    WALL_TIME_FIELDS,
    External,
    InProcess,
    MissionOutcome,
    MissionResult,
    MissionSpec,
    Placement,
    SpawnedWorkers,
    assemble_result,
    build_mission_spec,
    run_mission,
    run_mission_sync,
)

__all__ = [
    "VARYING_FIELDS",
    "WALL_TIME_FIELDS",
    "BadInput",
    "External",
    "InProcess",
    "MissionOutcome",
    "MissionResult",
    "MissionSpec",
    "MissionSpecError",
    "OutputError",
    "PartLost",
    "Placement",
    "RunFailed",
    "SpawnedWorkers",
    "SwarmError",
    "SweepError",
    "UsageError",
    "assemble_result",
    "build_mission_spec",
    "run_mission",
    "run_mission_sync",
]
