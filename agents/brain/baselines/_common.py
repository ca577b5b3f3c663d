"""What every baseline shares: validation, the reach V·T, and reflection off the arena walls."""

from __future__ import annotations

import math

import numpy as np

from agents.brain.policy import MotionSpec
from transport.geometry import Arena

__all__ = ["check_arena_motion", "reflect_step", "unit"]


def check_arena_motion(arena: Arena, motion: MotionSpec) -> None:
    """Reject an arena with no area or a robot that cannot move.

    Raises:
        ValueError: a side of the arena is not > 0, or the speed is not > 0.
    """
    if not np.all(arena.size > 0):
        raise ValueError(f"arena sides must be > 0 (got bounds {arena.bounds!r})")
    if not motion.speed_mps > 0:
        raise ValueError(f"'speed_mps' must be > 0 (got {motion.speed_mps!r})")


def unit(theta: float) -> np.ndarray:
    """The unit vector at angle ``theta`` (radians)."""
    return np.array([math.cos(theta), math.sin(theta)])


def reflect_step(
    arena: Arena, start: np.ndarray, step: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Mirror the segment ``start -> start + step`` off the arena walls.

    The endpoint is folded into the arena coordinate by coordinate (a triangle wave, as a billiard
    ball bounces): the waypoint is where the robot would be after travelling ``|step|`` with
    specular reflections. The fold is 1-Lipschitz and fixes points inside the arena, so for a
    ``start`` inside the arena the waypoint is within ``|step|`` of it, and the straight leg between
    them lies inside the (convex) arena.

    Args:
        arena: the arena (sides > 0).
        start: a point inside the arena, shape (2,).
        step: the displacement, shape (2,).

    Returns:
        ``(end, flip)``: the folded endpoint, and per axis +1 or -1 (-1 when the travel direction
        along that axis was reversed by an odd number of bounces).
    """
    lo, hi, size = arena.lower, arena.upper, arena.size
    e = np.asarray(start, float) + np.asarray(step, float)
    u = (e - lo) / size
    n = np.floor(u)
    frac = u - n
    odd = np.mod(n, 2.0) == 1.0
    folded = lo + np.where(odd, 1.0 - frac, frac) * size
    inside = (e >= lo) & (e <= hi)  # exact where no wall is hit (the fold rounds)
    return arena.clip(np.where(inside, e, folded)), np.where(odd & ~inside, -1.0, 1.0)
