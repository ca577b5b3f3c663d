"""GaussianProcess against independent references: scikit-learn, finite differences, dense
linear algebra. sklearn is configured with the same fixed kernel: ConstantKernel(σ_f²) ·
RBF(ℓ) + WhiteKernel(σ_n² + j·σ_f²), alpha=0, fitted on our normalised targets; both compute the
same Cholesky-based quantities, so agreement to ~1e-8 (relative) is round-off."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.linalg import cho_factor
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from agents.brain.gp import GaussianProcess, sq_dist


def _field(X):
    return np.exp(-((X - [1.9, 2.3]) ** 2).sum(1) / 3.0) + 0.5 * np.exp(
        -((X - [1.5, 0.5]) ** 2).sum(1) / 0.5
    )


def _data(n=60, seed=0, noise=0.0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(0.0, 2.4, size=(n, 2))
    y = _field(X) + noise * rng.standard_normal(n)
    return X, y


def _fixed(theta, X, y):
    gp = GaussianProcess(*np.exp(theta), min_points_for_mle=10**9, noise_var_bounds=(1e-9, 1))
    return gp.fit(X, y)


def _sk(gp):
    ell, sf2, sn2 = np.exp(gp.theta_)
    kern = C(sf2, "fixed") * RBF(ell, "fixed") + WhiteKernel(sn2 + gp.jitter * sf2, "fixed")
    return GaussianProcessRegressor(kern, alpha=0.0, optimizer=None).fit(gp.X_, gp._yn)


THETAS = [np.log([0.5, 1.0, 1e-4]), np.log([0.9, 2.0, 1e-2]), np.log([0.3, 0.5, 1e-6])]


@pytest.mark.parametrize("theta", THETAS)
def test_lml_and_predictions_match_sklearn(theta):
    X, y = _data()
    gp = _fixed(theta, X, y)
    sk = _sk(gp)
    assert gp.log_marginal_likelihood(gp.theta_, False) == pytest.approx(
        sk.log_marginal_likelihood_value_, rel=1e-8, abs=1e-8
    )
    Xs = np.random.default_rng(5).uniform(-0.2, 2.6, size=(200, 2))
    mean, std = gp.predict(Xs, return_std=True)
    skm, sks = sk.predict(Xs, return_std=True)
    np.testing.assert_allclose(mean, gp.y_mean_ + gp.y_std_ * skm, rtol=1e-8, atol=1e-8)
    # sklearn's std includes the noise variance; ours is the latent std
    _, sf2, sn2 = np.exp(gp.theta_)
    sk_latent = np.sqrt(np.clip(sks**2 - sn2 - gp.jitter * sf2, 0, None)) * gp.y_std_
    np.testing.assert_allclose(std, sk_latent, atol=1e-6)


@pytest.mark.parametrize("theta", THETAS)
def test_gradient_matches_central_differences(theta):
    X, y = _data(80, seed=1, noise=0.01)
    gp = _fixed(theta, X, y)
    _, grad = gp.log_marginal_likelihood(theta)
    h = 1e-6
    fd = [
        (
            gp.log_marginal_likelihood(theta + h * e, False)
            - gp.log_marginal_likelihood(theta - h * e, False)
        )
        / (2 * h)
        for e in np.eye(3)
    ]
    # theta = log σ_n² = log 1e-6 is ill-conditioned: FD round-off ~1e-5 relative
    np.testing.assert_allclose(grad, fd, rtol=2e-4, atol=1e-5)


def test_fit_improves_likelihood_and_lands_near_sklearn_optimum():
    X, y = _data(120, seed=2, noise=0.02)  # noisy: the optimum is interior, not at a bound
    gp = GaussianProcess(0.6, 1.0, 1e-4, length_scale_bounds=(0.05, 10.0), min_points_for_mle=30)
    before = gp.log_marginal_likelihood(gp.prior_theta, False, X=X, y=(y - y.mean()) / y.std())
    gp.fit(X, y)
    after = gp.log_marginal_likelihood(gp.theta_, False)
    assert after > before
    kern = C(1.0, (1e-2, 1e2)) * RBF(0.6, (0.05, 10.0)) + WhiteKernel(1e-4, (1e-6, 1.0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        sk = GaussianProcessRegressor(kern, alpha=1e-8, normalize_y=True).fit(X, y)
    p = sk.kernel_.get_params()
    sk_theta = np.log(
        [p["k1__k2__length_scale"], p["k1__k1__constant_value"], p["k2__noise_level"]]
    )
    np.testing.assert_allclose(gp.theta_, sk_theta, atol=2e-2)
    assert after >= sk.log_marginal_likelihood_value_ - 1e-3


def test_prior_hyperparameters_below_min_points():
    X, y = _data(10)
    gp = GaussianProcess(0.6, 1.0, 1e-4, min_points_for_mle=30).fit(X, y)
    assert not gp.mle_
    np.testing.assert_allclose(gp.theta_, gp.prior_theta)


def test_predictive_variance_matches_dense_formula():
    X, y = _data(50)
    gp = _fixed(np.log([0.5, 1.3, 1e-3]), X, y)
    ell, sf2, sn2 = np.exp(gp.theta_)
    Xs = np.random.default_rng(3).uniform(0, 2.4, (30, 2))
    k = lambda A, B: sf2 * np.exp(-sq_dist(A, B) / (2 * ell**2))  # noqa: E731
    Ky = k(X, X) + (sn2 + gp.jitter * sf2) * np.eye(len(X))
    cov = k(Xs, Xs) - k(Xs, X) @ np.linalg.solve(Ky, k(X, Xs))
    _, std = gp.predict(Xs, return_std=True)
    np.testing.assert_allclose(std**2, np.diag(cov) * gp.y_std_**2, rtol=1e-7, atol=1e-10)


def test_cholesky_append_equals_refactorisation():
    X, y = _data(80, seed=4)
    gp = GaussianProcess(0.5, 1.0, 1e-4, min_points_for_mle=30).fit(X[:50], y[:50])
    ref = GaussianProcess(0.5, 1.0, 1e-4, min_points_for_mle=30).fit(X[:50], y[:50])
    gp.append(X[50:], y[50:])
    ref.condition(X, y)
    np.testing.assert_allclose(gp.L_, ref.L_, rtol=1e-9, atol=1e-11)
    # α = K_y⁻¹ y is ill-conditioned (σ_n² near its 1e-6 bound): compare on the scale of |α|
    np.testing.assert_allclose(gp.alpha_, ref.alpha_, rtol=1e-6, atol=1e-8 * abs(ref.alpha_).max())
    Xs = np.random.default_rng(0).uniform(0, 2.4, (40, 2))
    for a, b in zip(gp.predict(Xs, True), ref.predict(Xs, True), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-10)


def test_update_schedule_refits_every_k_and_appends_between():
    X, y = _data(100, seed=6)
    gp = GaussianProcess(0.5, 1.0, 1e-4, min_points_for_mle=30, refit_every=3)
    actions = [gp.update(X[: 40 + 5 * i], y[: 40 + 5 * i]) for i in range(7)]
    assert actions == ["fit", "append", "append", "fit", "append", "append", "fit"]
    perm = np.arange(100)[::-1]
    gp2 = GaussianProcess(0.5, 1.0, 1e-4, min_points_for_mle=30, refit_every=3)
    assert [gp2.update(X, y), gp2.update(X[perm], y[perm])] == ["fit", "refactor"]


def test_crossing_min_points_triggers_a_fit():
    X, y = _data(60)
    gp = GaussianProcess(0.5, 1.0, 1e-4, min_points_for_mle=30, refit_every=100)
    assert gp.update(X[:20], y[:20]) == "fit" and not gp.mle_
    assert gp.update(X[:25], y[:25]) == "append"
    assert gp.update(X[:35], y[:35]) == "fit" and gp.mle_


def test_pseudo_input_variance_matches_dense_formula():
    X, y = _data(60)
    gp = _fixed(np.log([0.6, 1.0, 1e-4]), X, y)
    P = np.vstack([np.linspace([0.2, 2.0], [1.2, 2.0], 10), X[:3]])  # includes duplicates of X
    vm = gp.with_pseudo_inputs(P)
    ell, sf2, sn2 = np.exp(gp.theta_)
    A = np.vstack([X, P])
    k = lambda U, V: sf2 * np.exp(-sq_dist(U, V) / (2 * ell**2))  # noqa: E731
    Ky = k(A, A) + (sn2 + gp.jitter * sf2) * np.eye(len(A))
    Xs = np.random.default_rng(1).uniform(0, 2.4, (50, 2))
    var = sf2 - np.einsum("ij,ij->j", k(A, Xs), np.linalg.solve(Ky, k(A, Xs)))
    np.testing.assert_allclose(vm.std(Xs) ** 2, var * gp.y_std_**2, rtol=1e-6, atol=1e-10)
    assert np.all(vm.std_normalized(Xs) <= 1.0) and np.all(vm.std_normalized(Xs) >= 0.0)
    # no pseudo-inputs: the plain latent std
    np.testing.assert_allclose(gp.with_pseudo_inputs(None).std(Xs), gp.predict(Xs, True)[1])


def test_mean_gradient_and_grid_helpers():
    X, y = _data(60)
    gp = _fixed(np.log([0.5, 1.0, 1e-4]), X, y)
    x = np.array([1.1, 0.7])
    m, g = gp.predict_mean_grad(x)
    h = 1e-6
    fd = [(gp.predict(x + h * e)[0] - gp.predict(x - h * e)[0]) / (2 * h) for e in np.eye(2)]
    assert m == pytest.approx(gp.predict(x)[0], rel=1e-12)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7)
    xs, ys = np.linspace(0, 2.4, 7), np.linspace(0, 2.4, 5)
    grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)
    np.testing.assert_allclose(gp.predict_mean_grid(xs, ys).ravel(), gp.predict(grid), atol=1e-10)
    np.testing.assert_allclose(gp.mean_at_training_points(), gp.predict(X), atol=1e-8)


def test_interpolates_training_points_when_noise_is_tiny():
    X, y = _data(40)
    gp = _fixed(np.log([0.5, 1.0, 1e-8]), X, y)
    np.testing.assert_allclose(gp.predict(X), y, atol=1e-5)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"length_scale_bounds": (0.0, 1.0)}, "length_scale_bounds"),
        ({"refit_every": 0}, "refit_every"),
        ({"length_scale": -1.0}, "length_scale"),
    ],
)
def test_bad_settings_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        GaussianProcess(**kwargs)


def test_bad_data_and_unfitted_use():
    gp = GaussianProcess()
    with pytest.raises(ValueError, match="same n"):
        gp.fit(np.zeros((3, 2)), np.zeros(4))
    with pytest.raises(RuntimeError, match="fit"):
        gp.append(np.zeros((1, 2)), np.zeros(1))


def test_cholesky_factors_are_lower_row_major_and_the_dense_factor():
    # every factor the model keeps is exactly zero above the diagonal, C-ordered (the layout the
    # solves round in), and LAPACK's factor bit for bit: the data's, and the pseudo-inputs' block
    X, y = _data(20)
    gp = _fixed(np.log([0.5, 1.0, 1e-4]), X, y)
    ell, sf2, sn2 = np.exp(gp.theta_)
    Ky = sf2 * np.exp(-0.5 * sq_dist(X, X) / ell**2) + (sn2 + gp.jitter * sf2) * np.eye(len(X))
    vm = gp.with_pseudo_inputs(np.random.default_rng(1).uniform(0, 1, (7, 2)))
    for L in (gp.L_, vm.L22):
        assert L.flags.c_contiguous and not np.triu(L, 1).any()
    np.testing.assert_array_equal(gp.L_, np.tril(cho_factor(Ky, lower=True)[0]))


# ---------------------------------------------------------------- the bounded-cost refit
def _sk_theta(X, y, ell0):
    """scikit-learn's MLE on (X, y) as given (already normalised), same bounds and kernel."""
    kern = C(1.0, (1e-2, 1e2)) * RBF(ell0, (0.05, 10.0)) + WhiteKernel(1e-4, (1e-6, 1.0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        sk = GaussianProcessRegressor(kern, alpha=1e-8, normalize_y=False).fit(X, y)
    p = sk.kernel_.get_params()
    return np.log([p["k1__k2__length_scale"], p["k1__k1__constant_value"], p["k2__noise_level"]])


def test_subset_mle_reaches_sklearn_optimum_on_the_strided_subset_and_factors_all():
    X, y = _data(240, seed=3, noise=0.02)
    kw = {"length_scale_bounds": (0.05, 10.0), "min_points_for_mle": 30}
    gp = GaussianProcess(0.6, 1.0, 1e-4, mle_max_points=80, **kw).fit(X, y)
    assert gp.n_mle_ == 80 and gp.L_.shape == (240, 240)
    sub = np.floor((np.arange(80) + 0.5) * 240 / 80).astype(int)  # every third point
    np.testing.assert_array_equal(sub, np.arange(1, 240, 3))
    np.testing.assert_allclose(gp.theta_, _sk_theta(X[sub], gp._yn[sub], 0.6), atol=2e-2)
    # the factor is over all points: the posterior is the exact one at the fitted theta
    ref = _fixed(gp.theta_, X, y)
    np.testing.assert_allclose(gp.predict(X[:50]), ref.predict(X[:50]), rtol=1e-9, atol=1e-9)
    # without the cap: the full-data MLE, as before
    full = GaussianProcess(0.6, 1.0, 1e-4, **kw).fit(X, y)
    assert full.n_mle_ == 240
    assert full.log_marginal_likelihood(full.theta_, False) >= full.log_marginal_likelihood(
        gp.theta_, False
    )


def test_warm_refits_are_capped():
    X, y = _data(200, seed=5, noise=0.02)
    gp = GaussianProcess(0.3, 1.0, 1e-4, length_scale_bounds=(0.05, 10.0), warm_max_iter=2)
    gp.fit(X[:100], y[:100])
    cold_iters = gp.n_iter_
    assert cold_iters > 2  # the first fit is cold: max_iter applies
    gp.fit(X, y)
    assert gp.n_iter_ <= 2


def test_refactor_with_row_ids_reuses_the_kernel_bit_for_bit():
    X, y = _data(160, seed=7)
    a = GaussianProcess(0.5, 1.0, 1e-4, refit_every=100)
    b = GaussianProcess(0.5, 1.0, 1e-4, refit_every=100)
    sets = [np.arange(0, 100), np.r_[np.arange(0, 100, 2), np.arange(100, 130)]]
    sets += [np.r_[np.arange(0, 100, 4), np.arange(100, 160)], np.arange(30, 90)]
    for ids in sets:
        ra, rb = a.update(X[ids], y[ids], ids=ids), b.update(X[ids], y[ids])
        assert ra == rb
        assert a.L_.tobytes() == b.L_.tobytes() and a.alpha_.tobytes() == b.alpha_.tobytes()
    # the same names for other rows (a new log): detected, K is computed afresh
    ids = np.arange(30, 90)
    a.update(X[ids + 70], y[ids + 70], ids=ids)
    b.update(X[ids + 70], y[ids + 70])
    assert a.L_.tobytes() == b.L_.tobytes()


@pytest.mark.parametrize("theta", THETAS)
def test_mean_derivatives_match_finite_differences(theta):
    X, y = _data()
    gp = _fixed(theta, X, y)
    Z = np.random.default_rng(2).uniform(0.0, 2.4, (5, 2))
    mean, grad, hess = gp.predict_mean_derivatives(Z)
    np.testing.assert_allclose(mean, gp.predict(Z), rtol=1e-12, atol=1e-12)
    h = 1e-5
    for i in range(2):
        e = np.zeros(2)
        e[i] = h
        fd = (gp.predict(Z + e) - gp.predict(Z - e)) / (2 * h)
        np.testing.assert_allclose(grad[:, i], fd, rtol=1e-5, atol=1e-6)
        _, gp_, _ = gp.predict_mean_derivatives(Z + e)
        _, gm_, _ = gp.predict_mean_derivatives(Z - e)
        np.testing.assert_allclose(hess[:, :, i], (gp_ - gm_) / (2 * h), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("ell", [0.05, 0.6, 5.0])
def test_variance_on_rays_equals_pointwise_variance(ell):
    X, y = _data(70)
    gp = _fixed(np.log([ell, 1.0, 1e-4]), X, y)
    vm = gp.with_pseudo_inputs(np.linspace([0.2, 1.0], [1.2, 1.5], 12))
    rng = np.random.default_rng(4)
    a = rng.uniform(0, 2 * np.pi, 17)
    dirs = np.stack([np.cos(a), np.sin(a)], axis=1)
    lengths = rng.uniform(0.0, 1.0, 17)
    pos = np.array([1.1, 1.3])
    v0, v = vm.variance_on_rays(pos, dirs, lengths, 6)
    k = np.arange(1, 7) / 6
    pts = pos + (lengths[:, None, None] * k[None, :, None]) * dirs[:, None, :]
    ref = vm.variance_normalized(np.vstack([pos, pts.reshape(-1, 2)]))
    assert v0 == pytest.approx(ref[0], abs=1e-13)
    np.testing.assert_allclose(v.ravel(), ref[1:], rtol=0, atol=1e-12)


def test_assembled_pseudo_input_factor_is_the_dense_cholesky():
    X, y = _data(40)
    gp = _fixed(np.log([0.6, 1.0, 1e-3]), X, y)
    P = np.linspace([0.2, 2.0], [1.2, 2.0], 7)
    vm = gp.with_pseudo_inputs(P)
    ell, sf2, sn2 = np.exp(gp.theta_)
    A = np.vstack([X, P])
    Ky = sf2 * np.exp(-sq_dist(A, A) / (2 * ell**2)) + (sn2 + gp.jitter * sf2) * np.eye(len(A))
    np.testing.assert_allclose(vm.L, np.linalg.cholesky(Ky), rtol=1e-8, atol=1e-10)
    np.testing.assert_array_equal(vm.X, A)


def test_knowledge_grid_mean_alone_equals_the_pointwise_prediction_in_the_maps_layout():
    from agents.brain.knowledge import knowledge_grid

    X, y = _data(80)
    gp = _fixed(np.log([0.5, 1.0, 1e-4]), X, y)
    bounds = np.array([[0.0, 2.4], [-0.3, 2.0]])
    mean, std = knowledge_grid(gp, bounds, 7, 5, std=False)
    assert std is None and mean.shape == (5, 7)
    full_mean, full_std = knowledge_grid(gp, bounds, 7, 5, std=True)
    np.testing.assert_allclose(mean, full_mean, rtol=0, atol=1e-12)
    # row j at y_j, column i at x_i
    xs, ys = np.linspace(0.0, 2.4, 7), np.linspace(-0.3, 2.0, 5)
    assert mean[3, 6] == pytest.approx(float(gp.predict(np.array([[xs[6], ys[3]]]))[0]), abs=1e-12)
    _, sd = gp.predict(np.array([[xs[2], ys[4]]]), return_std=True)
    assert full_std[4, 2] == pytest.approx(float(sd[0]), abs=1e-12)
    prior_mean, prior_std = knowledge_grid(None, bounds, 3, 2, std=False)
    assert (prior_mean == 0).all() and (prior_std == 1).all() and prior_std.shape == (2, 3)
