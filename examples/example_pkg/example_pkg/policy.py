"""A small search policy from outside the framework: climb the signal from the best observation.

It implements the framework's public policy interface (``agents.brain.policy.Policy``): the one
constructor signature, a ``name`` and ``decide(state) -> Decision``. Nothing here registers it:
the framework finds it by its import path (``--policy example_pkg.policy:GradientPolicy``) or
by this package's ``swarm.policies`` entry point (``--policy gradient``).
"""

from __future__ import annotations

import math

import numpy as np
from agents.brain import Decision, DecisionState, MotionSpec, first_waypoint
from transport.geometry import Arena

__all__ = ["GradientPolicy"]


class GradientPolicy:
    """Head for the best observation known and climb from there along a fitted gradient.

    Decision 0 is the framework's fan-out (Alg. 1). Afterwards: take the best observation
    known (own or peers'), fit a plane to the observations within ``radius_m`` of it (least
    squares), and aim ``step_m`` beyond it uphill. While the best value stops improving the
    step halves (down to one sample spacing), so the robots close in on the peak; a new best
    restores it. Deterministic: no random numbers at all.

    Args:
        arena, motion: the arena and the robot's motion (speed V, sample rate).
        seed, robot, n_robots: the mission seed, this robot's id, the swarm size.
        step_m: the longest step beyond the best observation, metres (> 0).
        radius_m: observations this close to the best one enter the gradient fit (> 0).

    Raises:
        ValueError: ``step_m`` or ``radius_m`` not > 0.
    """

    name = "gradient"

    def __init__(
        self,
        arena: Arena,
        motion: MotionSpec,
        *,
        seed: int,
        robot: int,
        n_robots: int,
        step_m: float = 0.5,
        radius_m: float = 0.3,
    ) -> None:
        if not step_m > 0:
            raise ValueError(f"'step_m' must be > 0 (got {step_m!r})")
        if not radius_m > 0:
            raise ValueError(f"'radius_m' must be > 0 (got {radius_m!r})")
        self.arena, self.motion = arena, motion
        self.seed, self.robot, self.n_robots = seed, robot, n_robots
        self.step_m, self.radius_m = float(step_m), float(radius_m)
        self._step = self.step_m
        self._best = -math.inf

    def decide(self, state: DecisionState) -> Decision:
        here = np.asarray(state.position, dtype=float)
        reach = self.motion.speed_mps * state.horizon_s
        if state.decision_index == 0 or len(state.y) == 0:
            waypoint = first_waypoint(
                self.robot, self.n_robots, here, self.motion.spread_deg,
                self.motion.speed_mps, state.horizon_s, self.arena,
            )  # fmt: skip
            return Decision(waypoint=waypoint)
        i = int(np.argmax(state.y))
        best, value = state.X[i], float(state.y[i])
        spacing = self.motion.speed_mps / self.motion.sample_rate_hz
        if value > self._best:
            self._best, self._step = value, self.step_m
        else:
            self._step = max(self._step / 2.0, spacing)
        target = best + self._step * _uphill(state.X, state.y, best, self.radius_m)
        target = self.arena.clip(target)
        leg = target - here
        dist = float(np.hypot(*leg))
        if dist > reach:  # on the way: as far as the horizon allows
            target = here + leg * (reach / dist)
        elif dist < spacing:  # already there: one sample spacing uphill
            target = self.arena.clip(here + spacing * _uphill(state.X, state.y, here, 1e9))
        return Decision(waypoint=self.arena.clip(target), expected_source=best)


def _uphill(X: np.ndarray, y: np.ndarray, at: np.ndarray, radius_m: float) -> np.ndarray:
    """The unit gradient of a least-squares plane through the observations near ``at`` (zero if
    they do not determine one)."""
    near = np.hypot(*(X - at).T) <= radius_m
    if near.sum() < 3:
        return np.zeros(2)
    A = np.column_stack([np.ones(int(near.sum())), X[near] - at])
    coef, *_ = np.linalg.lstsq(A, y[near], rcond=None)
    g = coef[1:]
    norm = float(np.hypot(*g))
    return g / norm if norm > 0 else np.zeros(2)
