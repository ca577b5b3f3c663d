"""The variance on the reachable disc from the kernel's expansion, against the direct solve,
against scikit-learn, against its own remainder bound, and inside the acquisition."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

import agents.brain.acquisition as acquisition
from agents.brain.disc_variance import (
    ENTRY_TOL,
    MAX_DEGREE,
    _exponents,
    _monomials,
    disc_variance,
    expansion_degree,
)
from agents.brain.gp import GaussianProcess
from transport.geometry import Arena


def _field(X):
    return np.exp(-((X - [1.5, 0.8]) ** 2).sum(1) / 0.5) + 0.5 * np.exp(
        -((X - [0.4, 1.9]) ** 2).sum(1) / 0.2
    )


def _model(ell, sn2, n=120, m=15, seed=0, size=2.4):
    rng = np.random.default_rng(seed)
    X = rng.uniform(0.0, size, (n, 2))
    gp = GaussianProcess(ell, 1.3, sn2, min_points_for_mle=10**9, noise_var_bounds=(1e-9, 1))
    gp.fit(X, _field(X))
    P = rng.uniform(0.0, size, (m, 2)) if m else None
    return gp, gp.with_pseudo_inputs(P)


def _in_disc(centre, radius, k, seed=1):
    rng = np.random.default_rng(seed)
    r = radius * np.sqrt(rng.uniform(0.0, 1.0, k))
    a = rng.uniform(0.0, 2.0 * math.pi, k)
    rim = radius * np.stack([np.cos(a[:16]), np.sin(a[:16])], axis=1)  # on the boundary too
    pts = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
    return centre + np.vstack([[0.0, 0.0], pts, rim])


@pytest.mark.parametrize("ell, sn2, m", [(0.5, 1e-4, 15), (0.9, 1e-6, 0), (1.5, 1e-2, 40)])
@pytest.mark.parametrize("centre", [[1.2, 1.2], [0.0, 2.4]])
@pytest.mark.parametrize("frac", [0.1, 0.35])  # the disc's radius over ℓ: low and high degrees
def test_equals_the_direct_solve_and_scikit_learn(ell, sn2, m, centre, frac):
    gp, vm = _model(ell, sn2, m=m)
    centre = np.asarray(centre, dtype=float)
    radius = frac * ell
    dv = disc_variance(vm, centre, radius)
    assert dv is not None and 1 <= dv.degree <= MAX_DEGREE
    pts = _in_disc(centre, radius, 300)
    got = dv.variance_normalized(pts)
    np.testing.assert_allclose(got, vm.variance_normalized(pts), rtol=0, atol=1e-12)
    # the oracle: the pseudo-inputs as noisy observations (their y does not enter σ)
    ell_, sf2, sn2_ = np.exp(gp.theta_)
    A = np.vstack([gp.X_, vm.P])
    kern = C(sf2, "fixed") * RBF(ell_, "fixed") + WhiteKernel(sn2_ + gp.jitter * sf2, "fixed")
    sk = GaussianProcessRegressor(kern, alpha=0.0, optimizer=None).fit(A, np.zeros(len(A)))
    _, cov = sk.predict(pts, return_cov=True)
    latent = np.clip(np.diag(cov) - (sn2_ + gp.jitter * sf2), 0.0, None) / sf2
    np.testing.assert_allclose(got, np.clip(latent, 0.0, 1.0), rtol=0, atol=1e-9)


def test_a_disc_on_the_data_reaches_zero_variance_as_the_direct_solve_does():
    gp, vm = _model(0.8, 1e-6, n=200, m=0)
    centre = gp.X_[17]
    dv = disc_variance(vm, centre, 0.05)
    pts = np.vstack([centre, _in_disc(centre, 0.05, 100)])
    v = dv.variance_normalized(pts)
    assert v[0] < 1e-5
    np.testing.assert_allclose(v, vm.variance_normalized(pts), rtol=0, atol=1e-12)


@pytest.mark.parametrize("rho", [0.02, 0.1, 0.2, 0.3, 0.4])
def test_the_chosen_degree_bounds_every_kernel_entry_and_is_the_smallest(rho):
    rng = np.random.default_rng(3)
    E = rng.uniform(-6.0, 6.0, (400, 2))  # (c - z)/ℓ
    e_norm = np.hypot(E[:, 0], E[:, 1])
    K = expansion_degree(e_norm, rho)
    assert K is not None
    a, b, coef = _exponents(K)
    ang = rng.uniform(0.0, 2.0 * math.pi, 64)
    T = (
        rho
        * np.sqrt(rng.uniform(0.0, 1.0, 64))[:, None]
        * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    )
    # the truncated e^{-|e|²/2} e^{-e·t} against its closed form, every (t, z) pair
    psi = _monomials(E, a, b, coef) * np.exp(-0.5 * (E * E).sum(1))[:, None]
    approx = _monomials(-T, a, b, coef) @ psi.T
    exact = np.exp(-0.5 * (E * E).sum(1))[None, :] * np.exp(-(T @ E.T))
    assert float(np.abs(approx - exact).max()) <= ENTRY_TOL + 1e-15
    if K > 1:  # one degree less does not meet the bound
        u = e_norm * rho
        bound = np.exp(-0.5 * e_norm**2 + u + K * np.log(u) - math.lgamma(K + 1))
        assert float(bound.max()) > ENTRY_TOL


def test_no_expansion_where_the_disc_is_large_against_the_length_scale():
    _, vm = _model(0.1, 1e-4)
    assert disc_variance(vm, np.array([1.2, 1.2]), 1.0) is None  # ρ = 10
    assert expansion_degree(np.array([3.0]), 10.0) is None
    assert expansion_degree(np.linspace(0.0, 8.0, 200), 0.5) is None  # needs a degree above 18
    assert expansion_degree(np.zeros(5), 0.3) == 1  # every point at the centre: exact


def test_points_outside_the_disc_are_refused():
    _, vm = _model(0.8, 1e-4)
    dv = disc_variance(vm, np.array([1.0, 1.0]), 0.1)
    with pytest.raises(ValueError, match="beyond its radius"):
        dv.variance_normalized(np.array([[1.0, 1.2]]))
    with pytest.raises(ValueError, match="centre"):
        dv.variance_on_rays(np.array([1.0, 1.1]), np.array([[1.0, 0.0]]), np.array([0.05]), 4)


@pytest.mark.parametrize("seed", range(12))
def test_the_acquisition_chooses_the_same_waypoint_with_and_without_it(seed, monkeypatch):
    """Over random states (data, peers' pseudo-inputs, position, α) the waypoint the expansion
    leads to is the one the direct solve leads to, and g agrees to rounding."""
    rng = np.random.default_rng(100 + seed)
    arena = Arena(((-24.0, 24.0), (-24.0, 24.0)))
    X = rng.uniform(-24.0, 24.0, (300, 2))
    pos = rng.uniform(-20.0, 20.0, 2)
    X[:120] = pos + rng.normal(0.0, 2.0, (120, 2))  # dense near the robot, as thinning keeps
    X = arena.clip(X)
    y = np.exp(-((X - [21.0, 19.0]) ** 2).sum(1) / 130.0)
    gp = GaussianProcess(6.0, 1.0, 1e-6, min_points_for_mle=10**9).fit(X, y)
    vm = gp.with_pseudo_inputs(rng.uniform(-24.0, 24.0, (int(rng.integers(0, 60)), 2)))
    kw = dict(alpha=float(rng.uniform(0.0, 1.0)), min_step_m=0.1, phase=float(rng.uniform()))
    star = rng.uniform(-24.0, 24.0, 2)
    fast = acquisition.maximize_acquisition(vm, star, pos, 1.0, arena, **kw)
    monkeypatch.setattr(acquisition, "disc_variance", lambda *a: None)
    direct = acquisition.maximize_acquisition(vm, star, pos, 1.0, arena, **kw)
    np.testing.assert_array_equal(fast.waypoint, direct.waypoint)
    assert fast.g == pytest.approx(direct.g, abs=1e-11)
    assert fast.dg == pytest.approx(direct.dg, abs=1e-11)


def test_points_far_beyond_the_kernels_reach_contribute_zero_not_nan():
    gp, _ = _model(0.5, 1e-4, n=60, m=0)
    far = np.vstack([gp.X_, [[1e40, -1e40], [3e5, 2e5]]])  # e^{-|e|²/2} = 0; |e|^K = inf
    gp2 = GaussianProcess(0.5, 1.3, 1e-4, min_points_for_mle=10**9, noise_var_bounds=(1e-9, 1))
    vm2 = gp2.fit(far, _field(far)).with_pseudo_inputs(np.array([[4e40, 4e5]]))
    dv = disc_variance(vm2, np.array([1.2, 1.2]), 0.05)
    pts = _in_disc(np.array([1.2, 1.2]), 0.05, 50)
    got = dv.variance_normalized(pts)
    assert np.isfinite(got).all()
    np.testing.assert_allclose(got, vm2.variance_normalized(pts), rtol=0, atol=1e-12)
