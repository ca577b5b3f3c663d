"""The latent variance on a small disc from a truncated Taylor expansion of the kernel.

Bayes-Swarm scores hundreds of candidate waypoints a decision, all within the reach V·T of the
robot, a disc that is small against the kernel's length-scale (case 4: reach 1 m, ℓ ≈ 6 m). On
such a disc the kernel has a short exact expansion. With x = c + s (c the disc's centre,
|s| ≤ r), a training or pseudo-input point z, e = (c - z)/ℓ and t = s/ℓ:

    k(x, z)/σ_f² = e^{-|e|²/2} · e^{-e·t} · e^{-|t|²/2}
                 = e^{-|t|²/2} Σ_{a+b ≤ K} φ_ab(t) ψ_ab(z) + R_K,
    φ_ab(t) = (-t₀)^a (-t₁)^b / √(a! b!),   ψ_ab(z) = e^{-|e|²/2} e₀^a e₁^b / √(a! b!),

since Σ_{a+b=k} of the products is (-e·t)^k / k!. The Lagrange remainder of the exponential
series bounds the truncation of every entry: |R_K| ≤ e^{-|e|²/2} u^{K+1} e^u / (K+1)! with
u = |e|·r/ℓ. So the kernel rows of every candidate are k_x ≈ σ_f² e^{-|t|²/2} Ψ φ(t) with one
n × M matrix Ψ (M = (K+1)(K+2)/2), and

    σ²(x)/σ_f² = 1 - σ_f² e^{-|t|²} φ(t)ᵀ G φ(t),   G = (L⁻¹Ψ)ᵀ (L⁻¹Ψ)

over the factor L of the data and pseudo-inputs (in the blocks of ``VarianceModel``). One
triangular solve with M columns replaces one with a column per candidate, and a candidate costs
M² multiply-adds instead of a solve against the (n + m)² factor.

The degree K is the smallest for which the bound on every entry is below ``ENTRY_TOL`` (1e-14 of
σ_f²), so the variance equals the direct computation to float64 rounding: the direct solve's own
rounding is ~cond(K_y)·ε on σ², and ``tests/agents/test_disc_variance.py`` finds the two within
1e-12 (typically 1e-14). When the disc is not small against ℓ the degree this needs exceeds
``MAX_DEGREE`` and :func:`disc_variance` returns None: the caller uses the direct computation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_triangular
from scipy.special import gammaln

from agents.brain.gp import VarianceModel, ray_points

__all__ = ["ENTRY_TOL", "MAX_DEGREE", "DiscVariance", "disc_variance", "expansion_degree"]

ENTRY_TOL = 1e-14
"""Bound on the truncation error of every kernel entry, in units of σ_f²."""

MAX_DEGREE = 18
"""Highest expansion degree used (M = 190 terms); beyond it the direct solve costs about as much."""


def expansion_degree(e_norm: np.ndarray, rho: float, tol: float = ENTRY_TOL) -> int | None:
    """The smallest degree K whose remainder bound is below ``tol`` for every point.

    Args:
        e_norm: |c - z|/ℓ for every point z the kernel is taken against.
        rho: the disc's radius over ℓ.
        tol: the bound to meet (units of σ_f²).

    Returns:
        K in 1..``MAX_DEGREE``, or None if no such K meets the bound.
    """
    e = np.asarray(e_norm, dtype=np.float64)
    u = e * rho
    pos = u > 0.0
    if not pos.any():
        return 1
    e, u = e[pos], u[pos]
    # log of e^{-|e|²/2} u^{K+1} e^u / (K+1)!, for each K
    base = -0.5 * e * e + u
    log_u = np.log(u)
    log_tol = math.log(tol)
    for k in range(1, MAX_DEGREE + 1):
        if float(np.max(base + (k + 1) * log_u)) - float(gammaln(k + 2)) <= log_tol:
            return k
    return None


def _exponents(degree: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(a, b, 1/√(a! b!)) for every a + b ≤ degree, by total degree then a."""
    a = np.array([i for k in range(degree + 1) for i in range(k + 1)], dtype=np.int64)
    b = np.array([k - i for k in range(degree + 1) for i in range(k + 1)], dtype=np.int64)
    coef = np.exp(-0.5 * (gammaln(a + 1) + gammaln(b + 1)))
    return a, b, coef


def _monomials(T: np.ndarray, a: np.ndarray, b: np.ndarray, coef: np.ndarray) -> np.ndarray:
    """Rows T (c, 2) to T₀^a T₁^b · coef, shape (c, M)."""
    k = int(max(a.max(), b.max()))
    P = np.empty((T.shape[0], k + 1, 2))
    P[:, 0, :] = 1.0
    for i in range(1, k + 1):
        np.multiply(P[:, i - 1, :], T, out=P[:, i, :])
    out = P[:, a, 0] * P[:, b, 1]
    out *= coef
    return out


@dataclass
class DiscVariance:
    """The normalised latent variance at points within ``radius`` of ``centre``.

    Built by :func:`disc_variance`; same values as ``VarianceModel.variance_normalized`` to
    float64 rounding. Evaluating c points costs c·M² multiply-adds.

    Attributes:
        centre: the disc's centre, shape (2,).
        radius: the disc's radius (m).
        length_scale, signal_var: the kernel's ℓ and σ_f² (normalised units).
        degree: the expansion's degree K.
        G: (L⁻¹Ψ)ᵀ(L⁻¹Ψ), shape (M, M).
    """

    centre: np.ndarray
    radius: float
    length_scale: float
    signal_var: float
    degree: int
    G: np.ndarray
    _a: np.ndarray
    _b: np.ndarray
    _coef: np.ndarray

    def variance_normalized(self, Xs: np.ndarray) -> np.ndarray:
        """σ²/σ_f² at ``Xs`` (each within the disc), clipped to [0, 1].

        Raises:
            ValueError: a point lies outside the disc (the expansion's bound does not hold).
        """
        Xs = np.asarray(Xs, dtype=np.float64).reshape(-1, 2)
        S = Xs - self.centre
        r2 = np.einsum("ij,ij->i", S, S)
        if r2.size and float(r2.max()) > (self.radius * (1.0 + 1e-9)) ** 2 + 1e-300:
            raise ValueError(
                f"a point lies {math.sqrt(float(r2.max())):.6g} m from the disc's centre, "
                f"beyond its radius {self.radius:.6g} m"
            )
        ell = self.length_scale
        Phi = _monomials(S * (-1.0 / ell), self._a, self._b, self._coef)
        ss = np.einsum("ij,ij->i", Phi @ self.G, Phi)
        ss *= np.exp(-r2 / (ell * ell))
        var = 1.0 - self.signal_var * ss
        return np.clip(var, 0.0, 1.0, out=var)

    def variance_on_rays(
        self, position: np.ndarray, dirs: np.ndarray, lengths: np.ndarray, n_radii: int
    ) -> tuple[float, np.ndarray]:
        """As ``VarianceModel.variance_on_rays``, for rays from the disc's centre within it."""
        position = np.asarray(position, dtype=np.float64)
        if not np.array_equal(position, self.centre):
            raise ValueError("rays must start at the disc's centre")
        dirs = np.asarray(dirs, dtype=np.float64).reshape(-1, 2)
        lengths = np.asarray(lengths, dtype=np.float64)
        pts = ray_points(position, dirs, lengths, n_radii)
        v = self.variance_normalized(np.vstack([position, pts.reshape(-1, 2)]))
        return float(v[0]), v[1:].reshape(dirs.shape[0], n_radii)


def disc_variance(vm: VarianceModel, centre: np.ndarray, radius: float) -> DiscVariance | None:
    """The expansion of ``vm``'s variance on the disc, or None where the direct solve is due.

    None when there is no data (the variance is the prior's, 1) or when the disc is too large
    against ℓ for a degree ≤ ``MAX_DEGREE`` to meet ``ENTRY_TOL`` (:func:`expansion_degree`).
    """
    centre = np.asarray(centre, dtype=np.float64).reshape(2)
    radius = float(radius)
    if vm.X_data.shape[0] == 0 or vm.X_data.shape[1] != 2 or not radius >= 0.0:
        return None
    ell = vm.length_scale
    E_x = (centre - vm.X_data) / ell
    E_p = (centre - vm.P) / ell
    E_all = np.vstack([E_x, E_p])
    e_norm = np.hypot(E_all[:, 0], E_all[:, 1])
    degree = expansion_degree(e_norm, radius / ell)
    if degree is None:
        return None
    a, b, coef = _exponents(degree)

    def psi(E: np.ndarray) -> np.ndarray:
        # rows whose weight underflows are zero (their powers could overflow: 0 · inf)
        w = np.exp(-0.5 * np.einsum("ij,ij->i", E, E))
        out = np.zeros((E.shape[0], a.size))
        live = w > 0.0
        out[live] = _monomials(E[live], a, b, coef) * w[live, None]
        return out

    V1 = solve_triangular(vm.L_data, psi(E_x), lower=True, check_finite=False, overwrite_b=True)
    G = V1.T @ V1
    if vm.P.shape[0]:
        V2 = psi(E_p)
        V2 -= vm.B @ V1
        V2 = solve_triangular(vm.L22, V2, lower=True, check_finite=False, overwrite_b=True)
        G += V2.T @ V2
    return DiscVariance(centre, radius, ell, vm.signal_var, degree, G, a, b, coef)
