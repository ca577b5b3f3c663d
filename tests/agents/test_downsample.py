"""Down-sampling: budget, determinism, coverage, full resolution near the robot."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.brain.downsample import IncrementalThinner, downsample, grid_cells


def _paths(n_paths=8, legs=30, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_paths):
        p = rng.uniform(-20, 20, 2)
        for _ in range(legs):
            a = rng.uniform(0, 2 * np.pi)
            q = np.clip(p + np.array([np.cos(a), np.sin(a)]), -24, 24)
            out.append(p + (np.arange(1, 11) / 10)[:, None] * (q - p))
            p = q
    return np.vstack(out)


def test_small_sets_are_kept_whole():
    X = _paths(1, 3)
    np.testing.assert_array_equal(downsample(X, 400), np.arange(len(X)))


def test_budget_sorted_unique_and_deterministic():
    X = _paths()
    a = downsample(X, 400, X[-1], 2.0)
    b = downsample(X.copy(), 400, X[-1].copy(), 2.0)
    np.testing.assert_array_equal(a, b)
    assert len(a) <= 400 and len(a) >= 390
    assert np.all(np.diff(a) > 0)


@pytest.mark.parametrize("n_max", [50, 137, 400])
def test_every_occupied_coarse_cell_keeps_a_point(n_max):
    X = _paths(seed=n_max)
    keep = downsample(X, n_max, X[-1], 2.0)
    for side in (4, 8):
        if side * side > n_max // 2:
            continue
        cells = grid_cells(X, side)
        assert set(cells[keep]) == set(cells)


def test_points_near_the_robot_kept_at_full_resolution():
    X = _paths()
    pos = X[-1]
    keep = set(downsample(X, 400, pos, 2.0).tolist())
    near = np.flatnonzero(((X - pos) ** 2).sum(1) <= 4.0)
    assert len(near) <= 200
    assert set(near.tolist()) <= keep


def test_near_zone_is_capped_at_half_the_budget():
    X = np.vstack([np.random.default_rng(1).normal(0, 0.1, (600, 2)), _paths(2, 20)])
    keep = downsample(X, 400, np.zeros(2), 2.0)
    assert len(keep) <= 400
    assert set(grid_cells(X, 4)[keep]) == set(grid_cells(X, 4))


def test_bad_budget():
    with pytest.raises(ValueError, match="n_max"):
        downsample(np.zeros((3, 2)), 0)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(16, 300), st.integers(1, 1200))
def test_property_budget_and_coverage(seed, n_max, n):
    X = np.random.default_rng(seed).uniform(-5, 5, (n, 2))
    keep = downsample(X, n_max, X[0], 1.0)
    assert len(keep) == min(n, n_max) or len(keep) <= n_max
    assert len(np.unique(keep)) == len(keep)
    if n > n_max:
        cells = grid_cells(X, 4)
        assert set(cells[keep]) == set(cells)


def _reference_downsample(X, n_max, position=None, near_radius_m=0.0):
    """The original per-cell loop (before vectorisation), kept as the reference."""
    import math

    X = np.asarray(X, dtype=np.float64)
    n = X.shape[0]
    if n <= n_max:
        return np.arange(n)
    keep = np.zeros(n, dtype=bool)
    if position is not None and near_radius_m > 0.0:
        d2 = ((X - np.asarray(position, dtype=np.float64)) ** 2).sum(axis=1)
        near = np.flatnonzero(d2 <= near_radius_m**2)
        cap = max(0, min(n_max // 2, n_max - 16))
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
    q, used, remaining = 0, 0, len(counts)
    for c in np.sort(counts):
        step = int(c) - q
        if used + step * remaining > budget:
            break
        used += step * remaining
        q = int(c)
        remaining -= 1
    extra = (budget - used) // remaining if remaining else 0
    q += extra
    used += extra * remaining
    leftover = budget - used
    for r in np.lexsort((uniq, covered[uniq])):
        grp = groups[r]
        k = min(grp.size, q)
        if leftover > 0 and grp.size > k:
            k += 1
            leftover -= 1
        if k < grp.size:
            grp = grp[np.floor((np.arange(k) + 0.5) * grp.size / k).astype(np.int64)]
        keep[grp] = True
    return np.flatnonzero(keep)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000), st.integers(16, 500), st.integers(1, 3000), st.booleans())
def test_vectorised_downsample_equals_the_loop(seed, n_max, n, rounded):
    rng = np.random.default_rng(seed)
    X = np.cumsum(rng.normal(0, 0.1, (n, 2)), axis=0) if seed % 2 else rng.uniform(-5, 5, (n, 2))
    if rounded:  # ties in distance and on cell edges
        X = np.round(X, 1)
    pos, r = X[int(rng.integers(n))], float(rng.uniform(0, 2))
    np.testing.assert_array_equal(
        downsample(X, n_max, pos, r), _reference_downsample(X, n_max, pos, r)
    )


def _mission_log(n_legs=120, robots=5, seed=0):
    """Rows in arrival order: every leg, each robot's 10 samples (as a robot's log grows)."""
    paths = [_paths(1, n_legs, seed=seed + r) for r in range(robots)]
    return np.vstack([p[10 * k : 10 * k + 10] for k in range(n_legs) for p in paths])


def test_incremental_thinner_follows_its_definition():
    X = _mission_log()
    th = IncrementalThinner(200)
    prev = np.zeros(0, dtype=np.int64)
    for n in range(50, len(X) + 1, 50):
        pos = X[n - 10]  # robot 4's latest sample
        keep = th.update(X[:n], pos, 2.0)
        near = np.flatnonzero(((X[:n] - pos) ** 2).sum(1) <= 4.0)  # brute force over the log
        cand = np.unique(np.concatenate([prev, np.arange(n - 50, n), near]))
        want = cand if cand.size <= 200 else cand[downsample(X[cand], 200, pos, 2.0)]
        if n <= 200:
            want = np.arange(n)
        np.testing.assert_array_equal(keep, want)
        assert len(keep) <= 200 and np.all(np.diff(keep) > 0)
        # the near zone is at full resolution, old rows included (up to half the budget)
        if near.size <= 100:
            assert set(near.tolist()) <= set(keep.tolist())
        prev = keep


def test_incremental_thinner_is_deterministic_and_resets_on_a_new_log():
    X = _mission_log(60)
    a, b = IncrementalThinner(150), IncrementalThinner(150)
    for n in range(100, len(X) + 1, 100):
        np.testing.assert_array_equal(
            a.update(X[:n], X[n - 1], 2.0), b.update(X[:n].copy(), X[n - 1], 2.0)
        )
    Y = X[::-1].copy()  # not an extension of what it saw: start over
    fresh = IncrementalThinner(150)
    np.testing.assert_array_equal(a.update(Y, Y[-1], 2.0), fresh.update(Y, Y[-1], 2.0))
    with pytest.raises(ValueError, match="n_max"):
        IncrementalThinner(0)
