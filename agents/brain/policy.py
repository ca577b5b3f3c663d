"""The one interface every search policy implements, and the values a decision sees.

A policy is pure and synchronous: the robot runtime (``agents/robot.py``) builds a
``DecisionState`` from what the robot knows at a decision instant and asks the policy for the
next waypoint. Same state and same seed give the same waypoint, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["Decision", "DecisionState", "MotionSpec", "Policy"]


@dataclass(frozen=True)
class MotionSpec:
    """What the robot can do: speed and sensing rate, the paper's V and 1 Hz sampling."""

    speed_mps: float = 0.1
    sample_rate_hz: float = 1.0
    spread_deg: float = 360.0  # Alg. 1's initial feasible direction range Δθ
    epsilon_m: float = 0.05  # the mission's success radius; the brain refines x̄* to this scale


@dataclass
class DecisionState:
    """Everything a robot knows at one decision instant.

    Attributes:
        robot: this robot's id (0-based; Alg. 1's r is ``robot + 1``).
        n_robots: swarm size N_r (as configured, for Alg. 1's fan-out).
        position: current position x_r, shape (2,).
        X: all observation inputs known to the robot (own and peers'), shape (n, 2). Within a
            mission X, y and own_mask only grow: the rows seen at one decision are the first
            rows at every later one (policies may scan only the new rows).
        y: the observed values, shape (n,).
        own_mask: which rows of X are the robot's own samples (kept at full resolution near it
            when thinning), shape (n,), bool.
        peer_segments: planned segments of peers, shape (m, 2, 2): rows of (start, end) — Alg. 2's
            previous and next waypoint of each peer.
        horizon_s: decision horizon T for this decision (first 4 s, then 10 s in the paper).
        decision_index: k_r, 0 for the first decision.
        t: virtual time of the decision in seconds.
    """

    robot: int
    n_robots: int
    position: np.ndarray
    X: np.ndarray
    y: np.ndarray
    own_mask: np.ndarray
    peer_segments: np.ndarray
    horizon_s: float
    decision_index: int
    t: float = 0.0


@dataclass
class Decision:
    """A policy's answer: the next waypoint, plus diagnostics for logs and plots."""

    waypoint: np.ndarray
    expected_source: np.ndarray | None = None
    info: dict[str, float] = field(default_factory=dict)


@runtime_checkable
class Policy(Protocol):
    """A search policy: the next waypoint from what the robot knows. Public and stable.

    Construction (the one signature every policy has, called by ``agents.policies``)::

        Policy(arena: Arena, motion: MotionSpec, *, seed: int, robot: int, n_robots: int,
               **params)

    with plain values only — never a scenario object or ground truth; ``params`` are the
    policy's own keyword parameters (the scenario's ``[policy.params]``, ``--param``). A policy
    keeps whatever model state it likes between calls (a GP's warm-started hyperparameters, a
    lane cursor). ``decide`` must return a waypoint inside the arena within
    ``speed_mps * horizon_s`` of ``state.position``; the runtime clips it to both anyway.

    Optional: ``knowledge_model() -> GaussianProcess | None``, the policy's own model of the
    signal (for the mapping error and the figures). Without it, or while it returns None, the
    runtime fits a GP with the arena's priors to the robot's data.
    """

    name: str

    def decide(self, state: DecisionState) -> Decision: ...
