"""Orchestration: missions, results, outputs, plots, sweeps, benchmarks and the ``swarm`` CLI."""

from swarm.mission import MissionOutcome, MissionSpec, run_mission, run_mission_sync
from swarm.results import WALL_TIME_FIELDS, MissionResult, assemble_result

__all__ = [
    "WALL_TIME_FIELDS",
    "MissionOutcome",
    "MissionResult",
    "MissionSpec",
    "assemble_result",
    "run_mission",
    "run_mission_sync",
]
