"""Down-sampling: budget, determinism, coverage, full resolution near the robot."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.brain.downsample import downsample, grid_cells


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
