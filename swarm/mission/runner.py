"""Run one mission: open the bus, start the clock coordinator and the simulator, let a
placement start the robots, wait for the end, and collect what the robots know.

Default: every robot an asyncio task of this process on one embedded Zenoh session, on the
virtual clock (:class:`~swarm.mission.placement.InProcess`). With ``processes=P`` this process
opens a hub session (router mode, loopback, a free port) hosting the coordinator and the
simulator, and spawns P workers (:class:`~swarm.mission.placement.SpawnedWorkers`). The result
does not depend on where the robots run.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from agents.blas import pin_one_blas_thread
from scenarios.simulator import SIM_STREAMS, Simulator
from swarm.mission.placement import Placement, placement_for
from swarm.mission.spec import MissionSpec
from transport import keys
from transport.bus import Bus, BusConfig
from transport.clock import ClockHost
from transport.messages import KnowledgeReply, MissionEnd
from transport.vclock import VirtualCoordinator

__all__ = [
    "MissionOutcome",
    "ProgressFn",
    "StartFn",
    "run_mission",
    "run_mission_sync",
]

log = logging.getLogger(__name__)

ProgressFn = Callable[[float, dict[str, Any]], None]
"""Called now and then with (mission time, counters) for a progress bar."""
StartFn = Callable[[str, list[str]], None]
"""Called once the bus is open with (run id, the endpoints other parts connect to)."""

SIM_END_WAIT_S = 30.0
"""How long the simulator may take to finish once the coordinator has ended the mission."""


@dataclass
class MissionOutcome:
    """What a mission produced: the end, the referee's tracks, the robots' reports and models."""

    spec: MissionSpec
    end: MissionEnd | None
    simulator: Simulator
    reports: dict[int, Any]
    knowledge: dict[int, KnowledgeReply]
    lost_robots: list[int]
    coordinator: dict[str, Any]
    wall_time_s: float
    startup_s: float
    snapshots: dict[float, dict[int, KnowledgeReply]] = field(default_factory=dict)
    placement: str = "in-process"
    processes: int = 0
    endpoints: list[str] = field(default_factory=list)


async def run_mission(
    spec: MissionSpec,
    placement: Placement | int = 0,
    progress: ProgressFn | None = None,
    *,
    bus_config: BusConfig | None = None,
    timeout_s: float = 3600.0,
    on_start: StartFn | None = None,
) -> MissionOutcome:
    """Run one mission and return its outcome.

    Args:
        spec: what to run.
        placement: where the robots run (a :class:`Placement`), or a number of worker processes
            (0: all in this process).
        progress: called now and then with (virtual time, counters) for a progress bar.
        bus_config: override the bus (tests, ``swarm sim``); default: the placement's.
        timeout_s: wall-time limit for the whole mission.
        on_start: called with the run id and the bus's endpoints once the bus is open.
    """
    t_wall0 = time.perf_counter()
    where = placement_for(placement) if isinstance(placement, int) else placement
    s = spec.scenario
    n = s.robots.count
    async with await Bus.open(bus_config or where.bus_config()) as bus:
        endpoints = list(bus.locators or bus.config.connect)
        if on_start is not None:
            on_start(spec.run, endpoints)
        host = ClockHost(bus, spec.run, spec.clock, speed=spec.speed)
        coord = (
            VirtualCoordinator(bus, spec.run, {keys.SIM_ID, *range(n)})
            if spec.clock == "virtual"
            else None
        )
        sim = Simulator(
            s,
            spec.run,
            bus,
            host.participant(keys.SIM_ID, 0, SIM_STREAMS),
            crashes=spec.faults.crash_times(),
            snapshot_times=spec.snapshot_times,
        )
        sim.serve()
        lost: dict[int, float] = {}

        def on_alive(key: str, alive: bool) -> None:
            with contextlib.suppress(ValueError):
                pid = keys.parse_participant(key.rsplit("/", 1)[-1])
                if not alive and pid >= 0 and sim.end is None:
                    # The mission's time now: the coordinator's (the referee's own clock stands
                    # at its last wake-up, possibly long before).
                    now = coord.now if coord is not None else sim.p.now()
                    lost.setdefault(pid, now)
                    sim.robot_lost(pid, now)

        bus.watch_liveliness(keys.alive_all(spec.run), on_alive)
        try:
            await where.start(bus, host, spec)
            started = time.perf_counter()
            coord_stats = await _run_until_end(sim, host, coord, timeout_s, progress, where)
            gone = set(coord_stats.get("dead", [])) | set(lost)
            alive_ids = [i for i in range(n) if i not in gone]
            reports, knowledge = await _collect(sim, where.groups(alive_ids, n))
            bus.put(keys.control(spec.run, "shutdown"), b"1")
            await host.close()
            if coord is not None:
                await coord.close()
        finally:
            await where.close()
    dead = sorted(set(coord_stats.get("dead", [])) | set(lost) | (set(range(n)) - set(reports)))
    return MissionOutcome(
        spec=spec,
        end=sim.end,
        simulator=sim,
        reports=reports,
        knowledge=knowledge,
        lost_robots=dead,
        coordinator=coord_stats,
        wall_time_s=time.perf_counter() - t_wall0,
        startup_s=started - t_wall0,
        snapshots=dict(sim.snapshots),
        placement=where.name,
        processes=where.processes,
        endpoints=endpoints,
    )


async def _run_until_end(
    sim: Simulator,
    host: ClockHost,
    coord: VirtualCoordinator | None,
    timeout_s: float,
    progress: ProgressFn | None,
    where: Placement,
) -> dict[str, Any]:
    """Run the coordinator and the referee until the mission ends; the coordinator's stats."""
    coord_task = asyncio.ensure_future(coord.run()) if coord is not None else None
    sim_task = asyncio.ensure_future(sim.run())
    ticker = asyncio.ensure_future(_progress(progress, sim, coord)) if progress else None
    stats: dict[str, Any] = {}
    try:
        if coord_task is not None:
            stats = await asyncio.wait_for(coord_task, timeout_s)
            await asyncio.wait_for(sim_task, SIM_END_WAIT_S)
        else:
            await asyncio.wait_for(sim_task, timeout_s)
            await asyncio.sleep(0.2)  # let wall-clock robots see the MissionEnd
            host.end_mission("ended")
        await where.join()
    finally:
        if ticker is not None:
            ticker.cancel()
    return stats


async def _collect(
    sim: Simulator, groups: list[list[int]]
) -> tuple[dict[int, Any], dict[int, KnowledgeReply]]:
    """Every live robot's report and knowledge, one robot at a time per hosting process.

    A robot answers on its process's event loop (a 100x100 GP prediction, ~0.2 s), so asking
    100 robots of one process at once made the last ones miss the query timeout.
    """
    reports: dict[int, Any] = {}
    knowledge: dict[int, KnowledgeReply] = {}

    async def collect(ids: list[int]) -> None:
        for i in ids:
            rep = await sim.query_report(i)
            if rep is not None:
                reports[i] = rep
            k = await sim.query_knowledge(i)
            if k is not None:
                knowledge[i] = k

    await asyncio.gather(*(collect(g) for g in groups))
    return reports, knowledge


async def _progress(fn: ProgressFn, sim: Simulator, coord: VirtualCoordinator | None) -> None:
    while True:
        await asyncio.sleep(0.1)
        t = coord.schedule.t if coord is not None else sim.p.now()
        events = coord.schedule.events if coord is not None else 0
        fn(float(t), {"events": events, "legs": sim.stats["legs"]})


def run_mission_sync(
    spec: MissionSpec, placement: Placement | int = 0, **kw: Any
) -> MissionOutcome:
    """:func:`run_mission` from synchronous code, with one BLAS thread in this process."""
    pin_one_blas_thread()
    return asyncio.run(run_mission(spec, placement, **kw))
