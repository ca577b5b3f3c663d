"""RowLog: a growing float table with a cap, against a plain list of rows."""

from __future__ import annotations

import numpy as np
import pytest

from agents.rowlog import RowLog


@pytest.mark.parametrize("n", [0, 1, 63, 64, 65, 4096, 10_000])
def test_rows_come_back_in_order_across_blocks(n):
    rng = np.random.default_rng(n)
    rows = rng.normal(size=(n, 8))
    log = RowLog(8, cap=20_000, block=1024)
    for row in rows:
        log.append(tuple(row))
    assert len(log) == n and log.over == 0
    out = log.array()
    assert out.shape == (n, 8) and out.dtype == np.float64
    np.testing.assert_array_equal(out, rows)


def test_the_cap_keeps_the_first_rows_and_counts_the_rest():
    log = RowLog(2, cap=5)
    for i in range(9):
        log.append((i, -i))
    assert len(log) == 5 and log.over == 4
    np.testing.assert_array_equal(log.array()[:, 0], [0, 1, 2, 3, 4])


def test_ints_and_floats_are_stored_exactly():
    log = RowLog(3, cap=10)
    log.append((0.1, 999, -1.0))
    assert log.array().tolist() == [[0.1, 999.0, -1.0]]


@pytest.mark.parametrize("chunks", [[0], [5], [70, 3, 200], [1000, 1000, 3000]])
def test_extend_equals_appending_row_by_row(chunks):
    rng = np.random.default_rng(sum(chunks))
    a, b = RowLog(3, cap=4000, block=256), RowLog(3, cap=4000, block=256)
    for n in chunks:
        rows = rng.normal(size=(n, 3))
        a.extend(rows)
        for row in rows:
            b.append(tuple(row))
    assert (len(a), a.over) == (len(b), b.over)
    np.testing.assert_array_equal(a.array(), b.array())
