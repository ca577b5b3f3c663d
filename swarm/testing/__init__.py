"""A testing kit for users: async integration tests of their own agents and policies.

The pytest plugin (:mod:`swarm.testing.plugin`, registered as ``pytest11`` entry point
``swarm``) provides the fixtures ``swarm_hub``, ``mission``, ``spawn_agents``,
``spawn_simulator``, ``spawn_hub`` and ``swarm_processes``; this package holds what they are
built from, for use outside fixtures too:

- :func:`assert_same_result` / :func:`result_diff`: two results field by field, wall-time and
  run-identity fields aside, with a readable diff;
- :func:`assert_same_run` / :func:`run_diff`: two mission folders (``--out``): the result and
  every data file (traces, message log, decisions, maps);
- :func:`random_mission` / :func:`placement_diff`: random missions (scenario, policy, faults)
  and whether each repeats across placements (``python -m swarm.testing.fuzz``: a campaign);
- :class:`MissionRunner`: one mission per call, any placement, the typed result;
- :class:`InProcessHub` / :func:`open_hub`: a Zenoh router in a thread of this process;
- :class:`SwarmProcess`, :class:`HubProcess`, :class:`ProcessGroup`, :func:`start_hub`,
  :func:`run_swarm`: the ``swarm`` command's parts as real processes;
- :func:`free_port`, :func:`free_endpoint`, :func:`new_run_id`.

Names load on first use: importing this package (pytest does, for the plugin) loads no Zenoh,
numpy or runtime. See ``docs/testing.md``.
"""

from __future__ import annotations

from transport.lazy import lazy_exports as _lazy_exports

_EXPORTS: dict[str, str] = {
    "HubProcess": "swarm.testing.procs",
    "InProcessHub": "swarm.testing.hub",
    "MissionRunner": "swarm.testing.missions",
    "ProcessGroup": "swarm.testing.procs",
    "RandomMission": "swarm.testing.fuzz",
    "SwarmProcess": "swarm.testing.procs",
    "assert_same_result": "swarm.testing.compare",
    "assert_same_run": "swarm.testing.compare",
    "free_endpoint": "swarm.testing.procs",
    "free_port": "swarm.testing.procs",
    "mission_args": "swarm.testing.procs",
    "new_run_id": "swarm.testing.procs",
    "open_hub": "swarm.testing.hub",
    "placement_diff": "swarm.testing.fuzz",
    "random_mission": "swarm.testing.fuzz",
    "result_diff": "swarm.testing.compare",
    "run_diff": "swarm.testing.compare",
    "run_swarm": "swarm.testing.procs",
    "start_hub": "swarm.testing.procs",
}

__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = _lazy_exports(__name__, _EXPORTS, globals())
