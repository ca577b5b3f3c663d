"""The simulator service: serves the signal field and referees the mission.

- Serves ``sim/field``: ``FieldQuery{points} -> FieldReading{values}`` with measurement noise
  drawn from ``keyed_rng(seed, "noise", robot, sample_index)``, so the noise of a sample does not
  depend on the order of queries.
- Referees from every robot's ``Leg`` (counted stream ``sim/leg``, delivered through the clock's
  cut): computes in closed form the first time any leg comes within epsilon of the global source
  and ends the mission then (``MissionEnd{reason: found}``), or at ``t_max`` (``timeout``).
- Collects the metrics at the end: each robot's knowledge on a grid (mapping RMSE against the
  truth) and its counters.
- Optionally takes knowledge snapshots at given virtual times (``snapshot_times``): holding its
  release at time t, it asks every live robot for its GP on the grid, so with the virtual clock
  the snapshot is the robots' state at t exactly (every robot has made its decisions before t
  and none at or after t; the referee acts first at ties). Asking changes no robot's state.

It is a clock participant (id -1, priority 0): at equal virtual times it acts before any robot.
"""

from __future__ import annotations

import heapq
import logging
import math
from dataclasses import dataclass, field

import numpy as np

from scenarios.fields import GaussianMixtureField
from scenarios.schema import Scenario
from transport import keys
from transport.bus import Bus
from transport.clock import MissionOver, Participant
from transport.codec import Codec
from transport.errors import DecodeError
from transport.geometry import Segment, Track
from transport.messages import (
    FieldQuery,
    FieldReading,
    KnowledgeQuery,
    KnowledgeReply,
    Leg,
    MissionEnd,
    RobotReport,
)
from transport.rng import keyed_rng

__all__ = ["LEG_STREAM", "SIM_STREAMS", "RobotTrack", "Simulator", "first_hit_time"]

log = logging.getLogger(__name__)

LEG_STREAM, END_STREAM = keys.LEG_STREAM, keys.END_STREAM
SIM_STREAMS = (LEG_STREAM,)
"""The counted streams the referee's clock participant subscribes to."""


def first_hit_time(
    a: np.ndarray, b: np.ndarray, t0: float, t1: float, source: np.ndarray, eps: float
) -> float | None:
    """The first time in ``[t0, t1]`` a robot moving from ``a`` to ``b`` is within ``eps`` of
    ``source``, or None.

    Closed form: with ``p(u) = a + u (b - a)``, solve ``|p(u) - s|^2 = eps^2`` for the smaller
    root ``u`` in [0, 1].
    """
    a = np.asarray(a, dtype=float)
    d = np.asarray(b, dtype=float) - a
    w = a - np.asarray(source, dtype=float)
    c = float(w @ w) - eps * eps
    if c <= 0.0:
        return t0
    A = float(d @ d)
    if A == 0.0 or t1 <= t0:
        return None
    B = 2.0 * float(w @ d)
    disc = B * B - 4.0 * A * c
    if disc < 0.0:
        return None
    u = (-B - math.sqrt(disc)) / (2.0 * A)
    if 0.0 <= u <= 1.0:
        return t0 + u * (t1 - t0)
    return None


@dataclass
class RobotTrack:
    """What the referee knows of one robot: the legs it announced, and when it died (if it did).

    ``legs`` holds every announced leg as published (``legs.csv``); a crash or a death cuts what
    counts as driven (:meth:`Simulator.legs_travelled`, :meth:`Simulator.distance_m`).
    """

    legs: Track = field(default_factory=Track)
    death_t: float | None = None
    earliest_hit: float = 0.0  # the robot cannot come within epsilon of the source before this


class Simulator:
    """Field server and referee of one mission.

    Args:
        scenario: the (validated) scenario; ground truth lives here.
        run: run id.
        bus: this process's bus.
        participant: the simulator's clock participant (pid ``keys.SIM_ID``, streams
            ``sim/leg``).
        crashes: scheduled crash times by robot (the runner's ``--fault crash=``): legs are
            truncated there for distance metrics.
        snapshot_times: virtual times (s) at which to take knowledge snapshots; those at or
            after the mission's end are not taken.
        snapshot_grid: nodes per side of the snapshots' knowledge grid.
    """

    def __init__(
        self,
        scenario: Scenario,
        run: str,
        bus: Bus,
        participant: Participant,
        crashes: dict[int, float] | None = None,
        snapshot_times: tuple[float, ...] = (),
        snapshot_grid: int = 100,
    ) -> None:
        self.scenario = scenario
        self.run_id = run
        self.bus = bus
        self.p = participant
        self.field = GaussianMixtureField.from_scenario(scenario)
        self.source, self.source_value = self.field.global_source()
        self.codec = Codec(scenario.arena.bounds, compact=True)
        self.seed = scenario.seed
        self.noise_std = float(scenario.field.noise_std)
        self.eps = float(scenario.mission.epsilon)
        self.t_max = float(scenario.mission.t_max)
        self.speed = float(scenario.robots.speed)
        self.tracks: dict[int, RobotTrack] = {}
        self.crashes = dict(crashes or {})
        self.t_hit = math.inf
        self.hit_robot: int | None = None
        self.end: MissionEnd | None = None
        self.stats = {"field_queries": 0, "samples_served": 0, "malformed": 0, "legs": 0}
        self.snapshot_times = sorted({float(t) for t in snapshot_times if t >= 0.0})
        self.snapshot_grid = int(snapshot_grid)
        self.snapshots: dict[float, dict[int, KnowledgeReply]] = {}
        self._truth_grids: dict[tuple[int, int], np.ndarray] = {}
        # Every robot's earliest possible hit (:meth:`horizon`), kept as a heap of
        # (bound, robot) pruned lazily: an entry counts while it is its robot's current bound
        # and the robot is alive and stops after it. Filled at the first horizon.
        self._bound_of: dict[int, float] = {}
        self._bounds: list[tuple[float, int]] = []
        self._bounds_filed = False

    # -- the field ---------------------------------------------------------------------------

    def serve(self) -> None:
        """Declare the field queryable."""
        self.bus.serve(keys.field(self.run_id), self._on_field)

    def sense(self, robot: int, points: np.ndarray, first_index: int) -> np.ndarray:
        """Noisy readings at ``points`` for ``robot``'s samples ``first_index, ...``."""
        values = self.field.value(points)
        if self.noise_std > 0.0:
            noise = np.array(
                [
                    keyed_rng(self.seed, "noise", robot, first_index + i).standard_normal()
                    for i in range(len(points))
                ]
            )
            values = values + self.noise_std * noise
        return values

    async def _on_field(self, _key: str, payload: bytes) -> bytes:
        q = self.codec.decode(payload, FieldQuery)
        if isinstance(q, DecodeError):
            self.stats["malformed"] += 1
            raise ValueError(f"bad field query: {q.reason}")
        self.stats["field_queries"] += 1
        self.stats["samples_served"] += len(q.points)
        values = self.sense(q.sender, np.asarray(q.points), q.first_sample_index)
        reply = FieldReading(
            run=self.run_id, sender=keys.SIM_ID, seq=q.seq, t=q.t, values=values, query_seq=q.seq
        )
        return self.codec.encode(reply)

    # -- the referee -------------------------------------------------------------------------

    def _ingest_legs(self) -> None:
        for env in self.p.take(LEG_STREAM):
            leg = self.codec.decode(env.payload, Leg)
            if isinstance(leg, DecodeError) or leg.sender != env.sender or leg.sender < 0:
                self.stats["malformed"] += 1
                continue
            self.stats["legs"] += 1
            track = self.tracks.setdefault(leg.sender, RobotTrack())
            seg = track.legs.append(
                Segment(leg.t_start, leg.t_end, np.asarray(leg.start), np.asarray(leg.end))
            )
            crash = self.crashes.get(leg.sender)
            if crash is not None and crash < seg.t1:
                if crash <= seg.t0:
                    continue
                seg = seg.truncate(crash)  # the robot dies mid-leg: only what it drove counts
            hit = first_hit_time(seg.start, seg.end, seg.t0, seg.t1, self.source, self.eps)
            # After this leg the robot drives at speed V from its end: it cannot reach the
            # source's epsilon-disc sooner than the straight line allows.
            track.earliest_hit = hit if hit is not None else seg.t1 + self._reach_s(seg.end)
            self._file_bound(leg.sender, track.earliest_hit)
            if hit is not None and (hit, leg.sender) < (self.t_hit, self.hit_robot or 0):
                self.t_hit, self.hit_robot = hit, leg.sender

    def robot_lost(self, robot: int, t: float) -> None:
        """Record that ``robot`` died, noticed (liveliness gone) at virtual time ``t``.

        A scheduled crash is exact: the robot died at its crash time, whenever the notice came
        (``t`` is later). An unscheduled death (a killed process) is known only as ``t``.
        """
        track = self.tracks.setdefault(robot, RobotTrack())
        if track.death_t is None:
            track.death_t = min(t, self.crashes.get(robot, math.inf))

    def horizon(self, pending: list[float]) -> float:
        """The earliest time the referee could end the mission or take a snapshot: robots
        drive at speed V, so none can reach the source before the straight-line bound from
        where its last leg ends (its first hit, if that leg has one), and none after it stops
        (a scheduled crash, a death). The clock may run robots in parallel up to here
        (lookahead).

        Amortised O(log robots) a call: a heap of the robots' bounds, filed as legs come in
        (a loop over every robot at every wake-up made the referee O(robots) a leg time).
        """
        bound = min(self.t_hit, self.t_max, pending[0] if pending else math.inf)
        if not self._bounds_filed:
            self._file_start_bounds()
        heap, lost = self._bounds, self.p.lost
        while heap:
            b, robot = heap[0]
            if b != self._bound_of[robot] or robot in lost or b >= self.stop_time(robot):
                heapq.heappop(heap)  # stale, or a robot that stops before it could hit
                continue
            return min(bound, b)
        return bound

    def _file_start_bounds(self) -> None:
        """File the bound of every robot without a leg yet: from its start position."""
        self._bounds_filed = True
        robots = self.scenario.robots
        for robot in range(robots.count):
            track = self.tracks.get(robot)
            if track is not None and track.legs:
                b = track.earliest_hit
            else:
                b = self._reach_s(np.asarray(robots.start_of(robot), dtype=float))
            self._file_bound(robot, b)

    def _reach_s(self, point: np.ndarray) -> float:
        """The least time a robot at ``point`` needs to come within epsilon of the source."""
        return max(0.0, float(np.linalg.norm(point - self.source)) - self.eps) / self.speed

    def _file_bound(self, robot: int, bound: float) -> None:
        if not self._bounds_filed:
            return  # the first horizon files every robot's bound
        if self._bound_of.get(robot) != bound:
            self._bound_of[robot] = bound
            heapq.heappush(self._bounds, (bound, robot))

    async def run(self) -> MissionEnd:
        """Referee until the mission ends; publishes and returns the MissionEnd."""
        await self.p.start()
        pending = list(self.snapshot_times)
        try:
            while True:
                due = min(self.t_hit, self.t_max, pending[0] if pending else math.inf)
                self.p.horizon = max(self.horizon(pending), self.p.now())
                await self.p.sleep_until(max(due, self.p.now()), wake_on=(LEG_STREAM,))
                self._ingest_legs()
                due = min(self.t_hit, self.t_max)
                if self.p.now() >= due:
                    break
                while pending and self.p.now() >= pending[0]:
                    await self._snapshot(pending.pop(0))
            found = self.t_hit <= self.t_max
            t_end = self.t_hit if found else self.t_max
            self.end = MissionEnd(
                run=self.run_id,
                sender=keys.SIM_ID,
                seq=0,
                t=t_end,
                reason="found" if found else "timeout",
                t_end=t_end,
                robot=self.hit_robot if found else None,
                source=tuple(self.source),
            )
            self.p.publish(END_STREAM, self.codec.encode(self.end))
        except MissionOver:
            pass
        finally:
            await self.p.finish()
        return self.end

    async def _snapshot(self, t: float) -> None:
        """Every live robot's knowledge now (see the module docstring)."""
        robots = [
            i
            for i in range(self.scenario.robots.count)
            if i not in self.p.lost
            and self.tracks.get(i, RobotTrack()).death_t is None
            and self.crashes.get(i, math.inf) > t
        ]
        # One robot at a time: robots of one process answer on one event loop (~0.2 s each),
        # so asking them all at once made the last ones miss the timeout. The virtual clock is
        # held meanwhile, so the wait changes nothing in the mission.
        taken: dict[int, KnowledgeReply] = {}
        for i in robots:
            k = await self.query_knowledge(i, self.snapshot_grid, timeout_s=10.0)
            if k is not None:
                taken[i] = k
            else:
                log.warning("snapshot at t = %g s: robot %d did not answer", t, i)
        self.snapshots[t] = taken

    # -- metrics -----------------------------------------------------------------------------

    def stop_time(self, robot: int) -> float:
        """When ``robot`` stopped moving: its scheduled crash or its death, else infinity."""
        track = self.tracks.get(robot)
        death = track.death_t if track is not None and track.death_t is not None else math.inf
        return min(death, self.crashes.get(robot, math.inf))

    def legs_travelled(self, robot: int) -> list[Segment]:
        """The robot's legs as travelled: a leg under way at its crash or death ends there, and
        legs it published but never started are dropped (for figures; legs.csv keeps all)."""
        track = self.tracks.get(robot)
        return track.legs.until(self.stop_time(robot)) if track is not None else []

    def distance_m(self, robot: int, t_end: float) -> float:
        """Distance ``robot`` travelled up to ``t_end`` (and its death or scheduled crash)."""
        track = self.tracks.get(robot)
        return track.legs.length(min(t_end, self.stop_time(robot))) if track is not None else 0.0

    async def query_knowledge(
        self, robot: int, n: int = 100, timeout_s: float = 10.0, std: bool = True
    ):
        """The robot's GP mean (and ``std``) on an n x n grid, or None if it does not answer."""
        q = KnowledgeQuery(
            run=self.run_id,
            sender=keys.SIM_ID,
            seq=robot,
            t=self.p.now(),
            bounds=self.scenario.arena.bounds,
            nx=n,
            ny=n,
            std=std,
        )
        replies = await self.bus.query(
            keys.knowledge(self.run_id, robot), self.codec.encode(q), timeout_s=timeout_s
        )
        for r in replies:
            if r.ok:
                k = self.codec.decode(r.payload, KnowledgeReply)
                if not isinstance(k, DecodeError):
                    return k
        return None

    async def query_report(self, robot: int, timeout_s: float = 10.0) -> RobotReport | None:
        """The robot's end-of-mission report, or None if it does not answer (or answers junk,
        or another robot's report)."""
        replies = await self.bus.query(keys.report(self.run_id, robot), b"", timeout_s=timeout_s)
        for r in replies:
            if r.ok:
                rep = self.codec.decode(r.payload, RobotReport)
                if not isinstance(rep, DecodeError) and rep.sender == robot:
                    return rep
        return None

    def mapping_rmse(self, reply: KnowledgeReply) -> float:
        """RMSE of a robot's GP mean against the noise-free field on the reply's grid.

        The field on a grid is computed once per grid shape: every robot's map, and every
        snapshot's, is scored against the same values (one field evaluation per shape instead
        of one per robot and snapshot).
        """
        shape = tuple(reply.mean.shape)
        truth = self._truth_grids.get(shape)
        if truth is None:
            ny, nx = shape
            truth = self._truth_grids[shape] = self.field.grid(nx, ny).values
        return float(np.sqrt(np.mean((np.asarray(reply.mean) - truth) ** 2)))
