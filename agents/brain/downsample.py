"""Deterministic spatial thinning of the observation set to ``n_max`` points (Alg. 2, line 5).

Two tiers:

1. Points within ``near_radius_m`` of the robot are kept at full resolution (the last centimetres
   to the source are resolved there), up to half the budget; if there are more, the closest are
   kept (ties by index); at least 16 points of the budget are left for tier 2.
2. The rest of the budget is spread over a G×G grid on the bounding box of all points
   (G = 4·⌊√budget / 4⌋, at least 4, so G² ≤ budget and a 4×4 coarse grid nests in it): by water
   filling, every occupied cell gets the same quota (or all its points if it has fewer), and the
   points kept in a cell are evenly spaced in index order (i.e. along the path that made them).
   Every occupied cell keeps at least one point (for ``n_max`` ≥ 16).

Pure and deterministic: the result depends only on the inputs, ties broken by index.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["downsample", "grid_cells"]


def grid_cells(X: np.ndarray, n_side: int) -> np.ndarray:
    """Cell index of each point on an ``n_side``² grid over the bounding box of X."""
    X = np.asarray(X, dtype=np.float64)
    lo, hi = X.min(axis=0), X.max(axis=0)
    span = np.where(hi - lo > 0, hi - lo, 1.0)
    ij = np.minimum(((X - lo) / span * n_side).astype(np.int64), n_side - 1)
    return ij[:, 0] * n_side + ij[:, 1]


def _evenly(idx: np.ndarray, k: int) -> np.ndarray:
    if k >= idx.size:
        return idx
    pos = np.floor((np.arange(k) + 0.5) * idx.size / k).astype(np.int64)
    return idx[pos]


def downsample(
    X: np.ndarray,
    n_max: int,
    position: np.ndarray | None = None,
    near_radius_m: float = 0.0,
) -> np.ndarray:
    """Indices (sorted) of at most ``n_max`` rows of X to keep.

    Args:
        X: observation inputs, shape (n, 2).
        n_max: budget (≥ 1).
        position: the robot's position; with ``near_radius_m`` > 0, nearby points are kept first.
        near_radius_m: radius of the full-resolution zone.

    Raises:
        ValueError: ``n_max`` < 1.
    """
    if n_max < 1:
        raise ValueError(f"'n_max' must be >= 1 (got {n_max})")
    X = np.asarray(X, dtype=np.float64)
    n = X.shape[0]
    if n <= n_max:
        return np.arange(n)
    keep = np.zeros(n, dtype=bool)
    if position is not None and near_radius_m > 0.0:
        d2 = ((X - np.asarray(position, dtype=np.float64)) ** 2).sum(axis=1)
        near = np.flatnonzero(d2 <= near_radius_m**2)
        cap = max(0, min(n_max // 2, n_max - 16))  # leave the 4×4 coarse grid its 16 cells
        if near.size > cap:
            near = near[np.argsort(d2[near], kind="stable")[:cap]]
        keep[near] = True
    budget = n_max - int(keep.sum())
    g = max(4, 4 * int(math.isqrt(budget) // 4))
    while g > 4 and g * g > budget:
        g -= 4
    cells = grid_cells(X, g)
    rest = np.flatnonzero(~keep)
    covered = np.zeros(g * g, dtype=bool)
    covered[cells[keep]] = True
    order = rest[np.argsort(cells[rest], kind="stable")]
    uniq, starts, counts = np.unique(cells[order], return_index=True, return_counts=True)
    groups = [order[s : s + c] for s, c in zip(starts, counts, strict=True)]
    # water filling: the largest quota q with sum(min(count, q)) <= budget
    c_sorted = np.sort(counts)
    q, used, remaining_cells = 0, 0, len(counts)
    for c in c_sorted:
        step = int(c) - q
        if used + step * remaining_cells > budget:
            break
        used += step * remaining_cells
        q = int(c)
        remaining_cells -= 1
    extra_q = (budget - used) // remaining_cells if remaining_cells else 0
    q += extra_q
    used += extra_q * remaining_cells
    leftover = budget - used
    # uncovered cells first (coverage), then by cell index; one extra point each from leftover
    rank = np.lexsort((uniq, covered[uniq]))
    for r in rank:
        grp = groups[r]
        k = min(grp.size, q)
        if leftover > 0 and grp.size > k:
            k += 1
            leftover -= 1
        keep[_evenly(grp, k)] = True
    return np.flatnonzero(keep)
