"""The referee's horizon (the earliest time it could end the mission), kept incrementally, is
the bound computed over every robot from its definition, whatever legs, crashes and deaths
come in."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from scenarios.loader import load_scenario
from scenarios.simulator import LEG_STREAM, Simulator
from transport.codec import Codec
from transport.framing import Envelope
from transport.messages import Leg


@dataclass
class _Inbox:
    """What the referee's clock participant hands it: the legs of one wake-up, the deaths
    declared so far."""

    legs: list[Envelope] = field(default_factory=list)
    lost: frozenset[int] = frozenset()

    def take(self, stream: str) -> list[Envelope]:
        assert stream == LEG_STREAM
        out, self.legs = self.legs, []
        return out


def _defined_horizon(sim: Simulator, pending: list[float]) -> float:
    """The horizon by its definition: over every robot alive in the clock's view, the
    straight-line bound from where its last leg ends (from its start before any leg), if it
    comes before the robot stops."""
    robots = sim.scenario.robots
    bound = min(sim.t_hit, sim.t_max, pending[0] if pending else math.inf)
    for robot in range(robots.count):
        if robot in sim.p.lost:
            continue
        track = sim.tracks.get(robot)
        if track is not None and track.legs:
            b = track.earliest_hit
        else:
            start = np.asarray(robots.start_of(robot), dtype=float)
            b = max(0.0, float(np.linalg.norm(start - sim.source)) - sim.eps) / sim.speed
        if b < sim.stop_time(robot):
            bound = min(bound, b)
    return bound


@pytest.mark.parametrize("seed", range(6))
def test_the_horizon_is_the_bound_over_every_robot(seed: int) -> None:
    rng = np.random.default_rng(seed)
    base = load_scenario("large")
    n = 40
    scenario = base.model_copy(update={"robots": base.robots.model_copy(update={"count": n})})
    crashes = {int(r): float(rng.uniform(5.0, 400.0)) for r in rng.choice(n, 8, replace=False)}
    inbox = _Inbox()
    sim = Simulator(scenario, "r", bus=None, participant=inbox, crashes=crashes)  # type: ignore[arg-type]
    codec = Codec(scenario.arena.bounds, compact=True)
    speed = sim.speed
    pos = {r: np.asarray(scenario.robots.start_of(r), dtype=float) for r in range(n)}
    clock = dict.fromkeys(range(n), 0.0)
    pending = [100.0, 300.0]
    seq = 0
    checked = 0
    for wake in range(400):
        # a few robots announce their next leg: mostly towards the source (some reach it)
        for r in rng.choice(n, int(rng.integers(0, 6)), replace=False):
            r = int(r)
            aim = sim.source if rng.random() < 0.7 else rng.uniform(-120, 120, 2)
            d = aim - pos[r]
            dist = float(np.linalg.norm(d))
            dur = float(rng.uniform(1.0, 10.0))
            step = min(dist, speed * dur)
            end = pos[r] + (d / dist * step if dist > 0 else 0.0)
            t0 = clock[r]
            leg = Leg(run="r", sender=r, seq=seq, t=t0, start=tuple(pos[r]), end=tuple(end),
                      t_start=t0, t_end=t0 + dur)  # fmt: skip
            inbox.legs.append(Envelope(r, seq, t0, codec.encode(leg)))
            seq += 1
            pos[r], clock[r] = end, t0 + dur
        if rng.random() < 0.05:  # the clock declares a robot dead
            dead = int(rng.integers(0, n))
            inbox.lost = inbox.lost | {dead}
            sim.robot_lost(dead, float(wake))
        if rng.random() < 0.02 and pending:
            pending.pop(0)
        sim._ingest_legs()
        assert sim.horizon(pending) == _defined_horizon(sim, pending)
        checked += 1
    assert checked == 400
    assert sim.stats["legs"] > 300


def test_a_robot_due_to_crash_still_bounds_the_horizon_before_its_crash() -> None:
    """A scheduled crash does not hide the robot before it: it may reach the source first
    (the horizon is a promise that the referee sends nothing earlier)."""
    base = load_scenario("large")
    robots = base.robots.model_copy(update={"count": 1})  # it starts 124 m from the source
    mission = base.mission.model_copy(update={"t_max": 5000.0})
    scenario = base.model_copy(update={"robots": robots, "mission": mission})
    inbox = _Inbox()
    start = np.asarray(scenario.robots.start_of(0), dtype=float)
    straight = (float(np.linalg.norm(start - Simulator(scenario, "r", None, inbox).source))
                - scenario.mission.epsilon) / scenario.robots.speed  # fmt: skip
    late = Simulator(scenario, "r", None, inbox, crashes={0: straight + 50.0})  # type: ignore[arg-type]
    assert late.horizon([]) == pytest.approx(straight)
    early = Simulator(scenario, "r", None, inbox, crashes={0: straight - 50.0})  # type: ignore[arg-type]
    assert early.horizon([]) == early.t_max
