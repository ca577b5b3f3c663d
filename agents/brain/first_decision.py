"""Alg. 1, takeFirstDecision: the uninformed fan-out over the initial feasible direction range."""

from __future__ import annotations

import math

import numpy as np

from transport.geometry import Arena

__all__ = ["first_heading_deg", "first_waypoint"]


def first_heading_deg(robot: int, n_robots: int, spread_deg: float) -> float:
    """Alg. 1's heading θ for robot ``robot`` (0-based; the paper's r = robot + 1).

    θ = r·Δθ/N_r when Δθ = 360° (N_r evenly spaced directions, the last at 360°), otherwise
    θ = r·Δθ/(N_r + 1), which places every robot strictly inside (0, Δθ): for case 2 (Δθ = 90°,
    N_r = 5) the headings are 15°, 30°, 45°, 60°, 75°.

    Raises:
        ValueError: ``robot`` not in [0, n_robots).
    """
    if not 0 <= robot < n_robots:
        raise ValueError(f"'robot' must be in [0, {n_robots}) (got {robot})")
    r = robot + 1
    if math.isclose(spread_deg, 360.0):
        return r * spread_deg / n_robots
    return r * spread_deg / (n_robots + 1)


def first_waypoint(
    robot: int,
    n_robots: int,
    start: np.ndarray,
    spread_deg: float,
    speed_mps: float,
    horizon_s: float,
    arena: Arena,
) -> np.ndarray:
    """Alg. 1: x¹ = x⁰ + d(cos θ, sin θ) with d = V·T, projected into the arena.

    The projection onto the box never lengthens the step, so the waypoint stays within V·T.
    """
    theta = math.radians(first_heading_deg(robot, n_robots, spread_deg))
    d = speed_mps * horizon_s
    start = arena.clip(np.asarray(start, dtype=np.float64))
    return arena.clip(start + d * np.array([math.cos(theta), math.sin(theta)]))
