"""The robot's observation log: appends, views that stay valid, and the chunked reference."""

from __future__ import annotations

import numpy as np
import pytest

from agents.observations import ObservationLog


def test_arrays_match_concatenated_chunks_across_growth() -> None:
    rng = np.random.default_rng(0)
    log = ObservationLog(capacity=2)
    chunks = []
    for i in range(200):
        k = int(rng.integers(0, 7))
        X, y, own = rng.normal(size=(k, 2)), rng.normal(size=k), bool(i % 3 == 0)
        log.add(X, y, own)
        chunks.append((X, y, np.full(k, own)))
    X, y, own = log.arrays()
    np.testing.assert_array_equal(X, np.concatenate([c[0] for c in chunks]))
    np.testing.assert_array_equal(y, np.concatenate([c[1] for c in chunks]))
    np.testing.assert_array_equal(own, np.concatenate([c[2] for c in chunks]))
    assert len(log) == len(y)
    assert log.n_own() == int(own.sum())


def test_views_handed_out_survive_later_appends_and_are_read_only() -> None:
    log = ObservationLog(capacity=1)
    log.add(np.array([[1.0, 2.0]]), np.array([3.0]), True)
    X0, y0, own0 = log.arrays()
    for i in range(100):  # forces several reallocations
        log.add(np.array([[float(i), 0.0]]), np.array([float(i)]), False)
    np.testing.assert_array_equal(X0, [[1.0, 2.0]])
    np.testing.assert_array_equal(y0, [3.0])
    assert own0.tolist() == [True]
    with pytest.raises(ValueError):
        y0[0] = 1.0
    X, y, _ = log.arrays()
    assert X.shape == (101, 2) and y.shape == (101,)


def test_empty_log_and_mismatched_lengths() -> None:
    log = ObservationLog()
    X, y, own = log.arrays()
    assert X.shape == (0, 2) and y.shape == (0,) and own.dtype == bool
    assert log.n_own() == 0
    with pytest.raises(ValueError, match="2 positions but 1 values"):
        log.add(np.zeros((2, 2)), np.zeros(1), True)
