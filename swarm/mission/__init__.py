"""One mission: its spec (``spec``), where its robots run (``placement``), the runner
(``runner``), the result record (``result``) and the files it writes (``outputs``)."""

from __future__ import annotations

from transport.lazy import lazy_exports as _lazy_exports

_EXPORTS: dict[str, str] = {
    "VARYING_FIELDS": "swarm.mission.result",
    "WALL_TIME_FIELDS": "swarm.mission.result",
    "External": "swarm.mission.placement",
    "InProcess": "swarm.mission.placement",
    "MissionOutcome": "swarm.mission.runner",
    "MissionResult": "swarm.mission.result",
    "MissionSpec": "swarm.mission.spec",
    "Placement": "swarm.mission.placement",
    "SpawnedWorkers": "swarm.mission.placement",
    "WorkersOnHub": "swarm.mission.placement",
    "assemble_result": "swarm.mission.result",
    "build_mission_spec": "swarm.mission.spec",
    "placement_for": "swarm.mission.placement",
    "robot_config": "swarm.mission.spec",
    "run_mission": "swarm.mission.runner",
    "run_mission_sync": "swarm.mission.runner",
    "write_outputs": "swarm.mission.outputs",
}

__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = _lazy_exports(__name__, _EXPORTS, globals())
