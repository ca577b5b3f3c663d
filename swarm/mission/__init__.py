"""One mission: its spec (``spec``), where its robots run (``placement``), the runner
(``runner``), the result record (``result``) and the files it writes (``outputs``)."""

from swarm.mission.placement import External, InProcess, Placement, SpawnedWorkers, placement_for
from swarm.mission.result import VARYING_FIELDS, WALL_TIME_FIELDS, MissionResult, assemble_result
from swarm.mission.runner import MissionOutcome, run_mission, run_mission_sync
from swarm.mission.spec import MissionSpec, build_mission_spec, robot_config

__all__ = [
    "VARYING_FIELDS",
    "WALL_TIME_FIELDS",
    "External",
    "InProcess",
    "MissionOutcome",
    "MissionResult",
    "MissionSpec",
    "Placement",
    "SpawnedWorkers",
    "assemble_result",
    "build_mission_spec",
    "placement_for",
    "robot_config",
    "run_mission",
    "run_mission_sync",
]
