"""Run one mission: the simulator, the clock coordinator and the robots, in one or many processes.

Default: every robot is an asyncio task in this process on one embedded Zenoh session, on the
virtual clock. With ``processes=P`` this process opens a hub session (router mode, loopback, a
free port) hosting the coordinator and the simulator, and spawns P workers (multiprocessing
"spawn", never fork: see notes on Zenoh) each hosting a contiguous share of the robots on one
client session. The result does not depend on P.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import multiprocessing as mp
import os
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

from agents.brain.policy import ArenaSpec, MotionSpec, Policy
from agents.policies import make_policy
from agents.robot import ROBOT_STREAMS, Robot, RobotConfig
from scenarios.schema import Scenario
from scenarios.simulator import SIM_STREAMS, Simulator
from transport import keys
from transport.bus import Bus, BusConfig
from transport.clock import ClockHost
from transport.faults import FaultConfig
from transport.messages import KnowledgeReply, MissionEnd
from transport.vclock import VirtualCoordinator

__all__ = [
    "MissionOutcome",
    "MissionSpec",
    "host_groups",
    "host_robots",
    "robot_config",
    "robot_policy",
    "run_mission",
    "run_mission_sync",
    "split_robots",
]

log = logging.getLogger(__name__)

ClockMode = Literal["virtual", "wall"]


@dataclass(frozen=True)
class MissionSpec:
    """Everything needed to run one mission; plain data, sent as JSON to worker processes.

    Attributes:
        scenario: the validated scenario (overrides already applied).
        run: the run id; unique per mission so that concurrent missions never hear each other.
        clock: ``virtual`` (deterministic) or ``wall`` (real time, scaled by ``speed``).
        speed: wall-clock speed-up factor.
        faults: the radio fault model (scenario ``[faults]`` merged with ``--fault`` flags).
        snapshot_times: virtual times (s) at which the simulator records every robot's knowledge
            (``MissionOutcome.snapshots``); they change nothing in the mission.
    """

    scenario: Scenario
    run: str
    clock: ClockMode = "virtual"
    speed: float = 1.0
    faults: FaultConfig = field(default_factory=FaultConfig)
    snapshot_times: tuple[float, ...] = ()

    @staticmethod
    def new_run_id(scenario: Scenario) -> str:
        return f"{scenario.name[:24]}-{scenario.seed}-{uuid.uuid4().hex[:10]}".replace(".", "_")

    def to_json(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario.model_dump(mode="json"),
            "run": self.run,
            "clock": self.clock,
            "speed": self.speed,
            "faults": self.faults.model_dump(mode="json"),
            "snapshot_times": list(self.snapshot_times),
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> MissionSpec:
        return cls(
            scenario=Scenario.model_validate(data["scenario"]),
            run=data["run"],
            clock=data["clock"],
            speed=float(data["speed"]),
            faults=FaultConfig.model_validate(data["faults"]),
            snapshot_times=tuple(float(t) for t in data.get("snapshot_times", ())),
        )


@dataclass
class MissionOutcome:
    """What a mission produced: the end, the referee's tracks, the robots' reports and models."""

    spec: MissionSpec
    end: MissionEnd | None
    simulator: Simulator
    reports: dict[int, dict[str, Any]]
    knowledge: dict[int, KnowledgeReply]
    lost_robots: list[int]
    coordinator: dict[str, Any]
    wall_time_s: float
    startup_s: float
    snapshots: dict[float, dict[int, KnowledgeReply]] = field(default_factory=dict)


def robot_config(spec: MissionSpec, robot: int) -> RobotConfig:
    """The plain values robot ``robot`` is configured with, taken from the scenario."""
    s = spec.scenario
    return RobotConfig(
        run=spec.run,
        robot=robot,
        n_robots=s.robots.count,
        start=tuple(s.robots.start),
        arena=ArenaSpec(tuple(tuple(b) for b in s.arena.bounds)),
        motion=MotionSpec(
            speed_mps=s.robots.speed,
            sample_rate_hz=s.robots.sample_rate,
            spread_deg=s.robots.spread_deg,
            epsilon_m=s.mission.epsilon,
        ),
        first_horizon_s=s.mission.first_horizon,
        horizon_s=s.mission.horizon,
        decision_time_s=s.mission.decision_time_s,
        seed=s.seed,
        faults=spec.faults,
        crash_at_s=spec.faults.crash_times().get(robot),
    )


def host_groups(ids: list[int], n: int, processes: int) -> list[list[int]]:
    """``ids`` grouped by the process that hosts them (all in one group in-process or with
    external robots, whose placement the runner does not know)."""
    if processes <= 0:
        return [list(ids)] if ids else []
    wanted = set(ids)
    groups = [[i for i in part if i in wanted] for part in split_robots(n, processes)]
    return [g for g in groups if g]


def split_robots(n: int, processes: int) -> list[list[int]]:
    """Contiguous shares of ``range(n)`` for ``processes`` workers (consecutive ids together)."""
    processes = max(1, min(processes, n))
    base, extra = divmod(n, processes)
    shares, start = [], 0
    for i in range(processes):
        size = base + (1 if i < extra else 0)
        shares.append(list(range(start, start + size)))
        start += size
    return shares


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
        alpha=s.policy.alpha,
        n_max=s.policy.n_max,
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
    """Host robots ``ids`` on ``bus`` until the runner's shutdown (used by workers)."""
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
        await asyncio.wait_for(shutdown, timeout=600.0)
    await host.close()


def _worker_main(connect: list[str], spec_json: dict[str, Any], ids: list[int]) -> None:
    """Entry point of a spawned worker process hosting a share of the robots."""
    from threadpoolctl import threadpool_limits

    logging.basicConfig(level=logging.WARNING)
    spec = MissionSpec.from_json(spec_json)

    async def main() -> None:
        async with await Bus.open(BusConfig.client(connect)) as bus:
            await host_robots(bus, spec, ids)

    with threadpool_limits(1):
        asyncio.run(main())


ProgressFn = Callable[[float, dict[str, Any]], None]


async def run_mission(
    spec: MissionSpec,
    processes: int = 0,
    progress: ProgressFn | None = None,
    *,
    bus_config: BusConfig | None = None,
    external: bool = False,
    timeout_s: float = 3600.0,
) -> MissionOutcome:
    """Run one mission and return its outcome.

    Args:
        spec: what to run.
        processes: 0 = all robots in this process; P >= 1 = P spawned worker processes.
        progress: called now and then with (virtual time, counters) for a progress bar.
        bus_config: override the bus (tests); default embedded, or a loopback hub with workers.
        external: the robots run elsewhere (``swarm agents`` on other machines); wait for them.
        timeout_s: wall-time limit for the whole mission.
    """
    t_wall0 = time.perf_counter()
    s = spec.scenario
    n = s.robots.count
    if bus_config is None:
        bus_config = BusConfig.hub(["tcp/127.0.0.1:0"]) if processes > 0 else BusConfig.embedded()
    procs: list[Any] = []
    async with await Bus.open(bus_config) as bus:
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
        local_tasks: list[asyncio.Future] = []
        if processes > 0:
            ctx = mp.get_context("spawn")
            os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
            os.environ.setdefault("OMP_NUM_THREADS", "1")
            os.environ.setdefault("MKL_NUM_THREADS", "1")
            for ids in split_robots(n, processes):
                proc = ctx.Process(
                    target=_worker_main, args=(bus.locators, spec.to_json(), ids), daemon=True
                )
                proc.start()
                procs.append(proc)
        elif not external:
            robots = build_robots(bus, host, spec, list(range(n)))
            local_tasks = [asyncio.ensure_future(r.run()) for r in robots]
        coord_task = asyncio.ensure_future(coord.run()) if coord is not None else None
        sim_task = asyncio.ensure_future(sim.run())
        startup_s = time.perf_counter() - t_wall0
        ticker = asyncio.ensure_future(_progress(progress, sim, coord)) if progress else None
        coord_stats: dict[str, Any] = {}
        try:
            if coord_task is not None:
                coord_stats = await asyncio.wait_for(coord_task, timeout_s)
                await asyncio.wait_for(sim_task, 30.0)
            else:
                await asyncio.wait_for(sim_task, timeout_s)
                await asyncio.sleep(0.2)  # let wall-clock robots see the MissionEnd
                host.end_mission("ended")
            if local_tasks:
                await asyncio.wait_for(asyncio.gather(*local_tasks, return_exceptions=True), 30.0)
                for t in local_tasks:
                    if t.exception() is not None:
                        raise t.exception()
        finally:
            if ticker is not None:
                ticker.cancel()
        gone = set(coord_stats.get("dead", [])) | set(lost)
        alive_ids = [i for i in range(n) if i not in gone]
        reports: dict[int, dict[str, Any]] = {}
        knowledge: dict[int, KnowledgeReply] = {}

        async def collect(ids: list[int]) -> None:
            # One robot at a time per hosting process: a robot answers on its process's event
            # loop (a 100x100 GP prediction, ~0.2 s), so asking 100 robots of one process at
            # once made the last ones miss the query timeout.
            for i in ids:
                rep = await sim.query_report(i)
                if rep is not None:
                    reports[i] = rep
                k = await sim.query_knowledge(i)
                if k is not None:
                    knowledge[i] = k

        await asyncio.gather(*(collect(g) for g in host_groups(alive_ids, n, processes)))
        bus.put(keys.control(spec.run, "shutdown"), b"1")
        await host.close()
        if coord is not None:
            await coord.close()
    for proc in procs:
        await asyncio.to_thread(proc.join, 10.0)
        if proc.is_alive():
            log.warning("worker %s did not exit; terminating", proc.pid)
            proc.terminate()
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
        startup_s=startup_s,
        snapshots=dict(sim.snapshots),
    )


async def _progress(fn: ProgressFn, sim: Simulator, coord: VirtualCoordinator | None) -> None:
    while True:
        await asyncio.sleep(0.1)
        t = coord.schedule.t if coord is not None else sim.p.now()
        events = coord.schedule.events if coord is not None else 0
        fn(float(t), {"events": events, "legs": sim.stats["legs"]})


def run_mission_sync(spec: MissionSpec, processes: int = 0, **kw: Any) -> MissionOutcome:
    """:func:`run_mission` from synchronous code, with one BLAS thread in this process."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        return asyncio.run(run_mission(spec, processes, **kw))
