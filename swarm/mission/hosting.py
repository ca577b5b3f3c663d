"""Hosting robots: build each robot's policy and runtime on a process's bus, and the entry point
of a spawned worker process that hosts a share of the robots."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from typing import Any

from agents.blas import pin_one_blas_thread
from agents.brain.policy import Policy
from agents.policies import make_policy
from agents.robot import ROBOT_STREAMS, Robot
from swarm.mission.spec import MissionSpec, robot_config
from transport import keys
from transport.bus import Bus, BusConfig
from transport.clock import ClockHost

__all__ = ["build_robots", "host_robots", "robot_policy", "worker_main"]

log = logging.getLogger(__name__)

SHUTDOWN_WAIT_S = 600.0
"""How long a robot host stays up after its robots finish, waiting for the runner's shutdown."""


def robot_policy(spec: MissionSpec, robot: int) -> Policy:
    """Robot ``robot``'s policy, built from the scenario's plain values.

    Raises:
        PolicyError: unknown policy name or parameter (callers build robot 0's policy to check a
            spec before any process starts).
    """
    s = spec.scenario
    cfg = robot_config(spec, robot)
    return make_policy(
        s.policy.name,
        cfg.arena,
        cfg.motion,
        seed=s.seed,
        robot=robot,
        n_robots=s.robots.count,
        params=s.policy.params,
    )


def build_robots(bus: Bus, host: ClockHost, spec: MissionSpec, ids: list[int]) -> list[Robot]:
    """Create (not start) the robots ``ids`` on this process's bus and clock host."""
    robots = []
    for i in ids:
        cfg = robot_config(spec, i)
        robot = Robot(cfg, robot_policy(spec, i), host.participant(i, 1, ROBOT_STREAMS), bus)
        robot.serve()
        robots.append(robot)
    return robots


async def host_robots(bus: Bus, spec: MissionSpec, ids: list[int]) -> None:
    """Host robots ``ids`` on ``bus`` until the runner's shutdown (workers, ``swarm agents``)."""
    host = ClockHost(bus, spec.run, spec.clock, speed=spec.speed)
    shutdown = asyncio.get_running_loop().create_future()
    bus.subscribe_callback(
        keys.control(spec.run, "shutdown"),
        lambda _k, _d: shutdown.done() or shutdown.set_result(None),
    )
    robots = build_robots(bus, host, spec, ids)
    tasks = [asyncio.ensure_future(r.run()) for r in robots]
    await asyncio.gather(*tasks, return_exceptions=True)
    for t in tasks:
        if t.exception() is not None:
            log.error("robot task failed: %r", t.exception())
    # Stay up so the runner can query knowledge and reports, until it says shutdown.
    with contextlib.suppress(TimeoutError):
        await asyncio.wait_for(shutdown, timeout=SHUTDOWN_WAIT_S)
    await host.close()


def worker_main(connect: list[str], spec_json: dict[str, Any], ids: list[int]) -> None:
    """Entry point of a spawned worker process hosting a share of the robots."""
    logging.basicConfig(level=logging.WARNING)
    pin_one_blas_thread()
    spec = MissionSpec.from_json(spec_json)

    async def main() -> None:
        async with await Bus.open(BusConfig.client(connect)) as bus:
            await host_robots(bus, spec, ids)

    asyncio.run(main())
