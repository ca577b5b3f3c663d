"""A robot's configuration: the plain values ``swarm`` takes from the scenario.

Pure data (no I/O), so a mission's spec can be built and checked without the runtime.
"""

from __future__ import annotations

from dataclasses import dataclass

from agents.brain.policy import MotionSpec
from transport.faults import FaultConfig
from transport.geometry import Arena

__all__ = ["RobotConfig"]


@dataclass(frozen=True)
class RobotConfig:
    """Plain values a robot is configured with (taken from the scenario by ``swarm``).

    Attributes:
        run: run id (key prefix).
        robot: this robot's id, 0-based.
        n_robots: configured swarm size (Alg. 1's fan-out).
        start: start position.
        arena: arena bounds.
        motion: speed, sample rate, spread, epsilon.
        first_horizon_s, horizon_s: decision horizons T (first decision, then the rest).
        decision_time_s: virtual time a decision takes (0 by default).
        seed: mission seed.
        faults: the radio fault model (applied by this robot to what it receives).
        crash_at_s: scheduled crash time of this robot (None: no crash).
        field_timeout_s: how long to wait for the simulator's reading: real seconds per try on
            the virtual clock (it asks again until answered); mission seconds on the wall clock
            (asked again while nobody answers, within at least 1 s and at most
            ``field_timeout_s`` of real time).
        plan_expiry_s: a peer's plan is forgotten when this long past its planned arrival with
            no newer plan (the peer may be out of range). Peers the clock reports dead
            (``Participant.lost``, from liveliness) are dropped at once.
        message_log: which received messages the message log keeps (messages.csv): ``"all"``,
            ``"heard"`` (all but those dropped for range: a receiver out of range hears
            nothing) or ``"off"``; the counters count every message either way.
    """

    run: str
    robot: int
    n_robots: int
    start: tuple[float, float]
    arena: Arena
    motion: MotionSpec
    first_horizon_s: float = 4.0
    horizon_s: float = 10.0
    decision_time_s: float = 0.0
    seed: int = 0
    faults: FaultConfig | None = None
    crash_at_s: float | None = None
    field_timeout_s: float = 10.0
    plan_expiry_s: float = 30.0
    message_log: str = "all"
