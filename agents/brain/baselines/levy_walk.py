"""Lévy walk: truncated power-law flight lengths, uniform headings, reflecting walls."""

from __future__ import annotations

import math

import numpy as np

from agents.brain.baselines._common import check_arena_motion, reflect_step, unit
from agents.brain.policy import Decision, DecisionState, MotionSpec
from transport.geometry import Arena
from transport.rng import keyed_rng

__all__ = ["LevyWalkPolicy", "truncated_pareto_cdf", "truncated_pareto_ppf"]


def truncated_pareto_ppf(u: np.ndarray | float, mu: float, lo: float, hi: float) -> np.ndarray:
    """Inverse CDF of p(l) ∝ l^-mu on [lo, hi] (mu != 1), for u in [0, 1]."""
    a = 1.0 - mu
    return (lo**a + np.asarray(u, float) * (hi**a - lo**a)) ** (1.0 / a)


def truncated_pareto_cdf(x: np.ndarray | float, mu: float, lo: float, hi: float) -> np.ndarray:
    """CDF of p(l) ∝ l^-mu on [lo, hi] (mu != 1)."""
    a = 1.0 - mu
    x = np.clip(np.asarray(x, float), lo, hi)
    return (x**a - lo**a) / (hi**a - lo**a)


class LevyWalkPolicy:
    """A Lévy walk: flights of power-law length in uniform directions, split into legs ≤ V·T.

    A flight is drawn when the previous one is used up (the first decision starts one): heading
    uniform in [0, 2π), length from p(l) ∝ l^-mu truncated to [min_flight_m, max_flight_m], both
    from ``keyed_rng(seed, "policy", "levy-walk", robot, k)`` at the decision k that draws it. Each
    decision flies ``min(remaining, V·T)`` along the heading, mirrored off the walls (the heading
    follows the bounces, the remaining length is kept across decisions).

    Args:
        arena, motion: the arena and the robot's speed V.
        seed: mission seed.
        robot, n_robots: this robot's id and the swarm size (only ``robot`` keys the draws).
        mu: power-law exponent, in (1, 3] (2 is the "optimal" Lévy forager).
        min_flight_m: shortest flight; default the V·T of the decision that draws the flight.
        max_flight_m: longest flight; default the arena diagonal.

    Raises:
        ValueError: a parameter is out of range.
    """

    name = "levy-walk"

    def __init__(
        self,
        arena: Arena,
        motion: MotionSpec,
        *,
        seed: int = 0,
        robot: int = 0,
        n_robots: int = 1,
        mu: float = 2.0,
        min_flight_m: float | None = None,
        max_flight_m: float | None = None,
    ) -> None:
        check_arena_motion(arena, motion)
        if not 1 < mu <= 3:
            raise ValueError(f"'mu' must be in (1, 3] (got {mu!r})")
        if min_flight_m is not None and not min_flight_m > 0:
            raise ValueError(f"'min_flight_m' must be > 0 (got {min_flight_m!r})")
        if max_flight_m is not None and not max_flight_m > (min_flight_m or 0.0):
            raise ValueError(
                f"'max_flight_m' must be > min_flight_m (got {max_flight_m!r} <= {min_flight_m!r})"
            )
        self.arena, self.motion = arena, motion
        self.seed, self.robot, self.n_robots = int(seed), int(robot), int(n_robots)
        self.mu = float(mu)
        self.min_flight_m = min_flight_m
        self.max_flight_m = float(np.hypot(*arena.size)) if max_flight_m is None else max_flight_m
        self.heading_: float | None = None
        self.remaining_m_ = 0.0
        self.flight_m_ = 0.0

    def decide(self, state: DecisionState) -> Decision:
        """The next leg of the current flight, or the first leg of a new one."""
        reach = self.motion.speed_mps * state.horizon_s
        position = self.arena.clip(np.asarray(state.position, dtype=float))
        new = self.heading_ is None or self.remaining_m_ <= 1e-12 * reach
        if new:
            rng = keyed_rng(self.seed, "policy", self.name, self.robot, state.decision_index)
            lo = reach if self.min_flight_m is None else self.min_flight_m
            hi = max(self.max_flight_m, lo)
            self.heading_ = rng.uniform(0.0, 2.0 * math.pi)
            u = rng.random()
            self.flight_m_ = lo if hi == lo else float(truncated_pareto_ppf(u, self.mu, lo, hi))
            self.remaining_m_ = self.flight_m_
        leg = min(self.remaining_m_, reach)
        end, flip = reflect_step(self.arena, position, leg * unit(self.heading_))
        d = unit(self.heading_) * flip
        self.heading_ = math.atan2(d[1], d[0])
        self.remaining_m_ -= leg
        info = {
            "flight_m": self.flight_m_,
            "remaining_m": self.remaining_m_,
            "new_flight": float(new),
            "step_m": float(leg),
        }
        return Decision(waypoint=end, info=info)
