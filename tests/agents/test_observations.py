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


def test_logs_sharing_a_store_see_exactly_what_each_was_given_and_keep_it_once() -> None:
    from agents.observations import ObservationStore

    rng = np.random.default_rng(1)
    store = ObservationStore(capacity=4)
    logs = [ObservationLog(capacity=1, store=store) for _ in range(5)]
    given: list[list[tuple]] = [[] for _ in logs]
    delivered = set()
    messages = {
        (s, q): (rng.normal(size=(10, 2)), rng.normal(size=10)) for s in range(5) for q in range(8)
    }
    for (sender, seq), (X, y) in messages.items():
        for r, log in enumerate(logs):
            if r == sender:
                own_X, own_y = X + 0.001, y  # a robot keeps its exact samples, peers the codec's
                log.add(own_X, own_y, True)
                given[r].append((own_X, own_y, True))
            elif rng.random() < 0.7:  # delivered to this robot (faults are per pair)
                log.add(X, y, False, key=(sender, seq))
                given[r].append((X, y, False))
                delivered.add((sender, seq))
    for log, chunks in zip(logs, given, strict=True):
        X, y, own = log.arrays()
        np.testing.assert_array_equal(X, np.concatenate([c[0] for c in chunks]))
        np.testing.assert_array_equal(y, np.concatenate([c[1] for c in chunks]))
        assert own.tolist() == [c[2] for c in chunks for _ in range(len(c[1]))]
        assert log.n_own() == int(own.sum()) and not X.flags.writeable
    # Each message is stored once, whoever got it, plus each robot's own copy of its samples.
    assert len(store) == 10 * len(delivered) + 10 * len(messages)
    assert len(store) < sum(len(log) for log in logs)


def test_a_message_whose_content_differs_from_its_key_is_stored_apart() -> None:
    from agents.observations import ObservationStore

    store = ObservationStore()
    a, b = ObservationLog(store=store), ObservationLog(store=store)
    a.add(np.array([[1.0, 2.0]]), np.array([3.0]), False, key=(0, 1))
    b.add(np.array([[1.0, 2.0]]), np.array([3.0]), False, key=(0, 1))
    assert len(store) == 1  # shared
    b.add(np.array([[9.0, 9.0]]), np.array([9.0]), False, key=(0, 1))  # a forged copy
    assert len(store) == 2
    np.testing.assert_array_equal(b.arrays()[0], [[1.0, 2.0], [9.0, 9.0]])
    np.testing.assert_array_equal(a.arrays()[1], [3.0])


def test_the_arrays_of_a_once_decoded_message_are_taken_without_a_comparison(monkeypatch) -> None:
    """Every robot of a process is handed the same read-only arrays of a decoded Plan: the logs
    must pass those very objects to the store, which then recognises them by identity (the
    issue-11 profile at 100 robots found every delivery compared element by element)."""
    import agents.observations as observations

    store = observations.ObservationStore()
    X, y = np.array([[1.0, 2.0], [3.0, 4.0]]), np.array([5.0, 6.0])
    X.setflags(write=False)
    y.setflags(write=False)
    logs = [ObservationLog(store=store) for _ in range(3)]
    logs[0].add(X, y, False, key=(7, 1))

    def compared(*_args, **_kwargs):
        raise AssertionError("the same decoded arrays were compared")

    monkeypatch.setattr(observations.np, "array_equal", compared)
    monkeypatch.setattr(observations, "_checked", compared)
    for log in logs[1:]:
        log.add(X, y, False, key=(7, 1))
    monkeypatch.undo()
    assert len(store) == 2
    for log in logs:
        np.testing.assert_array_equal(log.arrays()[0], X)
        np.testing.assert_array_equal(log.arrays()[1], y)
