"""Ground-truth signal fields: a sum of isotropic Gaussian peaks over a rectangular arena.

The field is what the simulator serves and what the referee measures success against. It lives
in ``scenarios/`` because it is ground truth: robots never import it, they sense it only through
the simulator's queryable.

    f(x) = sum_i a_i exp(-|x - c_i|^2 / (2 sigma_i^2))

The global source is the numerical argmax of the noise-free field over the closed arena, not the
tallest peak's centre: where peaks overlap, the argmax moves (case 2's source sits below its
tallest peak's centre).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.optimize import minimize

if TYPE_CHECKING:
    from scenarios.schema import Scenario

__all__ = ["FieldGrid", "GaussianMixtureField", "LocalMax"]

# Multi-start grid for the maximisers: per axis. Peaks narrower than ~arena/GRID could hide
# between grid nodes, so every peak centre inside (or clipped into) the arena is a start too.
_GRID = 61
CHUNK_TERMS = 1 << 17
"""Most point-peak terms evaluated at once (each a few float64 temporaries: ~1 MB per array)."""
MAX_STARTS = 128
"""Most multi-start points refined. A field with many peaks has one start per peak centre (10,000
peaks: 10,001 starts, 220 s of refinement); beyond this many only the highest starts (by field
value) are refined, which keeps a 10,000-peak field's source to a few seconds. Fields with fewer
starts (every built-in scenario) refine them all, exactly as before."""


@dataclass(frozen=True)
class LocalMax:
    """One local maximum of the field over the arena.

    Attributes:
        location: ``(x, y)`` in metres, shape (2,).
        value: the field there.
        on_boundary: whether it is a constrained maximum on the arena's edge.
    """

    location: np.ndarray
    value: float
    on_boundary: bool = False

    def __iter__(self) -> Any:
        # Unpacks as (location, value), the documented pair.
        return iter((self.location, self.value))


@dataclass(frozen=True)
class FieldGrid:
    """The field sampled on a regular grid (for plots and mapping RMSE).

    Attributes:
        x: node abscissae, shape (nx,).
        y: node ordinates, shape (ny,).
        X: ``meshgrid(x, y)[0]``, shape (ny, nx).
        Y: ``meshgrid(x, y)[1]``, shape (ny, nx).
        values: the field at the nodes, shape (ny, nx).
    """

    x: np.ndarray
    y: np.ndarray
    X: np.ndarray
    Y: np.ndarray
    values: np.ndarray

    @property
    def points(self) -> np.ndarray:
        """The nodes as rows ``(x, y)``, shape (ny * nx, 2), row-major like ``values.ravel()``."""
        return np.column_stack([self.X.ravel(), self.Y.ravel()])


class GaussianMixtureField:
    """A noise-free sum of isotropic Gaussian peaks on a rectangular arena.

    Evaluation is vectorised over any leading shape: ``value`` maps ``(..., 2)`` to ``(...)``,
    ``gradient`` to ``(..., 2)`` and ``hessian`` to ``(..., 2, 2)``. Instances are immutable;
    the global source and the local maxima are computed once, on first use.

    Args:
        peaks: the terms, each a :class:`scenarios.schema.Peak` (or anything with ``center``,
            ``amplitude`` and ``sigma`` attributes) or a tuple ``(center, amplitude, sigma)``.
        bounds: the arena ``[[xmin, xmax], [ymin, ymax]]`` in metres.

    Raises:
        ValueError: no peaks, non-finite numbers, a non-positive sigma, or unordered bounds.
    """

    def __init__(self, peaks: Iterable[Any], bounds: Sequence[Sequence[float]]) -> None:
        centers, amplitudes, sigmas = [], [], []
        for peak in peaks:
            if hasattr(peak, "center"):
                c, a, s = peak.center, peak.amplitude, peak.sigma
            else:
                c, a, s = peak
            centers.append(c)
            amplitudes.append(a)
            sigmas.append(s)
        self.centers = np.asarray(centers, dtype=float).reshape(-1, 2)
        self.amplitudes = np.asarray(amplitudes, dtype=float)
        self.sigmas = np.asarray(sigmas, dtype=float)
        self.bounds = np.asarray(bounds, dtype=float)
        if len(self.amplitudes) == 0:
            raise ValueError("a field needs at least one peak")
        if self.bounds.shape != (2, 2):
            raise ValueError(f"bounds must be [[xmin, xmax], [ymin, ymax]] (got {bounds!r})")
        arrays = (self.centers, self.amplitudes, self.sigmas, self.bounds)
        if not all(np.all(np.isfinite(a)) for a in arrays):
            raise ValueError("peaks and bounds must be finite")
        if np.any(self.sigmas <= 0):
            raise ValueError(f"sigma must be > 0 (got {self.sigmas.tolist()})")
        if np.any(self.bounds[:, 0] >= self.bounds[:, 1]):
            raise ValueError(f"bounds must be ordered, min < max (got {self.bounds.tolist()})")
        for a in (*arrays,):
            a.setflags(write=False)
        self._inv2s2 = 1.0 / (2.0 * self.sigmas**2)
        self._candidates: list[LocalMax] | None = None
        self._maxima: dict[float, list[LocalMax]] = {}

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> GaussianMixtureField:
        """The field of ``scenario`` (its peaks on its arena)."""
        return cls(scenario.field.peaks, scenario.arena.bounds)

    @property
    def lower(self) -> np.ndarray:
        """``(xmin, ymin)``."""
        return self.bounds[:, 0]

    @property
    def upper(self) -> np.ndarray:
        """``(xmax, ymax)``."""
        return self.bounds[:, 1]

    # --- evaluation ---------------------------------------------------------------------------

    def _terms(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Offsets ``d = x - c_i`` (..., k, 2) and weighted terms ``w_i(x)`` (..., k)."""
        p = np.asarray(points, dtype=float)
        d = p[..., None, :] - self.centers  # (..., k, 2)
        w = self.amplitudes * np.exp(-np.einsum("...j,...j->...", d, d) * self._inv2s2)  # (..., k)
        return d, w

    def _chunked(self, points: np.ndarray, kernel, tail: tuple[int, ...]) -> np.ndarray:
        """``kernel`` over ``points`` (..., 2) in row chunks of at most ``CHUNK_TERMS`` terms.

        Every point is computed exactly as in one pass (the chunks split points, never peaks),
        so results do not depend on the chunk size; only the memory does: a few arrays of
        ``CHUNK_TERMS`` floats instead of points x peaks.
        """
        p = np.asarray(points, dtype=float)
        if p.shape[-1:] != (2,):
            raise ValueError(f"points must have shape (..., 2) (got {p.shape})")
        lead = p.shape[:-1]
        rows = max(1, CHUNK_TERMS // len(self.amplitudes))
        if math.prod(lead) <= rows:
            return kernel(p)  # one pass, in the caller's shape
        flat = p.reshape(-1, 2)
        out = np.empty((len(flat), *tail))
        for start in range(0, len(flat), rows):
            out[start : start + rows] = kernel(flat[start : start + rows])
        return out.reshape(lead + tail)

    def _value_kernel(self, p: np.ndarray) -> np.ndarray:
        # The same arithmetic as ``_terms`` (d_x^2 + d_y^2, times -1/(2 sigma^2), exp, times a,
        # summed), bit for bit, without the (..., k, 2) offsets array: ~5x faster.
        r2 = p[..., 0, None] - self.centers[:, 0]
        r2 *= r2
        dy = p[..., 1, None] - self.centers[:, 1]
        dy *= dy
        r2 += dy
        r2 *= -self._inv2s2
        np.exp(r2, out=r2)
        r2 *= self.amplitudes
        return r2.sum(axis=-1)

    def _gradient_kernel(self, p: np.ndarray) -> np.ndarray:
        d, w = self._terms(p)
        return -np.einsum("...k,...kj->...j", w * (2.0 * self._inv2s2), d)

    def _hessian_kernel(self, p: np.ndarray) -> np.ndarray:
        d, w = self._terms(p)
        s2 = 2.0 * self._inv2s2  # 1 / sigma^2
        outer = np.einsum("...k,...ki,...kj->...ij", w * s2**2, d, d)
        return outer - np.einsum("...k->...", w * s2)[..., None, None] * np.eye(2)

    def value(self, points: np.ndarray) -> np.ndarray:
        """The field at ``points``.

        Memory stays bounded whatever the number of peaks: points are taken in chunks of at
        most ``CHUNK_TERMS`` point-peak terms.

        Args:
            points: shape ``(..., 2)``, e.g. ``(n, 2)``.

        Returns:
            Shape ``(...)``, e.g. ``(n,)``.

        Raises:
            ValueError: the last axis is not of length 2.
        """
        return self._chunked(points, self._value_kernel, ())

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Same as :meth:`value`."""
        return self.value(points)

    def gradient(self, points: np.ndarray) -> np.ndarray:
        """The analytic gradient ``grad f = -sum_i w_i (x - c_i) / sigma_i^2``.

        Args:
            points: shape ``(..., 2)``.

        Returns:
            Shape ``(..., 2)``.

        Raises:
            ValueError: the last axis is not of length 2.
        """
        return self._chunked(points, self._gradient_kernel, (2,))

    def hessian(self, points: np.ndarray) -> np.ndarray:
        """The analytic Hessian ``sum_i w_i / sigma_i^2 (d d^T / sigma_i^2 - I)``, ``d = x - c_i``.

        Args:
            points: shape ``(..., 2)``.

        Returns:
            Shape ``(..., 2, 2)``.

        Raises:
            ValueError: the last axis is not of length 2.
        """
        return self._chunked(points, self._hessian_kernel, (2, 2))

    def grid(self, nx: int, ny: int | None = None) -> FieldGrid:
        """Sample the field on an ``nx`` by ``ny`` grid spanning the arena, edges included.

        Args:
            nx: nodes along x, >= 2.
            ny: nodes along y, >= 2 (default ``nx``).

        Returns:
            A :class:`FieldGrid`; ``values[j, i]`` is the field at ``(x[i], y[j])``.

        Raises:
            ValueError: fewer than 2 nodes along an axis.
        """
        ny = nx if ny is None else ny
        if nx < 2 or ny < 2:
            raise ValueError(f"a grid needs at least 2 nodes per axis (got {nx} x {ny})")
        x = np.linspace(self.bounds[0, 0], self.bounds[0, 1], nx)
        y = np.linspace(self.bounds[1, 0], self.bounds[1, 1], ny)
        X, Y = np.meshgrid(x, y)
        return FieldGrid(x, y, X, Y, self.value(np.stack([X, Y], axis=-1)))

    # --- maxima -------------------------------------------------------------------------------

    def global_source(self) -> tuple[np.ndarray, float]:
        """The global maximum of the noise-free field over the closed arena.

        Multi-start: every node of a 61 x 61 grid that is no lower than its 8 neighbours, and
        every peak centre clipped into the arena, is refined by L-BFGS-B with the box bounds
        and the analytic gradient, then polished by Newton steps where the Hessian is negative
        definite. The best refined point wins. Computed once and cached. With more than
        ``MAX_STARTS`` starts (fields of more than about a hundred peaks) only the
        ``MAX_STARTS`` highest are refined: the source is then the best maximum reached from
        them (a start's climb ends at least as high as it began).

        Returns:
            ``(location, value)``: location shape (2,) in metres, value the field there.
        """
        best = max(self._refined_candidates(), key=lambda m: m.value)
        return best.location.copy(), best.value

    def local_maxima(self, tol: float = 1e-4) -> list[tuple[np.ndarray, float]]:
        """Every strict local maximum of the field over the closed arena, highest first.

        Candidates come from the same multi-start refinement as :meth:`global_source` (so a
        field with more than ``MAX_STARTS`` starts lists the maxima reached from its highest
        ones, not necessarily all), are merged when closer than ``tol`` metres, and are kept
        only if they pass the second-order test for a box-constrained maximum. With ``g`` the
        gradient and ``H`` the Hessian there:

        - a coordinate at a bound is *active* if ``g`` points outward across that bound
          (strictly, beyond a tiny tolerance) — the field would still grow outside the arena;
        - every other (*free*) coordinate must have ``g`` = 0 (to tolerance), and ``H``
          restricted to the free coordinates must be negative definite.

        So an interior point is a maximum when the gradient vanishes and ``H`` is negative
        definite, an edge point when the outward gradient is non-zero and the field curves down
        along the edge, and a corner when the gradient points out of both sides. Points where
        the optimiser merely stopped against the boundary with an inward gradient, saddles and
        flat spots are rejected.

        Args:
            tol: merge distance in metres for candidates that are the same maximum.

        Returns:
            ``[(location, value), ...]`` sorted by value, descending; the first is the global
            source. Each item is a :class:`LocalMax` (it unpacks as ``(location, value)`` and
            also tells whether it lies on the boundary).
        """
        if tol not in self._maxima:
            merged = self._merge(self._refined_candidates(), tol)
            self._maxima[tol] = [m for m in merged if self._is_strict_max(m.location)]
        return list(self._maxima[tol])

    # --- internals ----------------------------------------------------------------------------

    def _starts(self) -> np.ndarray:
        g = self.grid(_GRID)
        v = np.pad(g.values, 1, constant_values=-np.inf)
        core = v[1:-1, 1:-1]
        is_peak = np.ones_like(core, dtype=bool)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if dx or dy:
                    is_peak &= core >= v[1 + dy : v.shape[0] - 1 + dy, 1 + dx : v.shape[1] - 1 + dx]
        starts = [g.points[is_peak.ravel()], np.clip(self.centers, self.lower, self.upper)]
        return np.unique(np.vstack(starts), axis=0)

    def _refined_candidates(self) -> list[LocalMax]:
        if self._candidates is None:
            self._candidates = self._refine_all()
        return self._candidates

    def _refine_all(self) -> list[LocalMax]:
        box = list(map(tuple, self.bounds))
        scale = float(self.amplitudes.max())
        out = []
        starts = self._starts()
        if len(starts) > MAX_STARTS:
            # The highest first; a stable sort keeps the choice deterministic on ties.
            starts = starts[np.argsort(-self.value(starts), kind="stable")[:MAX_STARTS]]
        for x0 in starts:
            res = minimize(
                lambda x: (-self.value(x) / scale, -self.gradient(x) / scale),
                x0,
                jac=True,
                method="L-BFGS-B",
                bounds=box,
                options={"ftol": 1e-15, "gtol": 1e-13, "maxiter": 500},
            )
            x = self._polish(np.asarray(res.x, dtype=float))
            x.setflags(write=False)
            out.append(LocalMax(x, float(self.value(x)), bool(self._on_boundary(x).any())))
        return out

    def _polish(self, x: np.ndarray) -> np.ndarray:
        """Newton steps on the free coordinates, to take the optimum to machine precision."""
        for _ in range(20):
            free = ~self._on_boundary(x)
            if not free.any():
                return x
            g = self.gradient(x)[free]
            H = self.hessian(x)[np.ix_(free, free)]
            if np.any(np.linalg.eigvalsh(H) >= 0):
                return x
            step = np.zeros(2)
            step[free] = -np.linalg.solve(H, g)
            x_new = np.clip(x + step, self.lower, self.upper)
            if self.value(x_new) < self.value(x):
                return x
            if np.max(np.abs(x_new - x)) < 1e-15 * (1.0 + np.max(np.abs(x))):
                return x_new
            x = x_new
        return x

    def _on_boundary(self, x: np.ndarray) -> np.ndarray:
        eps = 1e-9 * (self.upper - self.lower)
        return (x <= self.lower + eps) | (x >= self.upper - eps)

    def _is_strict_max(self, x: np.ndarray) -> bool:
        g = self.gradient(x)
        H = self.hessian(x)
        # Gradient tolerance relative to the field's natural slope scale a / sigma.
        gtol = 1e-6 * float(np.max(self.amplitudes / self.sigmas))
        at_low = x <= self.lower + 1e-9 * (self.upper - self.lower)
        at_high = x >= self.upper - 1e-9 * (self.upper - self.lower)
        active = (at_low & (g < -gtol)) | (at_high & (g > gtol))
        free = ~active
        if np.any(np.abs(g[free]) > gtol):
            return False  # not stationary along a free direction: not a maximum
        if not free.any():
            return True  # corner with the gradient pointing out of both sides
        curvature = np.linalg.eigvalsh(H[np.ix_(free, free)])
        htol = 1e-9 * float(np.max(self.amplitudes / self.sigmas**2))
        return bool(np.all(curvature < -htol))

    @staticmethod
    def _merge(candidates: list[LocalMax], tol: float) -> list[LocalMax]:
        kept: list[LocalMax] = []
        for m in sorted(candidates, key=lambda m: -m.value):
            if all(np.linalg.norm(m.location - k.location) > tol for k in kept):
                kept.append(m)
        return kept

    def __repr__(self) -> str:
        return f"GaussianMixtureField({len(self.amplitudes)} peaks, bounds={self.bounds.tolist()})"
