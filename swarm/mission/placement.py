"""Where a mission's robots run: one interface, three placements.

The runner (:func:`swarm.mission.run_mission`) opens the mission's bus, starts the coordinator
and the simulator, and leaves the robots to a :class:`Placement`:

- :class:`InProcess` — every robot an asyncio task of this process, on one embedded session;
- :class:`SpawnedWorkers` — ``P`` spawned worker processes (never fork: see ``notes/zenoh.md``),
  each hosting every ``P``-th robot (:func:`split_robots`) on a client session of a loopback
  hub;
- :class:`External` — the robots run elsewhere (``swarm agents`` on other machines); the runner
  only waits for them on the bus it was given;
- :class:`WorkersOnHub` — spawned workers as above, but on a hub that already runs (a test's
  ``swarm_hub``, a ``swarm hub``): the runner and the workers are all its clients.

A new placement (a cluster scheduler, containers) implements the four methods below; the runner
does not change. The placement never changes a result: the virtual clock makes a seeded mission
the same wherever its robots run.
"""

from __future__ import annotations

import asyncio
import logging
import multiprocessing as mp
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from typing import Any

from swarm.mission.spec import MissionSpec
from transport.bus import Bus, BusConfig
from transport.clock_host import ClockHost
from transport.presence import DEFAULT_GRACE_S

__all__ = [
    "External",
    "InProcess",
    "Placement",
    "SpawnedWorkers",
    "WorkersOnHub",
    "placement_for",
    "split_robots",
]

log = logging.getLogger(__name__)

ROBOT_EXIT_WAIT_S = 30.0
"""How long the runner waits for robots to wind down after the mission's end."""
WORKER_EXIT_WAIT_S = 10.0
"""How long a worker process may take to exit after the shutdown before it is terminated."""


def split_robots(n: int, processes: int) -> list[list[int]]:
    """The shares of ``range(n)`` for ``processes`` workers, dealt out in turn: robot ``i`` on
    worker ``i mod P``.

    The placement never changes a result, only the speed. With a radio latency the virtual
    clock runs robots of different workers at once (parallel virtual time), and a worker then
    idles when its own robots are not due while the others' are. Robots with neighbouring ids
    tend to be due at the same times (Alg. 1 fans the first headings out by id, so legs'
    lengths follow the id), so consecutive ids in one worker left it idle while the other
    worked: ``case2`` with 60 robots and latency 0.1 s over two workers took 14–16 s in
    contiguous shares and 10.4–11 s dealt out; other missions gained 0–12 %, none lost beyond
    the box's spread (docs/performance.md, Round 12). Without latency a host releases its own
    robots in a row (grants), which consecutive ids lengthen, but every release there waits for
    a decision either way (the same wall time, measured)."""
    processes = max(1, min(processes, n))
    return [list(range(k, n, processes)) for k in range(processes)]


class Placement(ABC):
    """Where the robots of one mission run.

    Life cycle, driven by the runner: :meth:`bus_config` (before the bus opens), :meth:`start`
    (after the coordinator and the simulator exist), :meth:`join` (after the mission's end),
    :meth:`close` (after the runner told every host to shut down).
    """

    name: str = "placement"
    grace_s: float = DEFAULT_GRACE_S
    """How long a part's liveliness token may be gone before it counts as dead: long enough to
    ride out a hub restart where a separate hub can restart; short where it cannot."""

    @property
    def processes(self) -> int:
        """Worker processes this placement starts (0: none; recorded in the result)."""
        return 0

    @abstractmethod
    def bus_config(self) -> BusConfig:
        """The bus the runner opens when the caller gives none."""

    def groups(self, ids: list[int], n: int) -> list[list[int]]:
        """``ids`` grouped by the process that hosts them.

        The runner asks one robot per group at a time for its knowledge (a robot answers on its
        process's event loop), the groups in parallel. Default: all in one group.
        """
        return [list(ids)] if ids else []

    @abstractmethod
    async def start(self, bus: Bus, host: ClockHost, spec: MissionSpec) -> None:
        """Start the robots (or let them join): ``bus`` and ``host`` are the runner's."""

    def failed(self) -> str | None:
        """Why the robots cannot join any more (a worker that exited), or None."""
        return None

    def owners(self, n: int) -> dict[str, set[int]] | None:
        """Which robots each host identity may report for, or None (anyone: no check).

        The coordinator refuses a clock report row for a robot its host's identity does not
        own, so one host cannot speak for another's robots.
        """
        return None

    async def join(self) -> None:  # noqa: B027 - optional hook
        """Wait for robots hosted by this process to finish after the end (re-raising a crash)."""

    async def close(self) -> None:  # noqa: B027 - optional hook
        """Release what :meth:`start` acquired (processes, tasks), after the shutdown."""


class InProcess(Placement):
    """Every robot an asyncio task of the runner's process, on its embedded session."""

    name = "in-process"
    grace_s = 0.0  # one process, no network: a token only goes with its robot

    def __init__(self) -> None:
        self._tasks: list[asyncio.Future] = []

    def bus_config(self) -> BusConfig:
        return BusConfig.embedded()

    async def start(self, bus: Bus, host: ClockHost, spec: MissionSpec) -> None:
        from swarm.mission.hosting import build_robots

        robots = build_robots(bus, host, spec, list(range(spec.scenario.robots.count)))
        self._tasks = [asyncio.ensure_future(r.run()) for r in robots]

    async def join(self) -> None:
        if not self._tasks:
            return
        await asyncio.wait_for(
            asyncio.gather(*self._tasks, return_exceptions=True), ROBOT_EXIT_WAIT_S
        )
        for t in self._tasks:
            if t.exception() is not None:
                raise t.exception()


class SpawnedWorkers(Placement):
    """Spawned worker processes on a loopback hub (the runner's session), each hosting every
    ``P``-th robot.

    Args:
        processes: how many workers (robots dealt out by :func:`split_robots`).
        hub: the runner's bus (default: router mode on a free loopback port, plain TCP);
            ``swarm run --tls`` passes one with the hub's certificate and access control.
        workers: instead of ``processes``: per worker, the robot ids it hosts and the keyword
            arguments of its :meth:`BusConfig.client` (``tls``, ``identity``,
            ``zenoh_config``); it connects to the hub's locators (only the ``tls/`` ones when
            it has TLS files).

    Raises:
        ValueError: no workers, a worker without robots, or a robot hosted twice.
    """

    name = "spawned-workers"
    grace_s = 2.0  # the hub is the runner's own session: no restart to ride out, only deaths

    def __init__(
        self,
        processes: int = 0,
        *,
        hub: BusConfig | None = None,
        workers: Sequence[tuple[Sequence[int], Mapping[str, Any]]] | None = None,
    ) -> None:
        if workers is None and processes < 1:
            raise ValueError(f"'processes' must be >= 1 (got {processes!r})")
        if workers is not None:
            if not workers:
                raise ValueError("SpawnedWorkers needs at least one worker")
            seen: set[int] = set()
            for ids, _ in workers:
                if not ids or seen & set(ids):
                    raise ValueError("every worker hosts robots, and no robot is hosted twice")
                seen |= set(ids)
        self._hub = hub
        self._workers = (
            None
            if workers is None
            else [(sorted(int(i) for i in ids), dict(kw)) for ids, kw in workers]
        )
        self._processes = len(self._workers) if self._workers is not None else int(processes)
        self._procs: list[Any] = []

    @property
    def processes(self) -> int:
        return self._processes

    def bus_config(self) -> BusConfig:
        return self._hub or BusConfig.hub(["tcp/127.0.0.1:0"])

    def _shares(self, n: int) -> list[tuple[list[int], dict[str, Any]]]:
        if self._workers is not None:
            return self._workers
        return [
            (ids, {"identity": f"agents-{k}"})
            for k, ids in enumerate(split_robots(n, self._processes))
        ]

    def groups(self, ids: list[int], n: int) -> list[list[int]]:
        wanted = set(ids)
        groups = [[i for i in share if i in wanted] for share, _ in self._shares(n)]
        return [g for g in groups if g]

    async def start(self, bus: Bus, host: ClockHost, spec: MissionSpec) -> None:
        from agents.blas import pin_one_blas_thread
        from swarm.mission.hosting import worker_main

        pin_one_blas_thread()  # the workers inherit the environment it sets
        ctx = mp.get_context("spawn")
        for ids, kw in self._shares(spec.scenario.robots.count):
            connect = [
                loc for loc in self._endpoints(bus) if not kw.get("tls") or loc.startswith("tls/")
            ]
            config = BusConfig.client(connect, **kw)
            proc = ctx.Process(
                target=worker_main,
                args=(config, spec.to_json(), ids, self.grace_s),
                daemon=True,
            )
            proc.start()
            self._procs.append(proc)

    def _endpoints(self, bus: Bus) -> list[str]:
        """Where the workers connect: the runner's hub session's locators."""
        return list(bus.locators)

    def owners(self, n: int) -> dict[str, set[int]] | None:
        shares = self._shares(n)
        if any(not kw.get("identity") for _, kw in shares):
            return None
        return {kw["identity"]: set(ids) for ids, kw in shares}

    def failed(self) -> str | None:
        dead = [(i, p.exitcode) for i, p in enumerate(self._procs) if p.exitcode is not None]
        if not dead:
            return None
        return ", ".join(f"worker {i} exited with status {code}" for i, code in dead)

    async def close(self) -> None:
        for proc in self._procs:
            await asyncio.to_thread(proc.join, WORKER_EXIT_WAIT_S)
            if proc.is_alive():
                log.warning("worker %s did not exit; terminating", proc.pid)
                proc.terminate()


class WorkersOnHub(SpawnedWorkers):
    """Spawned worker processes on a hub that already runs; the runner is a client of it too.

    Like :class:`SpawnedWorkers` (the same shares, one client session per worker), but
    nobody here listens: the runner's bus is ``BusConfig.client(endpoints)`` and every worker
    connects to ``endpoints``. The hub outlives the mission and may be shared by others (each
    run's keys live under its own run id).

    Args:
        endpoints: the hub's endpoint(s), e.g. ``"tcp/127.0.0.1:7447"``.
        processes: how many workers.
        grace_s: how long a part's token may be gone before it counts as dead (default: as
            for parts across machines, long enough to ride out a restart of the hub).

    Raises:
        ValueError: ``processes`` < 1.
        ConfigError: a malformed endpoint.
    """

    name = "workers-on-hub"
    grace_s = DEFAULT_GRACE_S

    def __init__(
        self, endpoints: str | Sequence[str], processes: int, *, grace_s: float | None = None
    ) -> None:
        super().__init__(processes)
        self._connect = [endpoints] if isinstance(endpoints, str) else list(endpoints)
        self._client = BusConfig.client(self._connect)  # checks the endpoints now
        if grace_s is not None:
            self.grace_s = float(grace_s)

    def bus_config(self) -> BusConfig:
        return self._client

    def _endpoints(self, bus: Bus) -> list[str]:
        return list(self._connect)


class External(Placement):
    """The robots run elsewhere (``swarm agents``); the runner waits for them to join."""

    name = "external"

    def __init__(
        self, bus_config: BusConfig, owners: Mapping[str, Sequence[int]] | None = None
    ) -> None:
        self._bus_config = bus_config
        self._owners = None if owners is None else {k: set(v) for k, v in owners.items()}

    def bus_config(self) -> BusConfig:
        return self._bus_config

    def owners(self, n: int) -> dict[str, set[int]] | None:
        return self._owners

    async def start(self, bus: Bus, host: ClockHost, spec: MissionSpec) -> None:
        return None


def placement_for(processes: int) -> Placement:
    """:class:`InProcess` for 0, else :class:`SpawnedWorkers` with ``processes`` workers."""
    if processes < 0:
        raise ValueError(f"'processes' must be >= 0 (got {processes!r})")
    return InProcess() if processes == 0 else SpawnedWorkers(processes)
