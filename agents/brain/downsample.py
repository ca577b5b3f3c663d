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

:class:`IncrementalThinner` applies the same rule to a growing observation log without a pass
over all of it per decision: it re-thins only the set it kept last time, the rows added since
and every stored point within the near radius (found in a bucket grid), so the cost follows
``n_max`` and the new rows, not the mission's length.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["IncrementalThinner", "downsample", "grid_cells"]


def grid_cells(X: np.ndarray, n_side: int) -> np.ndarray:
    """Cell index of each point on an ``n_side``² grid over the bounding box of X."""
    X = np.asarray(X, dtype=np.float64)
    lo, hi = X.min(axis=0), X.max(axis=0)
    span = np.where(hi - lo > 0, hi - lo, 1.0)
    ij = np.minimum(((X - lo) / span * n_side).astype(np.int64), n_side - 1)
    return ij[:, 0] * n_side + ij[:, 1]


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
    # water filling: the largest quota q with sum(min(count, q)) <= budget
    # (filling the cells in increasing count: after the i-th, q = c_i and the cells used hold
    # Σ_{l≤i} c_l + (G-1-i)·c_i, nondecreasing in i; stop before the first that exceeds budget)
    c_sorted = np.sort(counts)
    G = c_sorted.size
    used_at = np.cumsum(c_sorted) + (G - 1 - np.arange(G)) * c_sorted
    filled = int(np.searchsorted(used_at, budget, side="right"))
    q = int(c_sorted[filled - 1]) if filled else 0
    used = int(used_at[filled - 1]) if filled else 0
    remaining_cells = G - filled
    extra_q = (budget - used) // remaining_cells if remaining_cells else 0
    q += extra_q
    used += extra_q * remaining_cells
    leftover = budget - used
    # uncovered cells first (coverage), then by cell index; one extra point each from leftover,
    # to the first cells in that rank that have more than q points
    rank = np.lexsort((uniq, covered[uniq]))
    k = np.minimum(counts, q)
    fuller = rank[counts[rank] > q]
    k[fuller[:leftover]] += 1
    # in each cell, k points evenly spaced in index order (_evenly, for all cells at once)
    gid = np.repeat(np.arange(k.size), k)
    j = np.arange(gid.size) - np.repeat(np.cumsum(k) - k, k)
    pos = np.floor((j + 0.5) * counts[gid] / k[gid]).astype(np.int64)
    keep[order[starts[gid] + pos]] = True
    return np.flatnonzero(keep)


class IncrementalThinner:
    """``downsample`` for an append-only log, at a cost independent of the log's length.

    Each call thins the union of: the indices kept by the previous call, the rows appended since,
    and every row within ``near_radius_m`` of ``position`` (so the near zone is at full
    resolution as with ``downsample`` over the whole log; such rows are found in a bucket grid
    of side ``bucket_m``, fixed by the first near radius seen). The far field is thinned from
    what was kept before: a point dropped once does not come back unless the robot comes near
    it again. Deterministic: the result depends only on the sequence of calls.

    If the log is not the previous one extended (fewer rows than seen, or a changed last seen
    row), the state is rebuilt from the whole log.

    Args:
        n_max: budget (≥ 1).
    """

    def __init__(self, n_max: int) -> None:
        if n_max < 1:
            raise ValueError(f"'n_max' must be >= 1 (got {n_max})")
        self.n_max = int(n_max)
        self._reset()

    def _reset(self) -> None:
        self.n_seen_ = 0
        self.kept_ = np.zeros(0, dtype=np.int64)
        self._last: np.ndarray | None = None
        self._bucket_m: float | None = None
        self._buckets: dict[tuple[int, int], list[np.ndarray]] = {}

    def _add_to_buckets(self, X: np.ndarray, start: int) -> None:
        if self._bucket_m is None or X.shape[0] == start:
            return
        ij = np.floor(X[start:] / self._bucket_m).astype(np.int64)
        order = np.lexsort((ij[:, 1], ij[:, 0]))
        keys, first = np.unique(ij[order], axis=0, return_index=True)
        bounds = np.append(first, order.size)
        for (i, j), a, b in zip(keys.tolist(), bounds[:-1], bounds[1:], strict=True):
            self._buckets.setdefault((i, j), []).append(np.sort(order[a:b]) + start)

    def _near(self, X: np.ndarray, position: np.ndarray, radius: float) -> np.ndarray:
        if self._bucket_m is None:
            self._bucket_m = float(radius)
            self._add_to_buckets(X, 0)
        c = self._bucket_m
        i0, j0 = (int(v) for v in np.floor((position - radius) / c))
        i1, j1 = (int(v) for v in np.floor((position + radius) / c))
        parts = [
            a
            for i in range(i0, i1 + 1)
            for j in range(j0, j1 + 1)
            for a in self._buckets.get((i, j), ())
        ]
        if not parts:
            return np.zeros(0, dtype=np.int64)
        idx = np.concatenate(parts)
        d2 = ((X[idx] - position) ** 2).sum(axis=1)
        return idx[d2 <= radius * radius]

    def update(
        self, X: np.ndarray, position: np.ndarray | None = None, near_radius_m: float = 0.0
    ) -> np.ndarray:
        """Indices (sorted) of at most ``n_max`` rows of the log X to keep now.

        Args:
            X: every observation input so far, shape (n, 2), oldest first.
            position, near_radius_m: as for :func:`downsample`.
        """
        X = np.asarray(X, dtype=np.float64)
        n = X.shape[0]
        seen = self.n_seen_
        if n < seen or (seen and not np.array_equal(X[seen - 1], self._last)):
            self._reset()
            seen = 0
        near_on = position is not None and near_radius_m > 0.0
        if near_on and self._bucket_m is not None:
            self._add_to_buckets(X, seen)
        new = np.arange(seen, n)
        self.n_seen_ = n
        self._last = X[n - 1].copy() if n else None
        if n <= self.n_max:
            if near_on and self._bucket_m is None:
                self._near(X, np.asarray(position, dtype=np.float64), near_radius_m)
            self.kept_ = np.arange(n)
            return self.kept_
        parts = [self.kept_, new]
        if near_on:
            parts.append(self._near(X, np.asarray(position, dtype=np.float64), near_radius_m))
        cand = np.unique(np.concatenate(parts))
        if cand.size > self.n_max:
            cand = cand[downsample(X[cand], self.n_max, position, near_radius_m)]
        self.kept_ = cand
        return cand
