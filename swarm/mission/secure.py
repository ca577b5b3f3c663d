"""Robots hosted under an identity: the clock keys of a host carry its role, so the hub's access
control can bind them (``docs/security.md``).

- :func:`host_robots_as` hosts robots on a bus whose :attr:`BusConfig.identity` names the role
  (``agents-0``): its clock host publishes on ``clock/rep/agents-0/...`` and listens on
  ``clock/ctl/agents-0/...``, the only clock keys the hub lets that certificate use.
- :class:`ConfiguredWorkers` is ``swarm run --processes P`` with a configured hub (TLS and
  access control, or a user's Zenoh config file) and one configured client per worker
  (``--tls``: the worker hosting ``agents-k``'s robots holds ``agents-k``'s certificate).

Both are :func:`swarm.mission.hosting.host_robots` and
:class:`swarm.mission.placement.SpawnedWorkers` with the bus configuration passed through; once
those take it themselves (``ClockHost(identity=bus.config.identity)``, a worker's ``BusConfig``)
this module reduces to choosing the configurations.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import multiprocessing as mp
from collections.abc import Mapping, Sequence
from typing import Any

from swarm.mission.hosting import SHUTDOWN_WAIT_S, build_robots
from swarm.mission.placement import WORKER_EXIT_WAIT_S, Placement
from swarm.mission.spec import MissionSpec
from transport import keys
from transport.bus import Bus, BusConfig
from transport.clock import ClockHost

__all__ = ["ConfiguredWorkers", "host_robots_as"]

log = logging.getLogger(__name__)


async def host_robots_as(bus: Bus, spec: MissionSpec, ids: list[int]) -> None:
    """Host robots ``ids`` on ``bus`` until the runner's shutdown, as ``bus.config.identity``.

    Args:
        bus: this process's bus; its configuration's identity (None: ``anon``) names the host.
        spec: the mission.
        ids: the robots to host.
    """
    host = ClockHost(bus, spec.run, spec.clock, speed=spec.speed, identity=_identity(bus))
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


def _identity(bus: Bus) -> str:
    return getattr(bus.config, "identity", None) or "anon"


def _worker_main(config: BusConfig, spec_json: dict[str, Any], ids: list[int]) -> None:
    """Entry point of a spawned worker: open ``config``'s bus and host ``ids``."""
    from agents.blas import pin_one_blas_thread

    logging.basicConfig(level=logging.WARNING)
    pin_one_blas_thread()
    spec = MissionSpec.from_json(spec_json)

    async def main() -> None:
        async with await Bus.open(config) as bus:
            await host_robots_as(bus, spec, ids)

    asyncio.run(main())


class ConfiguredWorkers(Placement):
    """Spawned workers on a configured hub, each with its own client configuration.

    Args:
        hub: the runner's bus (router mode, loopback: a free port).
        workers: per worker, the robot ids it hosts and the keyword arguments of its
            :meth:`BusConfig.client` (``tls``, ``identity``, ``zenoh_config``); it connects to
            the hub's locators (only the ``tls/`` ones when it has TLS files).

    Raises:
        ValueError: no workers, a worker without robots, or a robot hosted twice.
    """

    name = "spawned-workers"

    def __init__(
        self, hub: BusConfig, workers: Sequence[tuple[Sequence[int], Mapping[str, Any]]]
    ) -> None:
        if not workers:
            raise ValueError("ConfiguredWorkers needs at least one worker")
        seen: set[int] = set()
        for ids, _ in workers:
            if not ids or seen & set(ids):
                raise ValueError("every worker hosts robots, and no robot is hosted twice")
            seen |= set(ids)
        self._hub = hub
        self._workers = [(sorted(int(i) for i in ids), dict(kw)) for ids, kw in workers]
        self._procs: list[Any] = []

    @property
    def processes(self) -> int:
        return len(self._workers)

    def bus_config(self) -> BusConfig:
        return self._hub

    def groups(self, ids: list[int], n: int) -> list[list[int]]:
        wanted = set(ids)
        groups = [[i for i in share if i in wanted] for share, _ in self._workers]
        return [g for g in groups if g]

    async def start(self, bus: Bus, host: ClockHost, spec: MissionSpec) -> None:
        from agents.blas import pin_one_blas_thread

        pin_one_blas_thread()  # the workers inherit the environment it sets
        ctx = mp.get_context("spawn")
        for ids, kw in self._workers:
            connect = [loc for loc in bus.locators if not kw.get("tls") or loc.startswith("tls/")]
            cfg = BusConfig.client(connect, **kw)
            proc = ctx.Process(target=_worker_main, args=(cfg, spec.to_json(), ids), daemon=True)
            proc.start()
            self._procs.append(proc)

    async def close(self) -> None:
        for proc in self._procs:
            await asyncio.to_thread(proc.join, WORKER_EXIT_WAIT_S)
            if proc.is_alive():
                log.warning("worker %s did not exit; terminating", proc.pid)
                proc.terminate()
