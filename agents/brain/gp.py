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

Two settings bound what a refit costs (``docs/performance.md``): ``mle_max_points`` maximises the
likelihood on an evenly strided subset of the data (the factor is then computed on all of it
once), and ``warm_max_iter`` caps the L-BFGS-B iterations of a warm-started refit, since θ moves
little between refits. Both default to off: ``fit`` then runs the exact MLE to convergence.

Estimator style (scikit-learn ``GaussianProcessRegressor``): the constructor stores settings;
fitted state ends in ``_``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_factor, cho_solve, cholesky, solve_triangular
from scipy.linalg.lapack import dpotri
from scipy.optimize import minimize

__all__ = ["GaussianProcess", "VarianceModel", "ray_points", "sq_dist"]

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


def ray_points(
    position: np.ndarray, dirs: np.ndarray, lengths: np.ndarray, n_radii: int
) -> np.ndarray:
    """The points at radii k·lengthⱼ/n_radii (k = 1..n_radii) along every unit direction
    ``dirs[j]`` from ``position``, shape (n_rays, n_radii, 2)."""
    k = np.arange(1, n_radii + 1) / n_radii
    return position + (lengths[:, None, None] * k[None, :, None]) * dirs[:, None, :]


def _lower_factor(A: np.ndarray) -> np.ndarray:
    """The lower Cholesky factor of ``A`` (overwritten), zero above the diagonal, C-ordered.

    LAPACK zeroes the upper triangle in place (``np.tril`` of ``cho_factor`` made a masked copy:
    ~0.4 ms at n = 400); the factor is returned in the row-major layout the solves were written
    for, so every later product and solve rounds as before.
    """
    return np.ascontiguousarray(cholesky(A, lower=True, overwrite_a=True, check_finite=False))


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

    The factor of K_y over [X; P] is kept in blocks, never assembled:

        L = [[L₁₁, 0], [B, L₂₂]],  B = (L₁₁⁻¹ K(X, P))ᵀ,  L₂₂ = chol(K_y(P) - B Bᵀ)

    so L⁻¹k = [v₁; L₂₂⁻¹(k_P - B v₁)] with v₁ = L₁₁⁻¹ k_X: the same flops as one solve against
    the (n + m)² factor, but the cross term is a matrix product and nothing (n + m)² is copied.

    Attributes:
        X_data: the GP's training inputs, shape (n, d).
        L_data: lower Cholesky factor of ``K_y`` over ``X_data``.
        P: the pseudo-inputs, shape (m, d).
        B: the cross block, shape (m, n).
        L22: lower Cholesky factor of the pseudo-inputs' Schur complement, shape (m, m).
        length_scale, signal_var: the kernel's ℓ and σ_f² (normalised units).
        y_std: the GP's y scale, to express std in y units.
    """

    X_data: np.ndarray
    L_data: np.ndarray
    P: np.ndarray
    B: np.ndarray
    L22: np.ndarray
    length_scale: float
    signal_var: float
    y_std: float

    @property
    def X(self) -> np.ndarray:
        """Training inputs followed by the pseudo-inputs, shape (n + m, d)."""
        return np.vstack([self.X_data, self.P])

    @property
    def L(self) -> np.ndarray:
        """The assembled lower Cholesky factor over ``X`` (built on demand, for inspection)."""
        n, m = self.X_data.shape[0], self.P.shape[0]
        L = np.zeros((n + m, n + m))
        L[:n, :n] = self.L_data
        L[n:, :n] = self.B
        L[n:, n:] = self.L22
        return L

    @property
    def prior_std(self) -> float:
        """Prior latent std in y units (the normaliser of ``std_normalized``)."""
        return math.sqrt(self.signal_var) * self.y_std

    def variance_normalized(self, Xs: np.ndarray) -> np.ndarray:
        """Latent variance at ``Xs`` over the prior variance, clipped to [0, 1]."""
        d = self.X_data.shape[1]
        Xs = np.asarray(Xs, dtype=np.float64).reshape(-1, d)
        if self.X_data.shape[0] == 0:
            return np.ones(Xs.shape[0])
        ell = self.length_scale
        P = self.P
        return self._variance(
            _rbf(Xs, self.X_data, ell, 1.0), _rbf(Xs, P, ell, 1.0) if P.shape[0] else None
        )

    def variance_on_rays(
        self, position: np.ndarray, dirs: np.ndarray, lengths: np.ndarray, n_radii: int
    ) -> tuple[float, np.ndarray]:
        """Normalised variance at ``position`` and at radii k·lengthⱼ/n_radii (k = 1..n_radii)
        along every unit direction ``dirs[j]``: (value at the position, array (n_rays, n_radii)).

        Equals ``variance_normalized`` at those points; the kernel is built ray by ray: with
        d = x_r - z and r = k·δⱼ, |x_r + r uⱼ - z|² = |d|² + 2r uⱼ·d + r², so
        k(x_r + r uⱼ, z) = e^{-|d|²/2ℓ²} · (e^{-δⱼ uⱼ·d/ℓ²})^k · e^{-r²/2ℓ²}: one exponential
        per ray and point instead of one per radius (exp is most of a kernel's cost).
        """
        position = np.asarray(position, dtype=np.float64)
        dirs = np.asarray(dirs, dtype=np.float64).reshape(-1, 2)
        lengths = np.asarray(lengths, dtype=np.float64)
        n_rays = dirs.shape[0]
        if self.X_data.shape[0] == 0:
            return 1.0, np.ones((n_rays, n_radii))
        ell = self.length_scale
        delta = lengths / n_radii
        span = float(np.max(np.abs(np.vstack([self.X_data, self.P]) - position)))
        # the factors stay far from overflow when δ·|d|/ℓ² and (len/ℓ)² are moderate
        if (
            float(delta.max(initial=0.0)) * 2.0 * span > 200.0 * ell * ell
            or float(lengths.max(initial=0.0)) > 10.0 * ell
        ):
            pts = ray_points(position, dirs, lengths, n_radii)
            v = self.variance_normalized(np.vstack([position, pts.reshape(-1, 2)]))
            return float(v[0]), v[1:].reshape(n_rays, n_radii)
        r = delta[:, None] * np.arange(1, n_radii + 1)
        tail = np.exp(-(r * r) / (2.0 * ell * ell))  # (n_rays, n_radii)

        def kernel(Z: np.ndarray) -> np.ndarray:
            d = position - Z
            base = np.exp(-np.einsum("ij,ij->i", d, d) / (2.0 * ell * ell))
            step = np.exp(-(delta[:, None] * (dirs @ d.T)) / (ell * ell))  # (n_rays, n)
            out = np.empty((1 + n_rays * n_radii, Z.shape[0]))
            out[0] = base
            rows = out[1:].reshape(n_rays, n_radii, Z.shape[0])
            acc = step * base
            for k in range(n_radii):
                if k:
                    acc *= step
                np.multiply(acc, tail[:, k, None], out=rows[:, k, :])
            return out

        v = self._variance(kernel(self.X_data), kernel(self.P) if self.P.shape[0] else None)
        return float(v[0]), v[1:].reshape(n_rays, n_radii)

    def _variance(self, Kx: np.ndarray, Kp: np.ndarray | None) -> np.ndarray:
        """σ²/σ_f² from the kernel rows (c, n) against X_data and (c, m) against P."""
        # σ²(x) = k(x,x) - |L⁻¹ k_n(x)|²  (Eq. 4), in units of σ_f². Kernel columns come as
        # (c, n) rows so that their transpose is Fortran-ordered: LAPACK takes it uncopied.
        V1 = solve_triangular(self.L_data, Kx.T, lower=True, check_finite=False, overwrite_b=True)
        ss = np.einsum("ij,ij->j", V1, V1)
        if Kp is not None:
            V2 = Kp.T
            V2 -= self.B @ V1
            V2 = solve_triangular(self.L22, V2, lower=True, check_finite=False, overwrite_b=True)
            ss += np.einsum("ij,ij->j", V2, V2)
        var = 1.0 - self.signal_var * ss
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
        warm_max_iter: iteration cap of a fit warm-started from a previous MLE (None: max_iter).
        mle_max_points: fit the hyperparameters on at most this many points, every
            ⌊n/m⌋-th one in index order (None: all). The subset keeps the data's spatial mix
            (dense near the robot, thinned far away) at a lower density.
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
        warm_max_iter: int | None = None,
        mle_max_points: int | None = None,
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
        for name, v in (
            ("refit_every", refit_every),
            ("min_points_for_mle", min_points_for_mle),
            ("max_iter", max_iter),
            ("warm_max_iter", 1 if warm_max_iter is None else warm_max_iter),
        ):
            if int(v) != v or v < 1:
                raise ValueError(f"'{name}' must be an int >= 1 (got {v!r})")
        if mle_max_points is not None and (
            int(mle_max_points) != mle_max_points or mle_max_points < 3
        ):
            raise ValueError(
                f"'mle_max_points' must be an int >= 3 or None (got {mle_max_points!r})"
            )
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
        self.warm_max_iter = None if warm_max_iter is None else int(warm_max_iter)
        self.mle_max_points = None if mle_max_points is None else int(mle_max_points)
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
        return self._lml(np.asarray(theta, dtype=np.float64), sq_dist(X, X), y, eval_gradient)

    def _lml(
        self, theta: np.ndarray, D: np.ndarray, y: np.ndarray, eval_gradient: bool, Wm=None
    ) -> float | tuple[float, np.ndarray]:
        """Eq. (7) from the squared distances ``D`` of the inputs (see the public method)."""
        ell, sf2, sn2 = np.exp(theta)
        n = D.shape[0]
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
        Kinv *= _tril_weights(n) if Wm is None else Wm
        tr_Kinv = float(np.trace(Kinv))
        tr_W = float(a @ a) - tr_Kinv
        t_R = float(a @ (R @ a)) - float(np.einsum("ij,ij->", Kinv, R))
        R *= D
        t_RD = float(a @ (R @ a)) - float(np.einsum("ij,ij->", Kinv, R))
        g_ell = 0.5 * sf2 * t_RD / (ell * ell)
        g_sf = 0.5 * sf2 * (t_R + self.jitter * tr_W)
        g_sn = 0.5 * sn2 * tr_W
        return lml, np.array([g_ell, g_sf, g_sn])

    def _neg_lml(self, theta: np.ndarray, D, y, Wm) -> tuple[float, np.ndarray]:
        lml, grad = self._lml(theta, D, y, True, Wm)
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

    def _factorise(self, K: np.ndarray | None = None) -> None:
        """Alg. 2.1, line 2: L = chol(K + (σ_n² + jσ_f²) I); keeps K (noise-free) in ``_K``."""
        ell, sf2, sn2 = np.exp(self.theta_)
        n = self.X_.shape[0]
        self._K = _rbf(self.X_, self.X_, ell, sf2) if K is None else K
        Ky = self._K.copy()
        Ky.flat[:: n + 1] += sn2 + self.jitter * sf2
        self.L_ = _lower_factor(Ky)
        self.alpha_ = cho_solve((self.L_, True), self._yn, check_finite=False)

    def _kernel_from_cache(self, X: np.ndarray, ids: np.ndarray) -> np.ndarray | None:
        """K over X (rows named by sorted ``ids``) reusing the entries of rows kept from the
        current data (same θ, same formula: bit for bit what ``_rbf`` gives); None if no ids."""
        old = getattr(self, "_ids", None)
        if old is None or getattr(self, "_K", None) is None or old.shape[0] != self._K.shape[0]:
            return None
        n_old = old.shape[0]
        pos = np.minimum(np.searchsorted(old, ids), n_old - 1)
        kept = old[pos] == ids
        fresh = np.flatnonzero(~kept)
        if fresh.size > ids.shape[0] // 2:
            return None  # mostly new rows: computing K afresh is as cheap
        if not np.array_equal(X[kept], self.X_[pos[kept]]):
            return None  # the names were reused for other rows (e.g. a new log)
        ell, sf2, _ = np.exp(self.theta_)
        # [[K_old, K(old, fresh)], [K(fresh, old), K(fresh, fresh)]], then one gather (take is
        # much faster than np.ix_ scatter/gather on these sizes)
        f = fresh.size
        E = np.empty((n_old + f, n_old + f))
        E[:n_old, :n_old] = self._K
        if f:
            Xf = X[fresh]
            E[n_old:, :n_old] = _rbf(Xf, self.X_, ell, sf2)
            E[:n_old, n_old:] = E[n_old:, :n_old].T
            E[n_old:, n_old:] = _rbf(Xf, Xf, ell, sf2)
        src = pos.copy()
        src[fresh] = n_old + np.arange(f)
        return E.take(src, axis=0).take(src, axis=1)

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
        warm = hasattr(self, "theta_") and self.mle_
        start = self.theta_ if warm else self.prior_theta
        n = X.shape[0]
        if n >= self.min_points_for_mle:
            m = n if self.mle_max_points is None else min(n, self.mle_max_points)
            # every ⌊n/m⌋-th point, as downsample's evenly spaced picks: same spatial mix, sparser
            sub = np.floor((np.arange(m) + 0.5) * n / m).astype(np.int64) if m < n else None
            Xf = self.X_ if sub is None else self.X_[sub]
            yf = self._yn if sub is None else self._yn[sub]
            args = (sq_dist(Xf, Xf), yf, _tril_weights(m))  # shared by every evaluation
            lo, hi = self.bounds[:, 0], self.bounds[:, 1]
            start = np.clip(start, lo, hi)
            cap = self.warm_max_iter if warm and self.warm_max_iter is not None else self.max_iter
            first: list[float] = []  # L-BFGS-B evaluates the start first: keep it, no re-run

            def fun(theta: np.ndarray) -> tuple[float, np.ndarray]:
                out = self._neg_lml(theta, *args)
                if not first:
                    first.append(out[0])
                return out

            res = minimize(
                fun,
                start,
                jac=True,
                method="L-BFGS-B",
                bounds=self.bounds,
                options={"maxiter": cap, "ftol": self.ftol},
            )
            f0 = first[0] if first else self._neg_lml(start, *args)[0]
            self.theta_ = np.clip(res.x, lo, hi) if res.fun <= f0 else start
            self.mle_ = True
            self.n_iter_ = int(res.nit)
            self.n_fev_ = int(res.nfev)
            self.n_mle_ = m
        else:
            self.theta_ = self.prior_theta
            self.mle_ = False
            self.n_iter_ = 0
            self.n_fev_ = 0
            self.n_mle_ = 0
        self._factorise()
        self._ids = None
        self._since_fit = 0
        return self

    def condition(
        self, X: np.ndarray, y: np.ndarray, *, ids: np.ndarray | None = None
    ) -> GaussianProcess:
        """Refactorise on new data keeping ``theta_`` and the y normalisation.

        Args:
            X, y: the new data set.
            ids: optional increasing integer names of the rows (e.g. indices into the
                observation log); rows whose name was in the previous data reuse their kernel
                entries, so only the new rows' kernel is computed. The result is identical.

        Raises:
            RuntimeError: the model has not been fitted.
        """
        if not self.fitted:
            raise RuntimeError("condition() needs a fitted GaussianProcess; call fit() first")
        X, y = self._check_xy(X, y)
        ids = None if ids is None else np.asarray(ids, dtype=np.int64)
        K = None if ids is None else self._kernel_from_cache(X, ids)
        self._set_data(X.copy(), y.copy(), renormalise=False)
        self._factorise(K)
        self._ids = ids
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
        L22 = _lower_factor(S)
        L = np.zeros((n + k, n + k))
        L[:n, :n] = self.L_
        L[n:, :n] = B.T
        L[n:, n:] = L22
        self.L_ = L
        self._K = self._ids = None  # the kernel cache covers refactorisations only
        self._set_data(np.vstack([self.X_, X_new]), np.concatenate([self._y, y_new]), False)
        self.alpha_ = cho_solve((self.L_, True), self._yn, check_finite=False)
        return self

    def update(self, X: np.ndarray, y: np.ndarray, *, ids: np.ndarray | None = None) -> str:
        """Bring the model to the data set (X, y) on the refit schedule.

        Refits (``fit``) when unfitted, every ``refit_every`` calls, or when the data first
        reaches ``min_points_for_mle``; otherwise keeps the hyperparameters and appends (when the
        fitted data is a prefix of X) or refactorises (``condition``, passing ``ids``).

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
            self._ids = None if ids is None else np.asarray(ids, dtype=np.int64)
            return "fit"
        self._since_fit += 1
        n = self.X_.shape[0]
        if X.shape[0] >= n and np.array_equal(X[:n], self.X_) and np.array_equal(y[:n], self._y):
            self.append(X[n:], y[n:])
            return "append"
        self.condition(X, y, ids=ids)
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

    def predict_mean_derivatives(self, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Posterior mean, gradient and Hessian at each row of Z, shapes (s,), (s, d), (s, d, d).

        With wᵢ = αᵢ k(x, xᵢ) and dᵢ = x - xᵢ (y units via y_std):
        ∇μ = -Σ wᵢ dᵢ / ℓ²,  ∇²μ = Σ wᵢ (dᵢ dᵢᵀ / ℓ⁴ - I / ℓ²).
        """
        ell, sf2, _ = np.exp(self.theta_)
        Z = np.asarray(Z, dtype=np.float64).reshape(-1, self.X_.shape[1])
        diff = Z[:, None, :] - self.X_[None, :, :]
        w = np.einsum("sni,sni->sn", diff, diff)
        w *= -0.5 / (ell * ell)
        np.exp(w, out=w)
        w *= self.alpha_ * (sf2 * self.y_std_)
        il2 = 1.0 / (ell * ell)
        wsum = w.sum(axis=1)
        wd = w[:, :, None] * diff
        grad = -il2 * wd.sum(axis=1)
        hess = np.matmul(wd.transpose(0, 2, 1), diff)
        hess *= il2 * il2
        hess -= (il2 * wsum)[:, None, None] * np.eye(Z.shape[1])
        return self.y_mean_ + wsum, grad, hess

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
        diagonal, as if observed): a block append to the factor, y is not needed."""
        ell, sf2, sn2 = np.exp(self.theta_)
        d = self.X_.shape[1]
        P = np.zeros((0, d)) if P is None else np.asarray(P, dtype=np.float64).reshape(-1, d)
        n, m = self.X_.shape[0], P.shape[0]
        if m == 0:
            return VarianceModel(
                self.X_,
                self.L_,
                P,
                np.zeros((0, n)),
                np.zeros((0, 0)),
                float(ell),
                float(sf2),
                self.y_std_,
            )
        # B = (L⁻¹ K(X, P))ᵀ, L₂₂ = chol(K_y(P) - B Bᵀ): the rank-m block update of append()
        Bt = solve_triangular(
            self.L_, _rbf(P, self.X_, ell, sf2).T, lower=True, check_finite=False, overwrite_b=True
        )
        B = Bt.T
        S = _rbf(P, P, ell, sf2)
        S.flat[:: m + 1] += sn2 + self.jitter * sf2
        S -= B @ Bt
        L22 = _lower_factor(S)
        return VarianceModel(self.X_, self.L_, P, B, L22, float(ell), float(sf2), self.y_std_)
