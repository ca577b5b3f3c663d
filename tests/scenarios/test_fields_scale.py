"""Fields at the documented limit (10,000 peaks): bounded memory, the same numbers as before."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from scenarios import GaussianMixtureField, load_scenario
from scenarios.fields import CHUNK_TERMS, MAX_STARTS
from scenarios.schema import MAX_PEAKS


def _many_peaks(n: int = MAX_PEAKS, seed: int = 0) -> GaussianMixtureField:
    rng = np.random.default_rng(seed)
    centers = rng.uniform(0.0, 2.4, (n, 2))
    amplitudes = rng.uniform(0.1, 1.0, n)
    sigmas = rng.uniform(0.05, 0.6, n)
    peaks = [
        (tuple(c), float(a), float(s)) for c, a, s in zip(centers, amplitudes, sigmas, strict=True)
    ]
    return GaussianMixtureField(peaks, [[0.0, 2.4], [0.0, 2.4]])


def test_a_10000_peak_field_on_the_100x100_grid_stays_small():
    f = _many_peaks()
    tracemalloc.start()
    try:
        g = f.grid(100)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    # One pass would hold points x peaks x 2 offsets: 10^4 x 10^4 x 16 B = 1.6 GB (3 GB measured).
    assert peak < 32 * 2**20, f"{peak / 2**20:.1f} MiB"
    assert g.values.shape == (100, 100) and np.all(np.isfinite(g.values))


def test_chunks_change_no_bit():
    f = _many_peaks(2_000, seed=3)
    pts = np.random.default_rng(4).uniform(-1.0, 3.4, (3 * CHUNK_TERMS // 2_000 + 7, 2))
    reference = f._terms(pts)[1].sum(axis=-1)  # the one-pass formula, all terms at once
    assert np.array_equal(f.value(pts), reference)
    assert np.array_equal(f.value(pts.reshape(-1, 1, 2))[:, 0], reference)
    assert np.array_equal(f.gradient(pts[:5]), np.stack([f.gradient(p) for p in pts[:5]]))


def test_builtin_fields_evaluate_as_the_one_pass_formula():
    for name in ("case1", "case2", "case3", "case4"):
        f = GaussianMixtureField.from_scenario(load_scenario(name))
        pts = np.random.default_rng(0).uniform(-30.0, 30.0, (4_000, 2))
        assert np.array_equal(f.value(pts), f._terms(pts)[1].sum(axis=-1)), name


@pytest.mark.slow
def test_source_of_a_10000_peak_field_is_a_maximum_above_every_grid_node():
    f = _many_peaks()
    assert len(f._starts()) > MAX_STARTS  # the capped path
    loc, value = f.global_source()
    g = f.grid(61)
    assert value >= g.values.max()
    assert np.all(loc >= f.lower) and np.all(loc <= f.upper)
    assert np.linalg.norm(f.gradient(loc)) < 1e-6 * float(np.max(f.amplitudes / f.sigmas))
