"""The robot: the asyncio runtime around a pure policy.

One ``Robot`` per robot, as a task on its process's bus and clock host. The loop is the design's:

```
join: liveliness token, register with the clock
first decision (Alg. 1)
loop:
    broadcast Plan{position, next waypoint, observations of the last leg}   (radio, faults apply)
    publish Leg{start, end, t_start, t_end}                                  (sim plane, no faults)
    await clock.sleep_until(arrival)
    sense: one FieldQuery for the sample points of the leg (sample_rate along the path)
    drain the inbox: add peers' observations, update each peer's planned segment
    stop if the mission has ended
    decide the next waypoint with the policy
```

This is the only asyncio module in ``agents``. It never sees ground truth: it senses through the
simulator's queryable and is configured with plain values.
"""

from __future__ import annotations

import logging
import math
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agents.blas import pin_one_blas_thread
from agents.brain.gp import GaussianProcess
from agents.brain.knowledge import fit_knowledge_model, knowledge_grid, policy_knowledge_model
from agents.brain.policy import DecisionState, Policy
from agents.config import RobotConfig
from agents.observations import ObservationLog, ObservationStore
from agents.rowlog import RowLog
from transport import keys
from transport.bus import Bus
from transport.clock import MissionOver, Participant
from transport.codec import Codec
from transport.errors import DecodeError
from transport.faults import CAUSES, FaultConfig, FaultInjector
from transport.geometry import Segment, Track, leg_samples
from transport.messages import (
    EVENT_COLUMNS,
    MAX_DECISION_ROWS,  # decision-log rows a robot keeps (decisions.csv)
    MAX_EVENTS,  # message-log rows a robot keeps (messages.csv)
    FieldQuery,
    FieldReading,
    KnowledgeQuery,
    KnowledgeReply,
    Leg,
    MissionEnd,
    Plan,
    RobotReport,
)

__all__ = ["RADIO", "ROBOT_PUBLISHES", "ROBOT_STREAMS", "Robot", "RobotStats"]

log = logging.getLogger(__name__)

PLAN_CACHE = 8192
"""Decoded radio Plans a process keeps for its other robots (the most recent ones)."""
FIELD_TRIES = 240
FIELD_RETRY_S = 0.5
"""On the virtual clock a field query the simulator did not answer is sent again, every half
second for up to two minutes (a hub restart is an outage, not a lost reading)."""
FIELD_WALL_FLOOR_S = 1.0
"""On the wall clock a reading is waited for (and asked for again, ``FIELD_RETRY_S`` apart,
while nobody answers) for ``field_timeout_s`` of mission time, but at least this long in real
time (a round trip through a busy hub): a query caught in a hub restart can go unanswered until
Zenoh's own timeout, and at 20x speed ten real seconds are 200 s of mission during which the
robot would stand still."""
RADIO, LEG, END = keys.RADIO_STREAM, keys.LEG_STREAM, keys.END_STREAM
ROBOT_STREAMS = (RADIO, END)
"""The counted streams a robot's clock participant subscribes to."""
ROBOT_PUBLISHES = (RADIO, LEG)
"""The counted streams a robot sends on."""
MIN_LEG_M = 1e-6  # a shorter leg is a stay: the robot holds position for one sample period


_PlanEntry = tuple[Plan, tuple[int, int], tuple[float, float, float]]
"""A decoded Plan in the process's cache, with its header: ``(plan, (sender, seq), (t, x, y))``."""


@dataclass
class _PeerPlan:
    start: np.ndarray
    end: np.ndarray
    t_arrival: float
    seq: int


@dataclass
class RobotStats:
    """Counters a robot reports at the end of a mission (served on ``robot/<id>/report``)."""

    decisions: int = 0
    distance_m: float = 0.0
    radio_sent: int = 0
    radio_bytes_sent: int = 0
    observations_sent: int = 0
    received: int = 0
    delivered: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    malformed: int = 0
    aoi_sum_s: float = 0.0
    aoi_max_s: float = 0.0
    decision_ms: list[float] = field(default_factory=list)
    events: RowLog = field(  # rows of RobotReport.events
        default_factory=lambda: RowLog(len(EVENT_COLUMNS), MAX_EVENTS)
    )
    crashed: bool = False
    field_errors: int = 0
    gain_sum: float = 0.0  # knowledge-gain term g of the chosen waypoints (decisions after Alg. 1)
    gain_count: int = 0
    decision_log: list[tuple[float, ...]] = field(default_factory=list)  # DECISION_COLUMNS rows


class Robot:
    """One robot's runtime.

    Args:
        config: plain configuration values.
        policy: the search policy (pure, synchronous).
        participant: this robot's clock participant (streams ``radio`` and ``sim/end``).
        bus: the process's bus (for the field query and the queryables).
    """

    def __init__(
        self, config: RobotConfig, policy: Policy, participant: Participant, bus: Bus
    ) -> None:
        self.cfg = config
        self.policy = policy
        self.p = participant
        self.bus = bus
        self.codec = Codec(config.arena.bounds, compact=True)
        self.faults = FaultInjector(config.faults or FaultConfig(), config.seed, config.robot)
        self.stats = RobotStats()
        self.position = np.asarray(config.start, dtype=float)
        # One store of observations per process and run, shared by the process's robots.
        store = bus.local.setdefault(("observation-store", config.run), ObservationStore())
        self._obs = ObservationLog(store=store)
        self.track = Track()  # the legs driven and the one under way
        self._peers: dict[int, _PeerPlan] = {}
        self._pending: list[tuple[float, int, int, Plan]] = []
        self._samples = 0
        self._query_seq = 0
        self._plan_seq = 0
        self.ended: MissionEnd | None = None
        self._knowledge_cache: tuple[tuple[int, float, float], Any] | None = None

    # -- knowledge and report queryables --------------------------------------------------

    def serve(self) -> None:
        """Declare the knowledge and report queryables of this robot."""
        self.bus.serve(keys.knowledge(self.cfg.run, self.cfg.robot), self._on_knowledge)
        self.bus.serve(keys.report(self.cfg.run, self.cfg.robot), self._on_report)

    def knowledge_model(self) -> GaussianProcess | None:
        """The robot's GP of the signal: the policy's own, or one fitted to the robot's data."""
        own = policy_knowledge_model(self.policy)
        if own is not None:
            return own
        X, y, _ = self._data()
        # The thinning keeps points near the robot, so the model depends on where it is too.
        key = (len(y), float(self.position[0]), float(self.position[1]))
        if self._knowledge_cache is not None and self._knowledge_cache[0] == key:
            return self._knowledge_cache[1]
        cfg = self.cfg
        model = fit_knowledge_model(X, y, self.position, cfg.arena, cfg.motion, cfg.horizon_s)
        self._knowledge_cache = (key, model)
        return model

    async def _on_knowledge(self, _key: str, payload: bytes) -> bytes:
        q = self.codec.decode(payload, KnowledgeQuery)
        if isinstance(q, DecodeError):
            raise ValueError(f"bad knowledge query: {q.reason}")
        mean, std = knowledge_grid(self.knowledge_model(), q.bounds, q.nx, q.ny, q.std)
        reply = KnowledgeReply(
            run=self.cfg.run,
            sender=self.cfg.robot,
            seq=0,
            t=self.p.now(),
            mean=mean,
            std=std,
            n_obs=len(self._obs),
            decisions=self.stats.decisions,
        )
        return self.codec.encode(reply)

    async def _on_report(self, _key: str, _payload: bytes) -> bytes:
        return self.codec.encode(self.report())

    def report(self) -> RobotReport:
        """This robot's counters and message log (served on ``robot/<id>/report``)."""
        s = self.stats
        plans = [(k, *v.start.tolist(), *v.end.tolist()) for k, v in sorted(self._peers.items())]
        counters = {k: getattr(s, k) for k in RobotReport.model_fields if hasattr(s, k)}
        counters["events"] = s.events.array()
        return RobotReport(
            run=self.cfg.run,
            sender=self.cfg.robot,
            seq=0,
            t=self.p.now(),
            **counters,
            knowledge_gain_mean=s.gain_sum / s.gain_count if s.gain_count else None,
            n_obs=len(self._obs),
            n_own_obs=self._obs.n_own(),
            position=tuple(self.position),
            peer_plans=plans,
        )

    # -- data ---------------------------------------------------------------------------------

    def _data(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self._obs.arrays()

    def _add(self, X: np.ndarray, y: np.ndarray, own: bool, key: Any = None) -> None:
        self._obs.add(X, y, own, key)

    def position_at(self, t: float) -> np.ndarray:
        """Where this robot was (or is planned to be) at virtual time ``t``."""
        return self.track.position_at(t, before=self.cfg.start)

    # -- the loop -------------------------------------------------------------------------

    async def run(self) -> RobotStats:
        """Run the robot until the mission ends or it crashes; returns its counters."""
        await self.p.start()
        pin_one_blas_thread()  # ~30x faster decisions, and results independent of the machine
        try:
            await self._loop()
        except MissionOver:
            pass
        finally:
            if not self.stats.crashed:
                await self.p.finish()
        return self.stats

    async def _loop(self) -> None:
        cfg = self.cfg
        k = 0
        # Wait for the first release before sending anything: the clock starts only once every
        # participant is registered, so every process's subscribers exist by then (a put right
        # after a remote subscriber is declared can be missed; see notes on Zenoh).
        await self.p.sleep_until(self.p.now())
        if self._mission_ended():
            return
        waypoint = self._decide(k, cfg.first_horizon_s)
        new_X, new_y = np.empty((0, 2)), np.empty(0)
        while True:
            t0 = self.p.now()
            self._broadcast(waypoint, new_X, new_y, k)
            dist = float(np.linalg.norm(waypoint - self.position))
            t1 = t0 + dist / cfg.motion.speed_mps
            if dist < MIN_LEG_M:
                # A policy that asks to stay put holds position for one sample period: virtual
                # time must advance, or a zero-length leg would be decided again forever.
                waypoint = self.position.copy()
                dist, t1 = 0.0, t0 + 1.0 / cfg.motion.sample_rate_hz
            start = self.position.copy()
            self.track.append(Segment(t0, t1, start, waypoint.copy()))
            self.p.publish(
                LEG,
                self.codec.encode(
                    Leg(
                        run=cfg.run,
                        sender=cfg.robot,
                        seq=len(self.track) - 1,
                        t=t0,
                        start=tuple(start),
                        end=tuple(waypoint),
                        t_start=t0,
                        t_end=t1,
                    )
                ),
            )
            wake = t1
            crash = cfg.crash_at_s is not None and cfg.crash_at_s < t1
            if crash:
                wake = max(cfg.crash_at_s, t0)
            await self.p.sleep_until(wake)
            if self._mission_ended():
                self._truncate_last_leg(min(self.p.now(), self.ended.t_end))
                return
            if crash:
                self._truncate_last_leg(wake)
                self.stats.crashed = True
                await self.p.leave()
                return
            self.stats.distance_m += dist
            self.position = waypoint.copy()
            new_X, new_y = await self._sense(start, waypoint, t0, t1)
            self._add(new_X, new_y, own=True)
            self._drain()
            k += 1
            if cfg.decision_time_s > 0:
                await self.p.sleep_until(self.p.now() + cfg.decision_time_s)
                self._drain()
                if self._mission_ended():
                    return
            waypoint = self._decide(k, cfg.horizon_s)

    def _mission_ended(self) -> bool:
        for env in self.p.take(END):
            msg = self.codec.decode(env.payload, MissionEnd)
            if isinstance(msg, DecodeError):
                self.stats.malformed += 1
                continue
            self.ended = msg
        return self.ended is not None

    def _truncate_last_leg(self, t: float) -> None:
        if not self.track:
            return
        leg = self.track.truncate_last(t)
        self.stats.distance_m += leg.length
        self.position = leg.end.copy()

    def _broadcast(self, waypoint: np.ndarray, X: np.ndarray, y: np.ndarray, k: int) -> None:
        cfg = self.cfg
        plan = Plan(
            run=cfg.run,
            sender=cfg.robot,
            seq=self._plan_seq,
            t=self.p.now(),
            position=tuple(self.position),
            waypoint=tuple(waypoint),
            previous_waypoint=tuple(self.track.last.start) if self.track else tuple(self.position),
            obs_X=X,
            obs_y=y,
            decision_index=k,
        )
        data = self.codec.encode(plan)
        self.p.publish(RADIO, data)
        self._plan_seq += 1
        self.stats.radio_sent += 1
        self.stats.radio_bytes_sent += len(data)
        self.stats.observations_sent += len(y)

    async def _sense(
        self, a: np.ndarray, b: np.ndarray, t0: float, t1: float
    ) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.cfg
        _, pts = leg_samples(a, b, t0, t1, cfg.motion.sample_rate_hz)
        if len(pts) == 0:
            return np.empty((0, 2)), np.empty(0)
        query = FieldQuery(
            run=cfg.run,
            sender=cfg.robot,
            seq=self._query_seq,
            t=self.p.now(),
            points=pts,
            first_sample_index=self._samples,
        )
        self._query_seq += 1
        self._samples += len(pts)
        payload = self.codec.encode(query)
        # On the virtual clock no time passes while the robot waits, so it asks again until the
        # simulator answers (a hub restart is an outage, not a lost reading); on the wall clock
        # time moves on: it asks again only within its wait for a reading, then carries on
        # without the samples.
        wait_s = self._field_timeout_s()
        replies = await self.bus.query(
            keys.field(cfg.run),
            payload,
            timeout_s=wait_s,
            attempts=FIELD_TRIES,
            retry_s=FIELD_RETRY_S,
            within_s=wait_s if self.p.host.mode != "virtual" else None,
        )
        for r in replies:
            if not r.ok:
                continue
            reading = self.codec.decode(r.payload, FieldReading)
            if isinstance(reading, DecodeError) or len(reading.values) != len(pts):
                self.stats.malformed += 1
                continue
            return pts, np.asarray(reading.values, dtype=float)
        # The simulator did not answer: the robot carries on without these samples.
        self.stats.field_errors += 1
        log.warning("robot %d: no field reading for %d points", cfg.robot, len(pts))
        return np.empty((0, 2)), np.empty(0)

    def _field_timeout_s(self) -> float:
        """Real seconds to wait for one field reading: ``field_timeout_s`` per try on the virtual
        clock; on the wall clock ``field_timeout_s`` of mission time, within
        [:data:`FIELD_WALL_FLOOR_S`, ``field_timeout_s``] real seconds."""
        limit = self.cfg.field_timeout_s
        wall = self.p.host.wall
        if self.p.host.mode == "virtual" or wall is None:
            return limit
        return min(limit, max(FIELD_WALL_FLOOR_S, limit / wall.speed))

    def _plan_cache(self) -> OrderedDict:
        """The process's decoded Plans by ``(sender, seq)``: every robot of the process receives
        the same frames, and decoding is pure (a message is immutable)."""
        return self.bus.local.setdefault(("plan-cache", self.cfg.run), OrderedDict())

    def _decode_plan(self, env, cache: OrderedDict) -> _PlanEntry | tuple[()]:
        """Decode a radio frame into the cache: ``(plan, (sender, seq), (t, x, y))``, or
        ``()`` if it is not a Plan."""
        plan = self.codec.decode(env.payload, Plan)
        entry = (
            ()
            if isinstance(plan, DecodeError)
            else (plan, (plan.sender, plan.seq), (plan.t, *plan.position))
        )
        cache[(env.sender, env.seq)] = entry
        if len(cache) > PLAN_CACHE:
            cache.popitem(last=False)
        return entry

    def _drain(self) -> None:
        """Take radio messages released by the clock, apply faults, merge what is delivered.

        The fault model judges the batch at once (:meth:`FaultInjector.judge_many`: the
        verdicts one by one would give): a robot of a 1000-robot swarm takes ~1000 Plans a
        round, most of them from robots out of range, so the per-frame work is a cache lookup
        and the rest is done on arrays."""
        cfg = self.cfg
        s = self.stats
        me = cfg.robot
        cache = self._plan_cache()
        entries: list[_PlanEntry] = []
        sizes: list[int] = []
        envs = self.p.take(RADIO)
        s.received += len(envs)
        for env in envs:
            sender = env.sender
            if sender == me:
                continue
            entry = cache.get((sender, env.seq))
            if entry is None:
                entry = self._decode_plan(env, cache)
            if not entry or entry[1][0] != sender:
                s.malformed += 1
                continue
            entries.append(entry)
            sizes.append(len(env.payload))
        if entries:
            self._judge(entries, sizes)
        now = self.p.now()
        # Merge in the fixed order (delivery time, sender, sequence number).
        self._pending.sort(key=lambda e: (e[0], e[1], e[2]))
        ready = [e for e in self._pending if e[0] <= now + 1e-12]
        self._pending = [e for e in self._pending if e[0] > now + 1e-12]
        for _deliver_t, sender, seq, plan in ready:
            s.delivered += 1
            age = now - plan.t
            s.aoi_sum_s += age
            s.aoi_max_s = max(s.aoi_max_s, age)
            self._add(plan.obs_X, plan.obs_y, own=False, key=(sender, seq))
            (x0, y0), (x1, y1) = plan.position, plan.waypoint
            dist = math.hypot(x1 - x0, y1 - y0)  # np.linalg.norm costs ~5 µs on a pair
            old = self._peers.get(sender)
            if old is None or seq > old.seq:
                self._peers[sender] = _PeerPlan(
                    np.array((x0, y0), dtype=float),
                    np.array((x1, y1), dtype=float),
                    plan.t + dist / cfg.motion.speed_mps,
                    seq,
                )
        # Peers the clock knows are dead leave the peers' plans at once; a plan not renewed in
        # time (the peer may be out of range, not dead) expires.
        for pid in [
            p
            for p, v in self._peers.items()
            if p in self.p.lost or now > v.t_arrival + cfg.plan_expiry_s
        ]:
            del self._peers[pid]

    def _judge(
        self,
        entries: list[_PlanEntry],
        sizes: list[int],
    ) -> None:
        """Judge received Plans with the fault model, log them, queue the delivered ones."""
        cfg, s, k = self.cfg, self.stats, len(entries)
        ids = np.array([e[1] for e in entries], dtype=np.int64).reshape(k, 2)
        head = np.array([e[2] for e in entries], dtype=np.float64).reshape(k, 3)
        senders, seqs, ts, where = ids[:, 0], ids[:, 1], head[:, 0], head[:, 1:]
        here = self.track.positions_at(ts, before=cfg.start)
        cause, deliver_t = self.faults.judge_many(senders, seqs, ts, where, here)
        ok = cause == 0
        if cfg.message_log != "off":
            rows = np.column_stack([
                ts, senders, np.full(k, cfg.robot), seqs, np.asarray(sizes, dtype=np.float64),
                ok, cause, np.where(ok, deliver_t, -1.0),
            ])  # fmt: skip
            if cfg.message_log == "heard":
                rows = rows[cause != 1 + CAUSES.index("range")]
            s.events.extend(rows)
        codes, first, counts = np.unique(cause[~ok], return_index=True, return_counts=True)
        for j in np.argsort(first).tolist():  # causes in the order they first occur
            name = CAUSES[int(codes[j]) - 1]
            s.dropped[name] = s.dropped.get(name, 0) + int(counts[j])
        for i in np.flatnonzero(ok).tolist():
            plan, (sender, seq), _ = entries[i]
            self._pending.append((float(deliver_t[i]), sender, seq, plan))

    def _decide(self, k: int, horizon: float) -> np.ndarray:
        X, y, own = self._data()
        segs = (
            np.array([[v.start, v.end] for _, v in sorted(self._peers.items())], dtype=float)
            if self._peers
            else np.empty((0, 2, 2))
        )
        state = DecisionState(
            robot=self.cfg.robot,
            n_robots=self.cfg.n_robots,
            position=self.position.copy(),
            X=X,
            y=y,
            own_mask=own,
            peer_segments=segs,
            horizon_s=horizon,
            decision_index=k,
            t=self.p.now(),
        )
        t_start = time.perf_counter()
        decision = self.policy.decide(state)
        self.stats.decision_ms.append((time.perf_counter() - t_start) * 1e3)
        self.stats.decisions += 1
        gain = decision.info.get("g")
        if k > 0 and gain is not None and math.isfinite(gain):
            self.stats.gain_sum += float(gain)
            self.stats.gain_count += 1
        wp = np.asarray(decision.waypoint, dtype=float)
        wp = self.cfg.arena.clip(wp)
        reach = self.cfg.motion.speed_mps * horizon
        step = wp - self.position
        n = float(np.linalg.norm(step))
        if n > reach:
            wp = self.position + step * (reach / n)
        if len(self.stats.decision_log) < MAX_DECISION_ROWS:
            self.stats.decision_log.append(self._decision_row(state, decision, wp))
        return wp

    def _decision_row(self, state: DecisionState, decision: Any, wp: np.ndarray) -> tuple:
        """One row of the decision log (``DECISION_COLUMNS``); diagnostics only."""
        info = decision.info
        star = decision.expected_source
        sx, sy = (math.nan, math.nan) if star is None else (float(star[0]), float(star[1]))
        alpha = info.get("alpha", getattr(self.policy, "alpha", math.nan))

        def num(v: Any) -> float:  # a number, else NaN (None, or a policy's alpha "auto")
            if isinstance(v, bool) or not isinstance(v, int | float | np.floating | np.integer):
                return math.nan
            v = float(v)
            return v if math.isfinite(v) else math.nan

        if state.decision_index == 0:
            g = h = math.nan  # Alg. 1's fan-out has no acquisition
        else:
            g, h = num(info.get("g")), num(info.get("h"))
        x, y = (float(v) for v in state.position)
        return (state.t, float(state.decision_index), x, y, float(wp[0]), float(wp[1]),
                num(sx), num(sy), g, h, num(alpha))  # fmt: skip
