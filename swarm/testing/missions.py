"""One mission from a test, with the runner's own parts: :class:`MissionRunner`, the callable
behind the ``mission`` fixture.

Where the robots run:

| ``processes`` | ``hub`` | placement | the runner's bus |
|---|---|---|---|
| 0 | None | ``InProcess``: asyncio tasks here | embedded, no network |
| P > 0 | None | ``SpawnedWorkers(P)`` | a router on a free loopback port |
| 0 | endpoint | ``InProcess`` | a client of the hub |
| P > 0 | endpoint | ``WorkersOnHub(endpoint, P)`` | a client of the hub, as are the workers |

On the virtual clock a seeded mission gives the same result in every row.
"""

from __future__ import annotations

import asyncio
from collections.abc import Mapping, Sequence
from typing import Any

__all__ = ["MissionRunner"]

MISSION_TIMEOUT_S = 600.0
"""Wall-time limit of one test mission (the runner's own default is an hour)."""


def _policy_name(policy: Any, portable: bool) -> str | None:
    """The name a mission's scenario carries for ``policy``; a class is registered here (under
    its own registry name, else its import path, which spawned workers import)."""
    if policy is None or isinstance(policy, str):
        return policy
    if isinstance(policy, type):
        from agents.policies import policy_for_class

        info = policy_for_class(policy)
        if portable and info.origin != "built-in":
            from swarm.testing.procs import policy_arg

            policy_arg(policy)  # refuses a class other processes cannot import
        return info.name
    raise TypeError(
        f"'policy' must be a name, an import path 'package.module:Class' or a class "
        f"(got {type(policy).__name__})"
    )


class MissionRunner:
    """Runs one mission per call and returns its typed result; keeps the outcomes.

    ``await mission(scenario, ...)`` in an async test, ``mission.sync(scenario, ...)`` in a
    plain one.

    Attributes:
        outcomes: every run's :class:`~swarm.mission.MissionOutcome` (legs, reports, knowledge,
            the simulator), in order; ``outcomes[-1]`` is the last one's.
    """

    def __init__(self) -> None:
        self.outcomes: list[Any] = []

    @property
    def last_outcome(self) -> Any:
        """The outcome of the last mission run (for legs, knowledge, ``write_outputs``)."""
        if not self.outcomes:
            raise LookupError("no mission has run yet")
        return self.outcomes[-1]

    async def __call__(
        self,
        scenario: Any,
        *,
        robots: int | None = None,
        seed: int | None = 0,
        policy: Any = None,
        params: Mapping[str, Any] | None = None,
        faults: Sequence[str] | Mapping[str, Any] | str | None = None,
        processes: int = 0,
        clock: str = "virtual",
        hub: str | Sequence[str] | None = None,
        t_max: float | None = None,
        speed: float = 1.0,
        run_id: str | None = None,
        timeout_s: float = MISSION_TIMEOUT_S,
    ) -> Any:
        """Run one mission and return its :class:`~swarm.mission.MissionResult`.

        Args:
            scenario: a built-in name (``"smoke"``), a TOML path, or a scenario object.
            robots: the swarm size (None: the scenario's).
            seed: the mission seed (None: the scenario's).
            policy: a registered name, an import path ``"package.module:Class"``, an
                installed entry point's name, or a policy class (None: the scenario's).
            params: policy parameters, merged into the scenario's ``[policy.params]``.
            faults: ``["loss=0.3", "crash=2@30"]``, one such string, or a mapping
                (``{"loss": 0.3}``), added to the scenario's ``[faults]``.
            processes: worker processes hosting the robots (0: all in this process).
            clock: ``"virtual"`` (deterministic) or ``"wall"``.
            hub: a running hub's endpoint (``swarm_hub``): the runner, and the workers with
                ``processes``, connect to it as clients instead of opening their own.
            t_max: the mission's time limit (None: the scenario's).
            speed: the wall clock's speed-up.
            run_id: the run id (default: a new one).
            timeout_s: wall-time limit of the mission.

        Returns:
            The result (``status`` is ``aborted`` if the referee never ended it).

        Raises:
            ScenarioError, ConfigError, PolicyError, MissionSpecError: bad options, before
                anything starts.
            PartLost: a robot never joined (a worker that could not import the policy), or
                the mission did not end within ``timeout_s``.
            ValueError: a policy class that spawned workers could not import by its path.
        """
        from agents.blas import pin_one_blas_thread
        from swarm.mission.placement import InProcess, SpawnedWorkers, WorkersOnHub
        from swarm.mission.result import assemble_result
        from swarm.mission.runner import run_mission
        from swarm.mission.spec import build_mission_spec
        from swarm.testing.procs import fault_list
        from transport.bus_config import BusConfig

        if processes < 0:
            raise ValueError(f"'processes' must be >= 0 (got {processes!r})")
        name = _policy_name(policy, portable=processes > 0)
        spec = build_mission_spec(
            scenario,
            robots=robots,
            seed=seed,
            policy=name,
            params=params,
            faults=fault_list(faults),
            clock=clock,  # type: ignore[arg-type]
            speed=speed,
            t_max=t_max,
            run_id=run_id,
        )
        endpoints = None if hub is None else ([hub] if isinstance(hub, str) else list(hub))
        bus_config = None
        if endpoints is None:
            placement = InProcess() if processes == 0 else SpawnedWorkers(processes)
        elif processes == 0:
            placement, bus_config = InProcess(), BusConfig.client(endpoints)
        else:
            placement = WorkersOnHub(endpoints, processes)
        pin_one_blas_thread()  # results must not depend on the machine's BLAS threads
        outcome = await run_mission(spec, placement, bus_config=bus_config, timeout_s=timeout_s)
        self.outcomes.append(outcome)
        return assemble_result(outcome)

    def sync(self, scenario: Any, **options: Any) -> Any:
        """:meth:`__call__` from a test without an event loop (a plain ``def test_...``).

        Raises:
            RuntimeError: called inside a running event loop (``await mission(...)`` there).
        """
        return asyncio.run(self(scenario, **options))
