"""Exhaustive (boustrophedon) search with the arena split into equal parts, one per robot."""

from __future__ import annotations

import math

import numpy as np

from agents.brain.baselines._common import check_arena_motion
from agents.brain.policy import Decision, DecisionState, MotionSpec
from transport.geometry import Arena

__all__ = ["ExhaustivePolicy", "boustrophedon", "partition"]

# A part needing more lanes than this is a configuration mistake (a 48 m arena at 0.1 m: 480).
MAX_LANES = 100_000

Bounds = tuple[tuple[float, float], tuple[float, float]]


def partition(arena: Arena, n_robots: int) -> list[Bounds]:
    """Split the arena into ``n_robots`` disjoint rectangles of equal area.

    Four robots get the four quarters (the paper's case 4: bottom-left, bottom-right, top-left,
    top-right); any other number gets vertical strips of equal width, left to right.

    Raises:
        ValueError: ``n_robots`` < 1.
    """
    if n_robots < 1:
        raise ValueError(f"'n_robots' must be >= 1 (got {n_robots!r})")
    (x0, x1), (y0, y1) = arena.bounds
    if n_robots == 4:
        xm, ym = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        return [
            ((x0, xm), (y0, ym)),
            ((xm, x1), (y0, ym)),
            ((x0, xm), (ym, y1)),
            ((xm, x1), (ym, y1)),
        ]
    xs = np.linspace(x0, x1, n_robots + 1)
    return [((float(xs[i]), float(xs[i + 1])), (y0, y1)) for i in range(n_robots)]


def boustrophedon(part: Bounds, spacing_m: float) -> np.ndarray:
    """The lawn-mower polyline covering ``part`` with lanes at most ``spacing_m`` apart.

    Lanes run parallel to the part's longer side, over its whole length; there are
    n = ⌈width / spacing⌉ of them at the centres of n equal bands, so every point of the part is
    within ``spacing_m / 2`` of a lane. The sweep starts at the lower-left end of the first lane;
    consecutive lanes are joined along the part's edge.

    Returns:
        The vertices, shape (2n, 2).

    Raises:
        ValueError: ``spacing_m`` is not > 0, or the part would need more than MAX_LANES lanes.
    """
    if not spacing_m > 0:
        raise ValueError(f"'lane_spacing_m' must be > 0 (got {spacing_m!r})")
    (x0, x1), (y0, y1) = part
    vertical = (x1 - x0) <= (y1 - y0)
    (a0, a1), (b0, b1) = ((x0, x1), (y0, y1)) if vertical else ((y0, y1), (x0, x1))
    n = max(1, math.ceil((a1 - a0) / spacing_m - 1e-9))
    if n > MAX_LANES:
        raise ValueError(
            f"'lane_spacing_m' = {spacing_m!r} needs {n} lanes in a part {a1 - a0!r} m wide "
            f"(at most {MAX_LANES}); use a larger spacing"
        )
    across = a0 + (np.arange(n) + 0.5) * (a1 - a0) / n
    lane, end = np.divmod(np.arange(2 * n), 2)
    along = (lane + end) % 2  # lane 0: b0 -> b1, lane 1: b1 -> b0, ...
    pts = np.column_stack([np.repeat(across, 2), np.where(along == 0, b0, b1)])
    return pts if vertical else pts[:, ::-1].copy()


def _dedupe(path: np.ndarray) -> np.ndarray:
    keep = np.ones(len(path), bool)
    keep[1:] = np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-12
    return path[keep]


class ExhaustivePolicy:
    """Boustrophedon sweep of this robot's part of the arena (the paper's exhaustive search).

    The part is ``partition(arena, n_robots)[robot]``. At the first decision the robot builds its
    path: the straight approach from its position to the nearest of the four ways into its sweep
    (either end of the first or the last lane), then the sweep. Every decision moves a cursor
    along the path by at most V·T and never past the next vertex, so the robot drives the lanes
    exactly (no corner cutting). At the end of the sweep it sweeps again in reverse, forever: no
    zero-length leg. If the robot is not where the cursor is (it did not reach its last waypoint),
    it first heads back to the cursor. No randomness: the seed is accepted and unused.

    Args:
        arena, motion: the arena and the robot's speed V (its ε sets the default spacing).
        seed: accepted for a uniform interface; unused.
        robot, n_robots: which part this robot sweeps, out of how many.
        lane_spacing_m: largest distance between lanes; default 2ε.

    Raises:
        ValueError: a parameter is out of range.
    """

    name = "exhaustive"

    def __init__(
        self,
        arena: Arena,
        motion: MotionSpec,
        *,
        seed: int = 0,
        robot: int = 0,
        n_robots: int = 1,
        lane_spacing_m: float | None = None,
    ) -> None:
        check_arena_motion(arena, motion)
        if not 0 <= robot < n_robots:
            raise ValueError(f"'robot' must be in [0, n_robots={n_robots!r}) (got {robot!r})")
        self.arena, self.motion = arena, motion
        self.seed, self.robot, self.n_robots = int(seed), int(robot), int(n_robots)
        self.lane_spacing_m = 2.0 * motion.epsilon_m if lane_spacing_m is None else lane_spacing_m
        self.part = partition(arena, self.n_robots)[self.robot]
        self.sweep = boustrophedon(self.part, self.lane_spacing_m)  # validates the spacing
        self.path_: np.ndarray | None = None
        self.cum_: np.ndarray | None = None
        self.cursor_m_ = 0.0
        self.vertex_ = 0  # index of the path vertex at or before the cursor
        self.laps_ = 0

    def _set_path(self, path: np.ndarray) -> None:
        self.path_ = _dedupe(path)
        seg = np.linalg.norm(np.diff(self.path_, axis=0), axis=1)
        self.cum_ = np.concatenate([[0.0], np.cumsum(seg)])
        self.cursor_m_, self.vertex_ = 0.0, 0

    def _start(self, position: np.ndarray) -> None:
        s = self.sweep
        n_lanes = len(s) // 2
        # the four ways in: as built, reversed, and both mirrored along the lanes
        mirror = s.copy()
        mirror[::2], mirror[1::2] = s[1::2], s[::2]
        options = [s, s[::-1], mirror, mirror[::-1]] if n_lanes > 0 else [s]
        best = min(options, key=lambda p: float(np.linalg.norm(p[0] - position)))
        self.sweep = best
        self._set_path(np.vstack([position, best]))

    def _point(self, c: float) -> np.ndarray:
        i = min(int(np.searchsorted(self.cum_, c, side="right")) - 1, len(self.cum_) - 2)
        i = max(i, 0)
        seg = self.cum_[i + 1] - self.cum_[i]
        u = 0.0 if seg <= 0 else (c - self.cum_[i]) / seg
        return self.path_[i] + min(max(u, 0.0), 1.0) * (self.path_[i + 1] - self.path_[i])

    def decide(self, state: DecisionState) -> Decision:
        """The next point along the path, at most V·T ahead and not past the next vertex."""
        reach = self.motion.speed_mps * state.horizon_s
        position = self.arena.clip(np.asarray(state.position, dtype=float))
        if self.path_ is None:
            self._start(position)
        here = self._point(self.cursor_m_)
        gap = float(np.linalg.norm(here - position))
        if gap > 1e-6:  # off the path: go back to the cursor first
            wp = here if gap <= reach else position + (here - position) * (reach / gap)
            return Decision(waypoint=wp, info={"progress": self._progress(), "rejoin": 1.0})
        if self.cursor_m_ >= self.cum_[-1] - 1e-12:  # sweep done: sweep back
            self.sweep = self.sweep[::-1].copy()
            self._set_path(self.sweep)
            self.laps_ += 1
        while self.cum_[self.vertex_ + 1] <= self.cursor_m_ + 1e-12:
            self.vertex_ += 1
        self.cursor_m_ = min(self.cursor_m_ + reach, float(self.cum_[self.vertex_ + 1]))
        wp = self._point(self.cursor_m_)
        return Decision(waypoint=wp, info={"progress": self._progress(), "rejoin": 0.0})

    def _progress(self) -> float:
        return float(self.laps_ + self.cursor_m_ / self.cum_[-1])
