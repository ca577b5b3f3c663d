"""The acquisition (Eqs. 8-13) against brute force: dense quadrature, dense grids."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agents.brain.acquisition import (
    _ray_gain,
    expected_source,
    maximize_acquisition,
    path_gain,
    pseudo_inputs,
    ray_lengths,
    source_term,
)
from agents.brain.gp import GaussianProcess
from transport.geometry import Arena

ARENA = Arena(((0.0, 2.4), (0.0, 2.4)))


def _field(X):
    # case 2 (inline: agents never import scenarios)
    X = np.atleast_2d(X)
    return np.exp(-((X - [1.9, 2.3]) ** 2).sum(1) / (2 * 1.224744871391589**2)) + 0.5 * np.exp(
        -((X - [1.5, 0.5]) ** 2).sum(1) / (2 * 0.25)
    )


@pytest.fixture(scope="module")
def gp():
    rng = np.random.default_rng(0)
    X = rng.uniform(0.0, 2.4, size=(80, 2))
    return GaussianProcess(0.6, 1.0, 1e-4, length_scale_bounds=(0.2, 7.0)).fit(X, _field(X))


def test_source_term():
    assert source_term(np.array([1.0, 2.0]), np.array([1.0, 2.0])) == 1.0
    assert source_term(np.array([[0.0, 0.0]]), np.array([3.0, 4.0]))[0] == pytest.approx(1 / 26)


def test_ray_lengths_reach_the_boundary():
    dirs = np.array([[1.0, 0.0], [0.0, -1.0], [math.sqrt(0.5), math.sqrt(0.5)]])
    lengths = ray_lengths(np.array([0.4, 1.0]), dirs, ARENA)
    np.testing.assert_allclose(lengths, [2.0, 1.0, 1.4 * math.sqrt(2)])


def test_path_gain_converges_to_dense_quadrature(gp):
    vm = gp.with_pseudo_inputs(np.array([[1.0, 1.0], [1.1, 1.0]]))
    start = np.array([0.3, 0.4])
    ends = np.array([[1.3, 0.4], [0.3, 1.4], [1.0, 1.1], [0.5, 0.45]])
    dense = path_gain(vm, start, ends, n_nodes=2001)
    # the dense rule itself has converged (trapezoid error ∝ h²)
    np.testing.assert_allclose(path_gain(vm, start, ends, n_nodes=4001), dense, atol=1e-7)
    # the default 17-node rule: error well below the differences that matter (~1e-2)
    np.testing.assert_allclose(path_gain(vm, start, ends), dense, atol=2e-3)
    assert np.all((dense >= 0) & (dense <= 1))


def test_ray_gain_cumulative_trapezoid_matches_dense(gp):
    vm = gp.with_pseudo_inputs(None)
    start = np.array([1.0, 1.0])
    ang = np.linspace(0, 2 * math.pi, 9, endpoint=False)
    dirs = np.stack([np.cos(ang), np.sin(ang)], 1)
    lengths = np.minimum(ray_lengths(start, dirs, ARENA), 1.0)
    pts, g = _ray_gain(vm, start, dirs, lengths, 12)
    dense = path_gain(vm, start, pts.reshape(-1, 2), n_nodes=2001).reshape(g.shape)
    np.testing.assert_allclose(g, dense, atol=3e-3)


def test_expected_source_matches_dense_grid_argmax(gp):
    xs = np.linspace(0.0, 2.4, 481)  # 5 mm grid
    M = gp.predict_mean_grid(xs, xs)
    i, j = np.unravel_index(int(np.argmax(M)), M.shape)
    x_star, mu_star = expected_source(gp, ARENA)
    assert mu_star >= M[i, j] - 1e-12
    assert np.linalg.norm(x_star - [xs[i], xs[j]]) <= 0.005 * math.sqrt(2) + 1e-9
    assert mu_star == pytest.approx(gp.predict(x_star)[0], rel=1e-12)


def test_pseudo_inputs_at_sample_spacing():
    P = pseudo_inputs(np.array([[[0.0, 0.0], [1.0, 0.0]], [[1.0, 1.0], [1.0, 1.25]]]), 0.1)
    assert P.shape == (10 + 3, 2)
    np.testing.assert_allclose(P[:10, 0], np.arange(1, 11) / 10)
    np.testing.assert_allclose(P[10:, 1], [1.1, 1.2, 1.25])
    assert pseudo_inputs(np.zeros((0, 2, 2)), 0.1).shape == (0, 2)


def _pseudo_inputs_one_by_one(segments, spacing_m):
    """The definition, one segment at a time (the loop the vectorised version replaced)."""
    out = []
    for a, b in np.asarray(segments, dtype=np.float64).reshape(-1, 2, 2):
        length = float(np.hypot(*(b - a)))
        if length <= 1e-12:
            out.append(b[None, :])
            continue
        u = np.arange(1, math.floor(length / spacing_m + 1e-9) + 1) * spacing_m / length
        if u.size == 0 or u[-1] < 1.0 - 1e-9:
            u = np.append(u, 1.0)
        out.append(a + u[:, None] * (b - a))
    return np.vstack(out) if out else np.zeros((0, 2))


@pytest.mark.parametrize("seed", range(5))
def test_pseudo_inputs_equal_the_one_segment_definition_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    a = rng.uniform(-20.0, 20.0, (300, 2))
    ang = rng.uniform(0.0, 2.0 * math.pi, 300)
    length = rng.choice([0.0, 1e-13, 0.05, 0.1, 0.3, 1.0, 0.7 + 1e-12], 300)
    length = np.where(rng.uniform(size=300) < 0.5, length, rng.uniform(0.0, 1.5, 300))
    b = a + length[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    b[::17] = a[::17]  # segments of zero length
    segs = np.stack([a, b], axis=1)
    for spacing in (0.1, 0.07, 1.0):
        np.testing.assert_array_equal(
            pseudo_inputs(segs, spacing), _pseudo_inputs_one_by_one(segs, spacing)
        )


def test_goes_to_x_star_when_it_is_within_reach(gp):
    vm = gp.with_pseudo_inputs(None)
    pos, star = np.array([1.0, 1.0]), np.array([1.3, 1.4])
    res = maximize_acquisition(vm, star, pos, 1.0, ARENA, alpha=1.0, min_step_m=0.1)
    np.testing.assert_allclose(res.waypoint, star, atol=1e-12)
    assert res.h == pytest.approx(1.0)


def test_exploratory_step_when_the_best_step_is_too_short(gp):
    vm = gp.with_pseudo_inputs(None)
    pos = np.array([1.0, 1.0])
    res = maximize_acquisition(vm, pos.copy(), pos, 1.0, ARENA, alpha=1.0, min_step_m=0.1)
    assert res.exploratory
    assert np.linalg.norm(res.waypoint - pos) == pytest.approx(1.0)


states = st.tuples(
    st.floats(-0.5, 2.9),
    st.floats(-0.5, 2.9),
    st.floats(0.0, 1.0),
    st.floats(0.01, 3.0),
    st.floats(0.0, 1.0),
    st.floats(0.0, 2.4),
    st.floats(0.0, 2.4),
)


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(states)
def test_waypoint_inside_disc_and_arena(gp, s):
    px, py, alpha, reach, phase, sx, sy = s
    pos = ARENA.clip(np.array([px, py]))
    vm = gp.with_pseudo_inputs(np.array([[1.2, 1.2], [1.3, 1.2]]))
    res = maximize_acquisition(
        vm, np.array([sx, sy]), pos, reach, ARENA, alpha=alpha, min_step_m=0.1, phase=phase
    )
    assert np.linalg.norm(res.waypoint - pos) <= reach + 1e-9
    assert ARENA.contains(res.waypoint, tol=0.0).all()
    assert np.isfinite(res.value)


def _lbfgsb_polish(gp, starts, lo, hi):
    """The reference: scipy's L-BFGS-B on -μ with its gradient from each start, best result."""
    from scipy.optimize import minimize

    best = None
    for s in starts:
        res = minimize(
            lambda z: tuple(-v for v in gp.predict_mean_grad(z)),
            s,
            jac=True,
            method="L-BFGS-B",
            bounds=list(zip(lo, hi, strict=True)),
            options={"ftol": 1e-15, "gtol": 1e-10, "maxiter": 500},
        )
        if best is None or -res.fun > best[1]:
            best = (res.x, -res.fun)
    return best


@pytest.mark.parametrize("shift", [(0.0, 0.0), (1.5, 1.5)])  # (1.5, 1.5): maximum off the arena
def test_newton_ascent_matches_lbfgsb_inside_and_on_the_boundary(shift):
    from agents.brain.acquisition import _newton_ascent

    rng = np.random.default_rng(3)
    X = rng.uniform(0.0, 2.4, size=(60, 2))
    y = _field(X) if shift == (0.0, 0.0) else np.exp(-((X - [3.2, 3.0]) ** 2).sum(1) / 2.0)
    g = GaussianProcess(0.6, 1.0, 1e-4, length_scale_bounds=(0.2, 7.0)).fit(X, y)
    lo, hi = ARENA.lower, ARENA.upper
    starts = rng.uniform(0.0, 2.4, size=(6, 2))
    Z, mu = _newton_ascent(g, starts, lo, hi, radius=0.1, tol_m=1e-9)
    ref_x, ref_v = _lbfgsb_polish(g, starts, lo, hi)
    k = int(np.argmax(mu))
    assert mu[k] >= ref_v - 1e-12
    assert np.linalg.norm(Z[k] - ref_x) <= 1e-5
    assert np.all((lo <= Z) & (hi >= Z))
    # every start ends at a stationary point of the box-constrained problem
    for z, m in zip(Z, mu, strict=True):
        _, grad = g.predict_mean_grad(z)
        free = ~(((z <= lo) & (grad < 0)) | ((z >= hi) & (grad > 0)))
        assert np.all(np.abs(grad[free]) <= 1e-6 * max(1.0, abs(m)))
    if shift != (0.0, 0.0):
        np.testing.assert_allclose(Z[k], hi, atol=1e-12)  # the corner


def test_newton_ascent_from_where_the_gradient_underflows_stays_finite():
    # Starts ~37 length scales from the data: |∇μ| is a subnormal number, so r / |∇μ| overflows;
    # the step must still go along the gradient (or nowhere), never become NaN.
    from agents.brain.acquisition import _newton_ascent

    X = np.array([[0.0, 0.0], [0.5, 0.2], [0.2, 0.6]])
    y = np.array([1.0, 0.8, 0.5])
    g = GaussianProcess(1.0, 1.0, 1e-4, length_scale_bounds=(1.0, 1.0)).fit(X, y)
    lo, hi = np.array([-50.0, -50.0]), np.array([50.0, 50.0])
    starts = np.array([[38.4, 0.0], [0.0, -38.0], [38.45, 0.1]])
    _, grad = g.predict_mean_grad(starts[0])
    assert 0.0 < np.hypot(*grad) < 1e-309  # the case under test: 0.5 / |g| overflows
    with np.errstate(over="raise", invalid="raise"):
        Z, mu = _newton_ascent(g, starts.copy(), lo, hi, radius=0.5, tol_m=1e-6)
    assert np.isfinite(Z).all() and np.isfinite(mu).all()
    assert np.all((lo <= Z) & (hi >= Z))
