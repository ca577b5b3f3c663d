"""Decentralised particle-swarm source seeking over what the robots share on the radio."""

from __future__ import annotations

import math

import numpy as np

from agents.brain.baselines._common import check_arena_motion, reflect_step, unit
from agents.brain.policy import Decision, DecisionState, MotionSpec
from transport.geometry import Arena
from transport.rng import keyed_rng

__all__ = ["PSOPolicy"]


class PSOPolicy:
    """PSO-style source seeking (Kennedy & Eberhart 1995; inertia schedule of Shi & Eberhart 1998).

    Each robot is a particle. Its personal best is its best own observation so far (the rows of
    ``state.X`` flagged by ``own_mask``), the swarm best the best observation it knows of (its own
    and the peers' it received); both are remembered across decisions, so the bests never get
    worse if the runtime forgets data. Decision k:

        w = w_start + (w_end - w_start) · min(k / w_decay_decisions, 1)
        v ← w·v + c1·r1·(pbest − x) + c2·r2·(gbest − x),   r1, r2 ~ U[0, 1)² per axis

    the step v is clipped to V·T and mirrored off the walls (v follows the bounces). If |v| falls
    below ``kick_below_frac``·V·T (the swarm sits on its best), or is zero, v is replaced by an
    exploratory kick of length ``kick_frac``·V·T in a uniform direction. The first decision (no
    velocity yet) draws v uniformly in direction with length V·T. All draws come from
    ``keyed_rng(seed, "policy", "pso", robot, k)``: r1, r2, then the kick direction. The bests
    are updated from the rows added since the previous decision only (the data only grow, see
    :class:`DecisionState`), so a decision costs O(new rows), not O(all rows): a 60,000 s
    mission holds ~10^5 observations per robot.

    Args:
        arena, motion: the arena and the robot's speed V.
        seed: mission seed.
        robot, n_robots: this robot's id and the swarm size (only ``robot`` keys the draws).
        w_start, w_end: inertia at decision 0 and after ``w_decay_decisions``.
        w_decay_decisions: decisions over which w decreases linearly (>= 1).
        c1, c2: cognitive and social coefficients (>= 0).
        kick_below_frac, kick_frac: kick threshold and length, fractions of V·T.

    Raises:
        ValueError: a parameter is out of range.
    """

    name = "pso"

    def __init__(
        self,
        arena: Arena,
        motion: MotionSpec,
        *,
        seed: int = 0,
        robot: int = 0,
        n_robots: int = 1,
        w_start: float = 0.9,
        w_end: float = 0.4,
        w_decay_decisions: int = 50,
        c1: float = 2.0,
        c2: float = 2.0,
        kick_below_frac: float = 0.05,
        kick_frac: float = 0.5,
    ) -> None:
        check_arena_motion(arena, motion)
        for pname, value in (("w_start", w_start), ("w_end", w_end), ("c1", c1), ("c2", c2)):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{pname!r} must be a finite number >= 0 (got {value!r})")
        if not (isinstance(w_decay_decisions, int) and w_decay_decisions >= 1):
            raise ValueError(f"'w_decay_decisions' must be an int >= 1 (got {w_decay_decisions!r})")
        if not 0 <= kick_below_frac < 1:
            raise ValueError(f"'kick_below_frac' must be in [0, 1) (got {kick_below_frac!r})")
        if not 0 < kick_frac <= 1:
            raise ValueError(f"'kick_frac' must be in (0, 1] (got {kick_frac!r})")
        self.arena, self.motion = arena, motion
        self.seed, self.robot, self.n_robots = int(seed), int(robot), int(n_robots)
        self.w_start, self.w_end = float(w_start), float(w_end)
        self.w_decay_decisions = w_decay_decisions
        self.c1, self.c2 = float(c1), float(c2)
        self.kick_below_frac, self.kick_frac = float(kick_below_frac), float(kick_frac)
        self.v_: np.ndarray | None = None
        self.pbest_: tuple[np.ndarray, float] | None = None
        self.gbest_: tuple[np.ndarray, float] | None = None
        self._scanned = 0  # rows of state.X already folded into the bests

    def inertia(self, k: int) -> float:
        """The inertia weight w at decision ``k``."""
        f = min(k / self.w_decay_decisions, 1.0)
        return self.w_start + (self.w_end - self.w_start) * f

    @staticmethod
    def _best(
        X: np.ndarray, y: np.ndarray, prev: tuple[np.ndarray, float] | None
    ) -> tuple[np.ndarray, float] | None:
        if len(y):
            i = int(np.argmax(y))  # ties: the first row
            if prev is None or y[i] > prev[1]:
                return X[i].copy(), float(y[i])
        return prev

    def decide(self, state: DecisionState) -> Decision:
        """One velocity update, clipped to V·T and reflected off the walls."""
        reach = self.motion.speed_mps * state.horizon_s
        position = self.arena.clip(np.asarray(state.position, dtype=float))
        X = np.asarray(state.X, dtype=float).reshape(-1, 2)
        y = np.asarray(state.y, dtype=float).ravel()
        own = np.asarray(state.own_mask, dtype=bool).ravel()
        # Only the new rows; strict ">" in _best keeps the first of equal maxima, as a full scan
        # would. Fewer rows than before (not our runtime): scan them all again.
        start = self._scanned if len(y) >= self._scanned else 0
        self._scanned = len(y)
        X, y, own = X[start:], y[start:], own[start:]
        ok = np.isfinite(y)
        self.pbest_ = self._best(X[own & ok], y[own & ok], self.pbest_)
        self.gbest_ = self._best(X[ok], y[ok], self.gbest_)
        k = state.decision_index
        rng = keyed_rng(self.seed, "policy", self.name, self.robot, k)
        r1, r2, kick_theta = rng.random(2), rng.random(2), rng.uniform(0.0, 2.0 * math.pi)
        w = self.inertia(k)
        if self.v_ is None:
            v = reach * unit(kick_theta)
        else:
            v = w * self.v_
            if self.pbest_ is not None:
                v = v + self.c1 * r1 * (self.pbest_[0] - position)
            if self.gbest_ is not None:
                v = v + self.c2 * r2 * (self.gbest_[0] - position)
        speed = float(np.linalg.norm(v))
        # A zero velocity always kicks, whatever kick_below_frac (0 would allow legs of length 0).
        kick = speed < self.kick_below_frac * reach or speed == 0.0
        if kick:
            v, speed = self.kick_frac * reach * unit(kick_theta), self.kick_frac * reach
        if speed > reach:  # velocity clamping at V·T
            v = v * (reach / speed)
        end, flip = reflect_step(self.arena, position, v)
        self.v_ = v * flip
        info = {
            "w": w,
            "kick": float(kick),
            "step_m": float(np.linalg.norm(end - position)),
            "gbest_value": math.nan if self.gbest_ is None else self.gbest_[1],
        }
        source = None if self.gbest_ is None else self.gbest_[0].copy()
        return Decision(waypoint=end, expected_source=source, info=info)
