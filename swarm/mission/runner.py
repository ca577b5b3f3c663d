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
import logging
import time
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from functools import partial
from typing import Any, TypeVar

from agents.blas import pin_one_blas_thread
from scenarios.simulator import SIM_STREAMS, Simulator
from swarm.errors import PartLost
from swarm.mission.placement import Placement, placement_for
from swarm.mission.spec import MissionSpec
from transport import keys
from transport.barrier import StartBarrier
from transport.bus import Bus, BusConfig
from transport.clock_host import ClockHost
from transport.messages import KnowledgeReply, MissionEnd
from transport.presence import DEFAULT_GRACE_S, Presence, participant_of
from transport.vclock import VirtualCoordinator

T = TypeVar("T")

__all__ = [
    "KNOWLEDGE_ROBOTS",
    "MissionOutcome",
    "ProgressFn",
    "StartFn",
    "run_mission",
    "run_mission_sync",
    "run_pinned",
]

log = logging.getLogger(__name__)

KNOWLEDGE_ROBOTS = 16
"""Robots whose end-of-mission knowledge has its std too (the lowest live ids, and the finder):
the maps knowledge.npz, the figures and the viewer show. The others send their mean only
(all the mapping RMSE needs; the std is half of a robot's work on a 100 x 100 grid)."""

ProgressFn = Callable[[float, dict[str, Any]], None]
"""Called now and then with (mission time, counters) for a progress bar."""
StartFn = Callable[[str, list[str]], None]
"""Called once the bus is open with (run id, the endpoints other parts connect to)."""

SIM_END_WAIT_S = 30.0
"""How long the simulator may take to finish once the coordinator has ended the mission."""
COLLECT_RETRY_S = 1.0
COLLECT_PATIENCE_S = DEFAULT_GRACE_S
"""A robot that does not answer at the end is asked again ``COLLECT_RETRY_S`` apart until the
collection has run this long (the grace an outage gets: a hub restart at the end lasted longer
than four tries a second apart, and the first robots asked were reported lost); after that,
each robot still to be asked gets one try."""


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
    outages: list[dict[str, float]] = field(default_factory=list)
    transport: dict[str, int] = field(default_factory=dict)
    """This process's frame-store counters (received, duplicates, malformed, foreign,
    out_of_window, oversize, over_budget, replayed, releases, held_frames, held_bytes)."""

    @property
    def status(self) -> str:
        """``complete`` when the referee ended the mission, else ``aborted``."""
        return "complete" if self.end is not None else "aborted"


async def run_mission(
    spec: MissionSpec,
    placement: Placement | int = 0,
    progress: ProgressFn | None = None,
    *,
    bus_config: BusConfig | None = None,
    timeout_s: float = 3600.0,
    join_timeout_s: float = 120.0,
    on_start: StartFn | None = None,
    parallel: bool = True,
    on_bus: Callable[[Bus], Any] | None = None,
) -> MissionOutcome:
    """Run one mission and return its outcome.

    Args:
        spec: what to run.
        placement: where the robots run (a :class:`Placement`), or a number of worker processes
            (0: all in this process).
        progress: called now and then with (virtual time, counters) for a progress bar.
        bus_config: override the bus (tests, ``swarm sim``); default: the placement's.
        timeout_s: wall-time limit for the whole mission.
        join_timeout_s: how long every robot may take to join before the start fails.
        on_start: called with the run id and the bus's endpoints once the bus is open.
        parallel: with a radio latency, let the clock run robots that cannot owe each other a
            frame at once (False: the same schedule one at a time - the reference; the result
            is the same either way).
        on_bus: called with the mission's bus once it is open, before anything of the mission
            runs there: a read-only follower (``swarm run --view``) subscribes from it.

    Raises:
        PartLost: a robot never joined (naming it), a worker died before its robots joined, or
            the mission did not end within ``timeout_s``.
        HubUnreachable: the bus could not connect.
    """
    t_wall0 = time.perf_counter()
    where = placement_for(placement) if isinstance(placement, int) else placement
    s = spec.scenario
    n = s.robots.count
    roster = frozenset({keys.SIM_ID, *range(n)})
    async with await Bus.open(bus_config or where.bus_config()) as bus:
        endpoints = list(bus.locators or bus.config.connect)
        if on_start is not None:
            on_start(spec.run, endpoints)
        if on_bus is not None:
            on_bus(bus)
        wall = spec.clock == "wall"
        host = ClockHost(
            bus, spec.run, spec.clock, speed=spec.speed,
            identity=getattr(bus.config, "identity", None) or "sim", roster=roster,
            grace_s=where.grace_s, barrier=wall,
        )  # fmt: skip
        sim = Simulator(
            s,
            spec.run,
            bus,
            host.participant(keys.SIM_ID, 0, SIM_STREAMS, publishes=(keys.END_STREAM,)),
            crashes=spec.faults.crash_times(),
            snapshot_times=spec.snapshot_times,
        )
        lost: dict[int, float] = {}

        def robot_died(pid: int, t: float) -> None:
            # Robots only: a lost simulator is the mission's end, not a lost robot.
            if pid >= 0 and sim.end is None:
                lost.setdefault(pid, t)
                sim.robot_lost(pid, t)

        coord = (
            None
            if wall
            else VirtualCoordinator(
                bus,
                spec.run,
                set(roster),
                grace_s=where.grace_s,
                on_death=robot_died,
                lookahead=spec.faults.lookahead(),
                parallel=parallel,
                owners=_owners(where, n, host.identity),
            )
        )
        barrier = StartBarrier(bus, spec.run, roster, spec.speed) if wall else None
        deaths = (
            Presence(
                bus,
                keys.alive_all(spec.run),
                grace_s=where.grace_s,
                on_gone=lambda k: robot_died(_pid_or_sim(k), sim.p.now()),
            )
            if wall
            else None
        )
        sim.serve()
        outages = OutageLog(bus, lambda: coord.now if coord is not None else sim.p.now())
        coord_stats: dict[str, Any] = {}
        reports: dict[int, Any] = {}
        knowledge: dict[int, KnowledgeReply] = {}
        try:
            await where.start(bus, host, spec)
            run = _Run(sim, host, coord, barrier, where)
            coord_stats, started = await run.until_end(timeout_s, join_timeout_s, progress)
            gone = set(coord_stats.get("dead", [])) | set(lost)
            alive_ids = [i for i in range(n) if i not in gone]
            finder = sim.end.robot if sim.end is not None else None
            with_std = {*alive_ids[:KNOWLEDGE_ROBOTS], *([finder] if finder is not None else [])}
            reports, knowledge = await _collect(sim, where.groups(alive_ids, n), with_std)
        finally:
            outages.close()
            frames, held = host.store.held()
            counters = {**host.stats, "held_frames": frames, "held_bytes": held}
            bus.put(keys.control(spec.run, "shutdown"), b"1")
            await host.close()
            if coord is not None:
                await coord.close()
            if barrier is not None:
                barrier.close()
            if deaths is not None:
                deaths.close()
            await where.close()
    dead = set(coord_stats.get("dead", [])) | set(lost) | (set(range(n)) - set(reports))
    return MissionOutcome(
        spec=spec,
        end=sim.end,
        simulator=sim,
        reports=reports,
        knowledge=knowledge,
        lost_robots=sorted(p for p in dead if p >= 0),
        coordinator=coord_stats,
        wall_time_s=time.perf_counter() - t_wall0,
        startup_s=started - t_wall0,
        snapshots=dict(sim.snapshots),
        placement=where.name,
        processes=where.processes,
        endpoints=endpoints,
        outages=outages.intervals,
        transport=counters,
    )


def _owners(where: Placement, n: int, runner_identity: str) -> dict[str, set[int]] | None:
    """Who may report for whom: the placement's robot hosts, and the runner for the referee."""
    owned = where.owners(n)
    if owned is None:
        return None
    return {**owned, runner_identity: owned.get(runner_identity, set()) | {keys.SIM_ID}}


def _pid_or_sim(key: str) -> int:
    pid = participant_of(key)
    return keys.SIM_ID if pid is None else pid


class _Run:
    """The coordinator (or the wall clock's start barrier) and the referee, from the robots'
    joining to the mission's end."""

    def __init__(
        self,
        sim: Simulator,
        host: ClockHost,
        coord: VirtualCoordinator | None,
        barrier: StartBarrier | None,
        where: Placement,
    ) -> None:
        self.sim, self.host, self.coord, self.barrier, self.where = sim, host, coord, barrier, where

    async def until_end(
        self, timeout_s: float, join_timeout_s: float, progress: ProgressFn | None
    ) -> tuple[dict[str, Any], float]:
        """Run until the end; ``(the coordinator's stats, when everyone had joined)``.

        Raises:
            PartLost: a robot never joined (or its worker died first), or the mission did not
                end within ``timeout_s``.
        """
        coord, sim = self.coord, self.sim
        coord_task = asyncio.ensure_future(coord.run()) if coord is not None else None
        sim_task = asyncio.ensure_future(sim.run())
        ticker = asyncio.ensure_future(_progress(progress, sim, coord)) if progress else None
        try:
            await self._joined(join_timeout_s)
            started = time.perf_counter()
            stats: dict[str, Any] = {}
            try:
                if coord_task is not None:
                    stats = await asyncio.wait_for(coord_task, timeout_s)
                    await asyncio.wait_for(sim_task, SIM_END_WAIT_S)
                else:
                    await asyncio.wait_for(sim_task, timeout_s)
                    await asyncio.sleep(0.2)  # let wall-clock robots see the MissionEnd
                    self.host.end_mission("ended")
            except TimeoutError:
                raise PartLost(
                    f"run {sim.run_id}: the mission did not end within {timeout_s:g} s of wall time"
                ) from None
            await self.where.join()
            return stats, started
        except BaseException:
            for task in (coord_task, sim_task):
                if task is not None:
                    task.cancel()
            if coord is not None:
                coord.stop("aborted")
            else:
                self.host.end_mission("aborted")
            raise
        finally:
            if ticker is not None:
                ticker.cancel()

    async def _joined(self, timeout_s: float) -> None:
        """Wait until every robot has joined, failing fast if the placement cannot deliver."""
        waiting = asyncio.ensure_future(
            self.coord.wait_started(timeout_s)
            if self.coord is not None
            else self.barrier.open(timeout_s)
        )
        try:
            while not waiting.done():
                failed = self.where.failed()
                if failed:
                    missing = (
                        self.coord.schedule.missing()
                        if self.coord is not None
                        else self.barrier.missing()
                    )
                    who = ", ".join(keys.participant_name(p) for p in missing) or "none"
                    raise PartLost(f"{failed} before its robots joined (missing: {who})")
                await asyncio.wait([waiting], timeout=0.2)
            waiting.result()
        except TimeoutError as exc:
            raise PartLost(f"the mission could not start: {exc}") from None
        finally:
            waiting.cancel()


class OutageLog:
    """The intervals in which this process's session lost its hub (a restart, a cut link).

    Polled every ``POLL_S``; each interval is ``{"t_s": mission time at its start,
    "wall_s": how long it lasted}`` (an outage still going at the end is closed then).
    """

    POLL_S = 0.1

    def __init__(self, bus: Bus, now: Callable[[], float]) -> None:
        self.intervals: list[dict[str, float]] = []
        self._bus, self._now = bus, now
        self._task = asyncio.ensure_future(self._watch())

    async def _watch(self) -> None:
        down: tuple[float, float] | None = None
        try:
            while True:
                up = self._bus.connected()
                if not up and down is None:
                    down = (float(self._now()), time.perf_counter())
                    log.warning("the hub is unreachable (mission time %.1f s)", down[0])
                elif up and down is not None:
                    self._close(down)
                    log.warning("the hub is back after %.1f s", self.intervals[-1]["wall_s"])
                    down = None
                await asyncio.sleep(self.POLL_S)
        except asyncio.CancelledError:
            if down is not None:
                self._close(down)
            raise

    def _close(self, down: tuple[float, float]) -> None:
        self.intervals.append({"t_s": down[0], "wall_s": time.perf_counter() - down[1]})

    def close(self) -> None:
        self._task.cancel()


async def _collect(
    sim: Simulator, groups: list[list[int]], with_std: set[int]
) -> tuple[dict[int, Any], dict[int, KnowledgeReply]]:
    """Every live robot's report and knowledge (its std too for ``with_std``), one robot at a
    time per hosting process.

    A robot answers on its process's event loop (a 100x100 GP prediction, ~0.2 s), so asking
    100 robots of one process at once made the last ones miss the query timeout. A robot that
    does not answer is asked again (an outage may be under way) within
    ``COLLECT_PATIENCE_S`` of the collection's start.
    """
    reports: dict[int, Any] = {}
    knowledge: dict[int, KnowledgeReply] = {}
    patience = time.monotonic() + COLLECT_PATIENCE_S

    async def ask(query: Callable[[int], Any], i: int) -> Any:
        while True:
            out = await query(i)
            if out is not None or time.monotonic() >= patience:
                return out
            await asyncio.sleep(COLLECT_RETRY_S)

    async def collect(ids: list[int]) -> None:
        for i in ids:
            rep = await ask(sim.query_report, i)
            if rep is not None:
                reports[i] = rep
            k = await ask(partial(sim.query_knowledge, std=i in with_std), i)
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
    return run_pinned(run_mission(spec, placement, **kw))


def run_pinned(coro: Coroutine[Any, Any, T]) -> T:
    """Run ``coro`` to completion with one BLAS thread in this process.

    The result is handed out of the event loop's main task rather than returned by it: on
    Python 3.11, ``asyncio.run`` formats its SIGINT handler, whose text holds the main task and
    so the task's result (a mission outcome with every robot's arrays: seconds at hundreds of
    robots) when it restores the handler.
    """
    pin_one_blas_thread()
    box: list[T] = []

    async def main() -> None:
        box.append(await coro)

    asyncio.run(main())
    return box[0]
