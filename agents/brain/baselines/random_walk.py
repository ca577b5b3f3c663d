"""Correlated random walk: wrapped-normal turns, uniform step lengths, reflecting walls."""

from __future__ import annotations

import math

import numpy as np

from agents.brain.baselines._common import check_arena_motion, reflect_step, unit
from agents.brain.policy import Decision, DecisionState, MotionSpec
from transport.geometry import Arena
from transport.rng import keyed_rng

__all__ = ["RandomWalkPolicy"]


class RandomWalkPolicy:
    """A correlated random walk (the paper's random-walk baseline, Study 3).

    Decision k: the heading turns by a wrapped-normal draw N(0, turn_std) (the first decision
    draws a uniform heading), the step length is uniform in [min_frac, 1]·V·T, and the segment is
    mirrored off the walls (the heading follows the bounces). Draws come from
    ``keyed_rng(seed, "policy", "random-walk", robot, k)``: heading/turn first, then length.

    Args:
        arena, motion: the arena and the robot's speed V.
        seed: mission seed.
        robot, n_robots: this robot's id and the swarm size (only ``robot`` keys the draws).
        turn_std_deg: standard deviation of the heading change, degrees (>= 0).
        min_frac: shortest step as a fraction of V·T, in (0, 1].

    Raises:
        ValueError: a parameter is out of range.
    """

    name = "random-walk"

    def __init__(
        self,
        arena: Arena,
        motion: MotionSpec,
        *,
        seed: int = 0,
        robot: int = 0,
        n_robots: int = 1,
        turn_std_deg: float = 45.0,
        min_frac: float = 0.5,
    ) -> None:
        check_arena_motion(arena, motion)
        if not (math.isfinite(turn_std_deg) and turn_std_deg >= 0):
            raise ValueError(f"'turn_std_deg' must be a finite number >= 0 (got {turn_std_deg!r})")
        if not 0 < min_frac <= 1:
            raise ValueError(f"'min_frac' must be in (0, 1] (got {min_frac!r})")
        self.arena, self.motion = arena, motion
        self.seed, self.robot, self.n_robots = int(seed), int(robot), int(n_robots)
        self.turn_std_deg = float(turn_std_deg)
        self.min_frac = float(min_frac)
        self.heading_: float | None = None  # radians, after the last bounce

    def decide(self, state: DecisionState) -> Decision:
        """The next waypoint: turn, step, reflect."""
        reach = self.motion.speed_mps * state.horizon_s
        position = self.arena.clip(np.asarray(state.position, dtype=float))
        rng = keyed_rng(self.seed, "policy", self.name, self.robot, state.decision_index)
        if self.heading_ is None:
            theta = rng.uniform(0.0, 2.0 * math.pi)
        else:
            theta = self.heading_ + math.radians(self.turn_std_deg) * rng.standard_normal()
        length = reach * rng.uniform(self.min_frac, 1.0)
        end, flip = reflect_step(self.arena, position, length * unit(theta))
        d = unit(theta) * flip
        self.heading_ = math.atan2(d[1], d[0])  # wrapped to (-pi, pi]
        info = {
            "heading_deg": math.degrees(self.heading_),
            "step_m": float(length),
            "reflected": float(np.any(flip < 0)),
        }
        return Decision(waypoint=end, info=info)
