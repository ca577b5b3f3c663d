"""Hosting robots: build each robot's policy and runtime on a process's bus, and the entry point
of a spawned worker process that hosts a share of the robots."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
from typing import Any

from agents.blas import pin_one_blas_thread
from agents.brain.policy import Policy
from agents.policies import make_policy
from agents.robot import ROBOT_PUBLISHES, ROBOT_STREAMS, Robot
from swarm.errors import PartLost
from swarm.mission.spec import MissionSpec, robot_config
from transport import keys
from transport.bus import Bus
from transport.bus_config import BusConfig
from transport.clock_host import ClockHost
from transport.errors import ClockError, MissionOver
from transport.presence import DEFAULT_GRACE_S, Presence

__all__ = ["build_robots", "host_robots", "robot_policy", "worker_main"]

log = logging.getLogger(__name__)

JOIN_TIMEOUT_S = 120.0
"""How long a robot host waits for the simulator's side to appear."""
SHUTDOWN_WAIT_S = 600.0
"""How long a robot host stays up after its robots finish, waiting for the runner's shutdown."""
PARENT_POLL_S = 0.5
"""How often a worker checks that the runner that spawned it is still there."""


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
        participant = host.participant(i, 1, ROBOT_STREAMS, publishes=ROBOT_PUBLISHES)
        robot = Robot(cfg, robot_policy(spec, i), participant, bus)
        robot.serve()
        robots.append(robot)
    return robots


async def host_robots(
    bus: Bus,
    spec: MissionSpec,
    ids: list[int],
    *,
    identity: str | None = None,
    grace_s: float = DEFAULT_GRACE_S,
    join_timeout_s: float = JOIN_TIMEOUT_S,
) -> None:
    """Host robots ``ids`` on ``bus`` until the runner's shutdown (workers, ``swarm agents``).

    The host's clock keys carry ``identity`` (default: the bus configuration's, else
    ``anon``): the role the hub's access control lets publish them (``docs/security.md``).

    After the robots finish, the host stays up so the runner can ask them for their knowledge
    and reports, until the runner says shutdown - or until the simulator's side (the runner,
    the coordinator) is gone past the grace period: then it stops at once.

    Raises:
        PartLost: the simulator's side never appeared within ``join_timeout_s``, or it (the
            coordinator, the runner) went away before the mission's normal end (the caller
            exits non-zero).
        ClockError: the clock refused this host (it joined after the start, or its clock is
            too far from the coordinator's).
    """
    roster = frozenset({keys.SIM_ID, *range(spec.scenario.robots.count)})
    identity = identity or getattr(bus.config, "identity", None) or "anon"
    host = ClockHost(
        bus, spec.run, spec.clock, speed=spec.speed, identity=identity, roster=roster,
        grace_s=grace_s, barrier=spec.clock == "wall",
    )  # fmt: skip
    loop = asyncio.get_running_loop()
    shutdown = loop.create_future()
    runner_gone = loop.create_future()
    never = runner_gone  # the simulator never appeared: the same way out
    bus.subscribe_callback(
        keys.control(spec.run, "shutdown"),
        lambda _k, _d: shutdown.done() or shutdown.set_result(None),
    )
    watch = Presence(
        bus,
        keys.alive(spec.run, keys.SIM_ID),
        grace_s=grace_s,
        on_gone=lambda _k: runner_gone.done() or runner_gone.set_result(None),
    )
    robots = build_robots(bus, host, spec, ids)
    tasks = [asyncio.ensure_future(r.run()) for r in robots]
    refused: BaseException | None = None
    loop.call_later(
        join_timeout_s,
        lambda: watch.alive or host.ended.done() or runner_gone.done() or never.set_result(None),
    )
    try:
        pending = {*tasks, runner_gone}
        while pending - {runner_gone} and not runner_gone.done():
            done, pending = await asyncio.wait(pending, return_when=asyncio.FIRST_COMPLETED)
            for t in done:
                exc = t.exception() if t is not runner_gone else None
                if isinstance(exc, ClockError) and not isinstance(exc, MissionOver):
                    refused = exc  # the clock refused this host (a late join, a clock offset)
                elif exc is not None:
                    log.error("robot task failed: %r", exc)
            if refused is not None:
                break
        lost = refused is None and (
            host.end_reason == "coordinator lost" or (runner_gone.done() and not host.ended.done())
        )
        if refused is None and not lost:
            # Stay up so the runner can query knowledge and reports, until it says shutdown.
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(
                    asyncio.wait([shutdown, runner_gone], return_when=asyncio.FIRST_COMPLETED),
                    timeout=SHUTDOWN_WAIT_S,
                )
    finally:
        for t in tasks:
            t.cancel()
        watch.close()
        await host.close()
    if refused is not None:
        raise refused
    if lost:
        raise PartLost(
            f"run {spec.run}: the simulator's side (coordinator, runner) never appeared or went "
            f"away before the mission ended; robots {ids[0]}..{ids[-1]} stopped"
        )


def worker_main(
    config: BusConfig,
    spec_json: dict[str, Any],
    ids: list[int],
    grace_s: float = DEFAULT_GRACE_S,
) -> None:
    """Entry point of a spawned worker process hosting a share of the robots on a client of the
    runner's hub (``config``: its endpoints, TLS files and identity).

    Exits (status 3) as soon as its parent, the runner, is gone: a worker never outlives the
    mission it belongs to, even when the runner was SIGKILLed.
    """
    logging.basicConfig(level=logging.WARNING)
    pin_one_blas_thread()
    spec = MissionSpec.from_json(spec_json)
    parent = os.getppid()
    identity = config.identity or "anon"

    async def orphaned() -> None:
        while os.getppid() == parent:
            await asyncio.sleep(PARENT_POLL_S)

    async def main() -> int:
        async with await Bus.open(config) as bus:
            work = asyncio.ensure_future(host_robots(bus, spec, ids, grace_s=grace_s))
            watch = asyncio.ensure_future(orphaned())
            await asyncio.wait([work, watch], return_when=asyncio.FIRST_COMPLETED)
            if watch.done():
                log.error("worker %s: the runner (pid %d) is gone; exiting", identity, parent)
                work.cancel()
                return 3
            watch.cancel()
            try:
                work.result()
            except (PartLost, ClockError) as exc:
                log.error("%s", exc)
                return 1
            return 0

    raise SystemExit(asyncio.run(main()))
