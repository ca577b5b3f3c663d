"""Gaussian-process knowledge model: constant mean, isotropic RBF kernel, Gaussian noise.

The model behind Bayes-Swarm's Eqs. (3)-(7): ``y`` is normalised (constant mean ``y_mean_``,
scale ``y_std_``), and in normalised units

    k(x, x') = σ_f² exp(-|x - x'|² / (2ℓ²)),   K_y = K + (σ_n² + j·σ_f²) I

with a jitter ``j`` (1e-8) that scales with σ_f² and is part of the likelihood gradient.
Hyperparameters ``theta = log([ℓ, σ_f², σ_n²])`` are fitted by maximum likelihood (Eq. 6) with
analytic gradients and L-BFGS-B, warm-started from the previous fit. Below ``min_points_for_mle``
observations the likelihood has degenerate optima, so the prior hyperparameters are used as is.

``update`` is what a policy calls once per decision: it refits every ``refit_every`` calls and in
between reuses the hyperparameters, appending new rows to the Cholesky factor when the data only
grew (a rank-k block update), refactorising otherwise (e.g. after down-sampling).

Estimator style (scikit-learn ``GaussianProcessRegressor``): the constructor stores settings;
fitted state ends in ``_``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_factor, cho_solve, solve_triangular
from scipy.linalg.lapack import dpotri
from scipy.optimize import minimize

__all__ = ["GaussianProcess", "VarianceModel", "sq_dist"]

_LOG_2PI = math.log(2.0 * math.pi)


def sq_dist(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Pairwise squared Euclidean distances, shape (len(A), len(B)), exact (no |a|²+|b|²-2ab)."""
    D = np.subtract.outer(A[:, 0], B[:, 0])
    D *= D
    for d in range(1, A.shape[1]):
        t = np.subtract.outer(A[:, d], B[:, d])
        t *= t
        D += t
    return D


def _tril_weights(n: int) -> np.ndarray:
    W = np.tril(np.full((n, n), 2.0), -1)
    W.flat[:: n + 1] = 1.0
    return W


def _rbf(A: np.ndarray, B: np.ndarray, length_scale: float, signal_var: float) -> np.ndarray:
    K = sq_dist(A, B)
    K *= -0.5 / (length_scale * length_scale)
    np.exp(K, out=K)
    K *= signal_var
    return K


@dataclass
class VarianceModel:
    """The GP's latent variance conditioned on extra noisy pseudo-inputs (no y needed).

    Built by ``GaussianProcess.with_pseudo_inputs``. ``std`` is the latent predictive std in y
    units; ``std_normalized`` divides by the prior latent std so the result lies in [0, 1].

    Attributes:
        X: training inputs followed by the pseudo-inputs, shape (n + m, d).
        L: lower Cholesky factor of ``K_y`` over ``X``.
        length_scale, signal_var: the kernel's ℓ and σ_f² (normalised units).
        y_std: the GP's y scale, to express std in y units.
    """

    X: np.ndarray
    L: np.ndarray
    length_scale: float
    signal_var: float
    y_std: float

    @property
    def prior_std(self) -> float:
        """Prior latent std in y units (the normaliser of ``std_normalized``)."""
        return math.sqrt(self.signal_var) * self.y_std

    def variance_normalized(self, Xs: np.ndarray) -> np.ndarray:
        """Latent variance at ``Xs`` over the prior variance, clipped to [0, 1]."""
        Xs = np.asarray(Xs, dtype=np.float64).reshape(-1, self.X.shape[1])
        if self.X.shape[0] == 0:
            return np.ones(Xs.shape[0])
        # σ²(x) = k(x,x) - |L⁻¹ k_n(x)|²  (Eq. 4), in units of σ_f²
        V = _rbf(self.X, Xs, self.length_scale, 1.0)
        V = solve_triangular(self.L, V, lower=True, check_finite=False, overwrite_b=True)
        V *= V
        var = 1.0 - self.signal_var * V.sum(axis=0)
        return np.clip(var, 0.0, 1.0, out=var)

    def std_normalized(self, Xs: np.ndarray) -> np.ndarray:
        """Latent std at ``Xs`` over the prior latent std: σ(x)/σ_f ∈ [0, 1]."""
        return np.sqrt(self.variance_normalized(Xs))

    def std(self, Xs: np.ndarray) -> np.ndarray:
        """Latent predictive std at ``Xs`` in y units (without the noise term)."""
        return self.std_normalized(Xs) * self.prior_std


class GaussianProcess:
    """GP regression with a constant mean and an isotropic RBF kernel plus noise.

    Args:
        length_scale, signal_var, noise_var: prior hyperparameters ℓ (input units), σ_f² and
            σ_n² (normalised-y units); used below ``min_points_for_mle`` points and as the first
            warm start of the likelihood maximisation.
        length_scale_bounds, signal_var_bounds, noise_var_bounds: L-BFGS-B bounds.
        min_points_for_mle: fewest points for which hyperparameters are fitted.
        refit_every: ``update`` refits the hyperparameters every this many calls.
        jitter: relative jitter j; j·σ_f² is added to the diagonal.
        max_iter: L-BFGS-B iteration cap per fit.
        ftol: L-BFGS-B relative reduction of -log p at which a fit stops (1e-7 of a log
            likelihood of ~10³ is ~1e-4 nats: far below what moves the model).
        y_std_floor: the y scale is ``max(std(y), y_std_floor)``.

    Raises:
        ValueError: a bound is not a positive increasing pair, or a count is below 1.
    """

    def __init__(
        self,
        length_scale: float = 1.0,
        signal_var: float = 1.0,
        noise_var: float = 1e-4,
        *,
        length_scale_bounds: tuple[float, float] = (1e-2, 1e2),
        signal_var_bounds: tuple[float, float] = (1e-2, 1e2),
        noise_var_bounds: tuple[float, float] = (1e-6, 1.0),
        min_points_for_mle: int = 30,
        refit_every: int = 1,
        jitter: float = 1e-8,
        max_iter: int = 50,
        ftol: float = 1e-7,
        y_std_floor: float = 1e-9,
    ) -> None:
        for name, b in (
            ("length_scale_bounds", length_scale_bounds),
            ("signal_var_bounds", signal_var_bounds),
            ("noise_var_bounds", noise_var_bounds),
        ):
            if not (len(b) == 2 and 0.0 < b[0] <= b[1] and math.isfinite(b[1])):
                raise ValueError(f"'{name}' must be a pair 0 < low <= high (got {b!r})")
        for name, v in (("refit_every", refit_every), ("min_points_for_mle", min_points_for_mle)):
            if int(v) != v or v < 1:
                raise ValueError(f"'{name}' must be an int >= 1 (got {v!r})")
        for name, v in (("length_scale", length_scale), ("signal_var", signal_var)):
            if not v > 0.0:
                raise ValueError(f"'{name}' must be > 0 (got {v!r})")
        if not noise_var >= 0.0:
            raise ValueError(f"'noise_var' must be >= 0 (got {noise_var!r})")
        self.length_scale = float(length_scale)
        self.signal_var = float(signal_var)
        self.noise_var = float(noise_var)
        self.length_scale_bounds = tuple(map(float, length_scale_bounds))
        self.signal_var_bounds = tuple(map(float, signal_var_bounds))
        self.noise_var_bounds = tuple(map(float, noise_var_bounds))
        self.min_points_for_mle = int(min_points_for_mle)
        self.refit_every = int(refit_every)
        self.jitter = float(jitter)
        self.max_iter = int(max_iter)
        self.ftol = float(ftol)
        self.y_std_floor = float(y_std_floor)

    # ------------------------------------------------------------------ hyperparameters
    @property
    def prior_theta(self) -> np.ndarray:
        """The prior hyperparameters as log([ℓ, σ_f², σ_n²]), σ_n² floored at its lower bound."""
        noise = max(self.noise_var, self.noise_var_bounds[0])
        return np.log([self.length_scale, self.signal_var, noise])

    @property
    def bounds(self) -> np.ndarray:
        """L-BFGS-B bounds on theta = log([ℓ, σ_f², σ_n²]), shape (3, 2)."""
        return np.log(
            np.array([self.length_scale_bounds, self.signal_var_bounds, self.noise_var_bounds])
        )

    @property
    def fitted(self) -> bool:
        return hasattr(self, "L_")

    @property
    def hyperparameters_(self) -> dict[str, float]:
        """The current ℓ, σ_f², σ_n² (normalised-y units)."""
        ell, sf2, sn2 = np.exp(self.theta_)
        return {"length_scale": float(ell), "signal_var": float(sf2), "noise_var": float(sn2)}

    # ------------------------------------------------------------------ likelihood
    def log_marginal_likelihood(
        self, theta: np.ndarray, eval_gradient: bool = True, *, X=None, y=None
    ) -> float | tuple[float, np.ndarray]:
        """Eq. (7) for the normalised targets, and its gradient w.r.t. theta.

        Args:
            theta: log([ℓ, σ_f², σ_n²]).
            eval_gradient: also return d(log p)/d(theta), shape (3,).
            X, y: data; default the fitted ``X_`` and normalised targets.

        Returns:
            log p(y | X, theta), and the gradient if asked. ``-inf`` (gradient 0) when K_y is
            not positive definite.
        """
        X = self.X_ if X is None else np.asarray(X, dtype=np.float64)
        y = self._yn if y is None else np.asarray(y, dtype=np.float64)
        ell, sf2, sn2 = np.exp(theta)
        n = X.shape[0]
        cached = getattr(self, "_D", None)
        D = cached if cached is not None and X is getattr(self, "X_", None) else sq_dist(X, X)
        R = np.exp(D * (-0.5 / (ell * ell)))
        K = R * sf2
        K.flat[:: n + 1] += sn2 + self.jitter * sf2
        try:
            L, _ = cho_factor(K, lower=True, overwrite_a=True, check_finite=False)
        except np.linalg.LinAlgError:
            return (-np.inf, np.zeros(3)) if eval_gradient else -np.inf
        a = cho_solve((L, True), y, check_finite=False)
        diagL = np.diag(L)
        # Alg. 2.1 (Rasmussen & Williams): -½ yᵀα - Σ log L_ii - n/2 log 2π
        lml = -0.5 * float(y @ a) - float(np.log(diagL).sum()) - 0.5 * n * _LOG_2PI
        if not eval_gradient:
            return lml
        # ∂lml/∂θ_i = ½ (αᵀ ∂K_i α - tr(K_y⁻¹ ∂K_i))  (R&W Eq. 5.9), with
        # ∂K/∂log ℓ = σ_f² R ⊙ D/ℓ²;  ∂K/∂log σ_f² = σ_f² R + jσ_f² I;  ∂K/∂log σ_n² = σ_n² I.
        # dpotri fills only the lower triangle of K_y⁻¹ (the upper holds finite leftovers); for
        # a symmetric M, tr(K_y⁻¹ M) = Σ K_y⁻¹ ⊙ Wm ⊙ M with Wm = 2 below the diagonal, 1 on it.
        Kinv, info = dpotri(L, lower=1, overwrite_c=1)
        if info != 0:
            return -np.inf, np.zeros(3)
        cached_w = getattr(self, "_Wm", None)
        Wm = cached_w if cached_w is not None and cached_w.shape[0] == n else _tril_weights(n)
        Kinv *= Wm
        tr_Kinv = float(np.trace(Kinv))
        tr_W = float(a @ a) - tr_Kinv
        t_R = float(a @ (R @ a)) - float(np.einsum("ij,ij->", Kinv, R))
        R *= D
        t_RD = float(a @ (R @ a)) - float(np.einsum("ij,ij->", Kinv, R))
        g_ell = 0.5 * sf2 * t_RD / (ell * ell)
        g_sf = 0.5 * sf2 * (t_R + self.jitter * tr_W)
        g_sn = 0.5 * sn2 * tr_W
        return lml, np.array([g_ell, g_sf, g_sn])

    def _neg_lml(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        lml, grad = self.log_marginal_likelihood(theta, True)
        if not np.isfinite(lml):
            return 1e25, np.zeros(3)
        return -lml, -grad

    # ------------------------------------------------------------------ fitting
    def _set_data(self, X: np.ndarray, y: np.ndarray, renormalise: bool) -> None:
        if renormalise:
            self.y_mean_ = float(y.mean()) if y.size else 0.0
            self.y_std_ = max(float(y.std()) if y.size else 1.0, self.y_std_floor)
        self.X_ = X
        self._y = y
        self._yn = (y - self.y_mean_) / self.y_std_

    def _factorise(self) -> None:
        ell, sf2, sn2 = np.exp(self.theta_)
        n = self.X_.shape[0]
        K = _rbf(self.X_, self.X_, ell, sf2)
        K.flat[:: n + 1] += sn2 + self.jitter * sf2
        self.L_ = np.tril(cho_factor(K, lower=True, overwrite_a=True, check_finite=False)[0])
        self.alpha_ = cho_solve((self.L_, True), self._yn, check_finite=False)

    @staticmethod
    def _check_xy(X, y) -> tuple[np.ndarray, np.ndarray]:
        X = np.asarray(X, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64).ravel()
        if X.ndim != 2 or X.shape[0] != y.shape[0]:
            raise ValueError(
                f"X must be (n, d) and y (n,) with the same n (got {X.shape} and {y.shape})"
            )
        if not (np.isfinite(X).all() and np.isfinite(y).all()):
            raise ValueError("X and y must be finite")
        return X, y

    def fit(self, X: np.ndarray, y: np.ndarray) -> GaussianProcess:
        """Normalise y, fit the hyperparameters (if enough points) and factorise K_y.

        The maximisation starts from the previous ``theta_`` if there is one, else from the prior.

        Raises:
            ValueError: X and y do not match, are empty, or are not finite.
        """
        X, y = self._check_xy(X, y)
        if X.shape[0] == 0:
            raise ValueError("cannot fit a GaussianProcess to 0 points")
        self._set_data(X.copy(), y.copy(), renormalise=True)
        start = self.theta_ if hasattr(self, "theta_") and self.mle_ else self.prior_theta
        if X.shape[0] >= self.min_points_for_mle:
            # reused by every likelihood evaluation of this fit
            self._D = sq_dist(self.X_, self.X_)
            self._Wm = _tril_weights(X.shape[0])
            lo, hi = self.bounds[:, 0], self.bounds[:, 1]
            start = np.clip(start, lo, hi)
            res = minimize(
                self._neg_lml,
                start,
                jac=True,
                method="L-BFGS-B",
                bounds=self.bounds,
                options={"maxiter": self.max_iter, "ftol": self.ftol},
            )
            f0 = self._neg_lml(start)[0]
            self.theta_ = np.clip(res.x, lo, hi) if res.fun <= f0 else start
            self.mle_ = True
            self.n_iter_ = int(res.nit)
            self._D = self._Wm = None
        else:
            self.theta_ = self.prior_theta
            self.mle_ = False
            self.n_iter_ = 0
        self._factorise()
        self._since_fit = 0
        return self

    def condition(self, X: np.ndarray, y: np.ndarray) -> GaussianProcess:
        """Refactorise on new data keeping ``theta_`` and the y normalisation.

        Raises:
            RuntimeError: the model has not been fitted.
        """
        if not self.fitted:
            raise RuntimeError("condition() needs a fitted GaussianProcess; call fit() first")
        X, y = self._check_xy(X, y)
        self._set_data(X.copy(), y.copy(), renormalise=False)
        self._factorise()
        return self

    def append(self, X_new: np.ndarray, y_new: np.ndarray) -> GaussianProcess:
        """Add rows to the data and to the Cholesky factor with fixed hyperparameters.

        Block update: with B = L⁻¹K(X, X_new) and L₂₂ = chol(K_y(X_new) - BᵀB),
        L ← [[L, 0], [Bᵀ, L₂₂]]. Equals a refactorisation (same theta, same normalisation).

        Raises:
            RuntimeError: the model has not been fitted.
        """
        if not self.fitted:
            raise RuntimeError("append() needs a fitted GaussianProcess; call fit() first")
        X_new, y_new = self._check_xy(X_new, y_new)
        k = X_new.shape[0]
        if k == 0:
            return self
        ell, sf2, sn2 = np.exp(self.theta_)
        n = self.X_.shape[0]
        B = solve_triangular(
            self.L_, _rbf(self.X_, X_new, ell, sf2), lower=True, check_finite=False
        )
        S = _rbf(X_new, X_new, ell, sf2)
        S.flat[:: k + 1] += sn2 + self.jitter * sf2
        S -= B.T @ B
        L22 = np.tril(cho_factor(S, lower=True, overwrite_a=True, check_finite=False)[0])
        L = np.zeros((n + k, n + k))
        L[:n, :n] = self.L_
        L[n:, :n] = B.T
        L[n:, n:] = L22
        self.L_ = L
        self._set_data(np.vstack([self.X_, X_new]), np.concatenate([self._y, y_new]), False)
        self.alpha_ = cho_solve((self.L_, True), self._yn, check_finite=False)
        return self

    def update(self, X: np.ndarray, y: np.ndarray) -> str:
        """Bring the model to the data set (X, y) on the refit schedule.

        Refits (``fit``) when unfitted, every ``refit_every`` calls, or when the data first
        reaches ``min_points_for_mle``; otherwise keeps the hyperparameters and appends (when the
        fitted data is a prefix of X) or refactorises (``condition``).

        Returns:
            ``"fit"``, ``"append"`` or ``"refactor"``.
        """
        X, y = self._check_xy(X, y)
        if (
            not self.fitted
            or self._since_fit + 1 >= self.refit_every
            or (not self.mle_ and X.shape[0] >= self.min_points_for_mle)
        ):
            self.fit(X, y)
            return "fit"
        self._since_fit += 1
        n = self.X_.shape[0]
        if X.shape[0] >= n and np.array_equal(X[:n], self.X_) and np.array_equal(y[:n], self._y):
            self.append(X[n:], y[n:])
            return "append"
        self.condition(X, y)
        return "refactor"

    # ------------------------------------------------------------------ prediction
    def predict(
        self, Xs: np.ndarray, return_std: bool = False
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Latent posterior mean (Eq. 3) and, if asked, latent std (Eq. 4, no noise term)."""
        ell, sf2, _ = np.exp(self.theta_)
        Xs = np.asarray(Xs, dtype=np.float64).reshape(-1, self.X_.shape[1])
        Ks = _rbf(self.X_, Xs, ell, sf2)
        mean = self.y_mean_ + self.y_std_ * (self.alpha_ @ Ks)
        if not return_std:
            return mean
        V = solve_triangular(self.L_, Ks, lower=True, check_finite=False, overwrite_b=True)
        V *= V
        var = np.clip(sf2 - V.sum(axis=0), 0.0, None)
        return mean, np.sqrt(var) * self.y_std_

    def predict_mean_grad(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """Posterior mean at one point and its gradient: ∇μ = -Σ αᵢ k(x,xᵢ)(x-xᵢ)/ℓ² · y_std."""
        ell, sf2, _ = np.exp(self.theta_)
        x = np.asarray(x, dtype=np.float64).ravel()
        diff = x[None, :] - self.X_
        w = self.alpha_ * (sf2 * np.exp(-0.5 * np.einsum("ij,ij->i", diff, diff) / (ell * ell)))
        mean = self.y_mean_ + self.y_std_ * float(w.sum())
        grad = -(self.y_std_ / (ell * ell)) * (w @ diff)
        return mean, grad

    def predict_mean_grid(self, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        """Posterior mean on the grid xs × ys, shape (len(xs), len(ys)), via kernel separability.

        For 2-D inputs, k(x, xᵢ) = σ_f² e_x(x₀, xᵢ₀) e_y(x₁, xᵢ₁), so the grid mean is
        (E_x diag(α)) E_yᵀ: two small exponentials and one matrix product.
        """
        if self.X_.shape[1] != 2:
            raise ValueError(f"predict_mean_grid needs 2-D inputs (got {self.X_.shape[1]}-D)")
        ell, sf2, _ = np.exp(self.theta_)
        c = -0.5 / (ell * ell)
        Ex = np.exp(np.subtract.outer(np.asarray(xs, float), self.X_[:, 0]) ** 2 * c)
        Ey = np.exp(np.subtract.outer(np.asarray(ys, float), self.X_[:, 1]) ** 2 * c)
        Ex *= self.alpha_ * sf2
        return self.y_mean_ + self.y_std_ * (Ex @ Ey.T)

    def mean_at_training_points(self) -> np.ndarray:
        """Posterior mean at X_ for free: K α = y_n - (σ_n² + jσ_f²) α."""
        _, sf2, sn2 = np.exp(self.theta_)
        return self.y_mean_ + self.y_std_ * (self._yn - (sn2 + self.jitter * sf2) * self.alpha_)

    def with_pseudo_inputs(self, P: np.ndarray | None) -> VarianceModel:
        """The latent variance conditioned on the data plus pseudo-inputs P (noise on their
        diagonal, as if observed): appends P to a copy of the factor, y is not needed."""
        ell, sf2, sn2 = np.exp(self.theta_)
        d = self.X_.shape[1]
        P = np.zeros((0, d)) if P is None else np.asarray(P, dtype=np.float64).reshape(-1, d)
        n, m = self.X_.shape[0], P.shape[0]
        if m == 0:
            return VarianceModel(self.X_, self.L_, float(ell), float(sf2), self.y_std_)
        B = solve_triangular(self.L_, _rbf(self.X_, P, ell, sf2), lower=True, check_finite=False)
        S = _rbf(P, P, ell, sf2)
        S.flat[:: m + 1] += sn2 + self.jitter * sf2
        S -= B.T @ B
        L22 = np.tril(cho_factor(S, lower=True, overwrite_a=True, check_finite=False)[0])
        L = np.zeros((n + m, n + m))
        L[:n, :n] = self.L_
        L[n:, :n] = B.T
        L[n:, n:] = L22
        return VarianceModel(np.vstack([self.X_, P]), L, float(ell), float(sf2), self.y_std_)
