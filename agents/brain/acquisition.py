"""Bayes-Swarm's acquisition: source seeking h (Eqs. 10-11) and knowledge gain g (Eqs. 12-13).

    x_r^{k+1} = argmax_x  α·h(x) + (1-α)·g(x)   s.t. |x - x_r| ≤ V·T, x in the arena   (Eqs. 8-9)
    h(x) = 1 / (1 + |x - x̄*|²),  x̄* = argmax μ                                     (Eqs. 10-11)
    g(x) = ∫₀¹ σ(s(u)) du / σ_f,  s(u) = u·x + (1-u)·x_r                             (Eqs. 12-13)

σ is the latent std conditioned on the robot's data and on peers' planned-path pseudo-inputs, over
the prior latent std σ_f, so g ∈ [0, 1] like h. h is in metres (not rescaled; see docs).

Candidates lie on rays from x_r; the σ samples of a ray are shared by all its candidate radii
(cumulative trapezoid), so one batched σ evaluation scores the whole fan. Every candidate lies in
the reachable disc, so σ there comes from the kernel's expansion on that disc
(``agents.brain.disc_variance``: equal to the direct solve to float64 rounding) whenever the disc
is small against the length-scale, from the direct solve otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from agents.brain.disc_variance import DiscVariance, disc_variance
from agents.brain.gp import GaussianProcess, VarianceModel, ray_points
from transport.geometry import Arena

__all__ = [
    "AcquisitionResult",
    "expected_source",
    "maximize_acquisition",
    "path_gain",
    "pseudo_inputs",
    "ray_lengths",
    "source_term",
]


def source_term(points: np.ndarray, x_star: np.ndarray) -> np.ndarray:
    """Eq. (10): h(x) = 1 / (1 + |x - x̄*|²), in metres."""
    d = np.asarray(points, dtype=np.float64) - np.asarray(x_star, dtype=np.float64)
    return 1.0 / (1.0 + np.einsum("...i,...i->...", d, d))


def expected_source(
    gp: GaussianProcess,
    arena: Arena,
    *,
    grid_size: int = 50,
    n_starts: int = 3,
    x0: np.ndarray | None = None,
    tol_m: float = 1e-4,
) -> tuple[np.ndarray, float]:
    """Eq. (11): x̄* = argmax of the GP mean over the arena.

    A ``grid_size``² grid (cell centres) plus the training points seed the search; the best
    ``n_starts`` distinct seeds (and ``x0``, e.g. the previous x̄*) are refined together by a
    projected Newton ascent with the analytic gradient and Hessian of the mean inside the arena
    bounds (:func:`_newton_ascent`), to steps below ``tol_m``·1e-3.

    Returns:
        (x̄*, μ(x̄*)).
    """
    lo, hi = arena.lower, arena.upper
    xs = lo[0] + (np.arange(grid_size) + 0.5) * (hi[0] - lo[0]) / grid_size
    ys = lo[1] + (np.arange(grid_size) + 0.5) * (hi[1] - lo[1]) / grid_size
    M = gp.predict_mean_grid(xs, ys)
    grid_pts = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    cand = np.vstack([grid_pts, arena.clip(gp.X_)])
    vals = np.concatenate([M.ravel(), gp.mean_at_training_points()])
    order = np.argsort(-vals, kind="stable")
    starts: list[np.ndarray] = []
    sep = 2.0 * float(np.max(hi - lo)) / grid_size
    for i in order:
        if all(np.max(np.abs(cand[i] - s)) > sep for s in starts):
            starts.append(cand[i])
        if len(starts) >= n_starts:
            break
    if x0 is not None:
        starts.append(arena.clip(np.asarray(x0, dtype=np.float64)))
    best_x, best_v = cand[order[0]].copy(), float(vals[order[0]])
    Z, mu = _newton_ascent(gp, np.array(starts), lo, hi, radius=sep, tol_m=1e-3 * tol_m)
    k = int(np.argmax(mu))  # first of equals: the order of the starts breaks ties
    if mu[k] > best_v:
        best_x, best_v = Z[k].copy(), float(mu[k])
    return best_x, best_v


def _newton_ascent(
    gp: GaussianProcess,
    Z: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    *,
    radius: float,
    tol_m: float,
    max_iter: int = 100,
) -> tuple[np.ndarray, np.ndarray]:
    """Local maxima of the GP mean from each row of Z (2-D), all starts advanced together.

    Each iteration, per start: the coordinates pinned at a bound with the gradient pointing out
    are held; on the free ones, the Newton step -H⁻¹∇μ if H is negative definite there, else
    the gradient direction; the step is capped at a trust radius and projected onto the box.
    An ascent is accepted (the radius doubles, to at most the box's size), anything else is
    rejected (the radius shrinks to a quarter of the step). A start is done when an accepted
    step or the radius is below ``tol_m``, or its projected gradient is zero.

    Returns:
        (the end points, shape (s, d), and the mean there, shape (s,)).
    """
    Z = np.clip(np.asarray(Z, dtype=np.float64), lo, hi)
    mu, g, H = gp.predict_mean_derivatives(Z)
    r = np.full(Z.shape[0], float(radius))
    r_max = float(np.max(hi - lo))
    active = np.ones(Z.shape[0], dtype=bool)
    for _ in range(max_iter):
        a = np.flatnonzero(active)
        if a.size == 0:
            break
        za, ga, ra = Z[a], g[a], r[a]
        free = ~(((za <= lo) & (ga < 0.0)) | ((za >= hi) & (ga > 0.0)))
        gf = np.where(free, ga, 0.0)
        # the Hessian on the free coordinates, -1 on the diagonal of the held ones (2-D)
        h00 = np.where(free[:, 0], H[a, 0, 0], -1.0)
        h11 = np.where(free[:, 1], H[a, 1, 1], -1.0)
        h01 = np.where(free[:, 0] & free[:, 1], H[a, 0, 1], 0.0)
        det = h00 * h11 - h01 * h01
        newton = (h00 < 0.0) & (det > 0.0)  # negative definite
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            p = -np.stack([h11 * gf[:, 0] - h01 * gf[:, 1], h00 * gf[:, 1] - h01 * gf[:, 0]], 1)
            p /= det[:, None]
            gn = np.hypot(gf[:, 0], gf[:, 1])
            p = np.where(newton[:, None], p, gf * (ra / gn)[:, None])
        # A gradient so small that r / |g| overflows: the same step along the unit direction.
        tiny = ~newton & (gn > 0.0) & ~np.isfinite(p).all(axis=1)
        if tiny.any():
            p[tiny] = (gf[tiny] / gn[tiny, None]) * ra[tiny, None]
        p[gn == 0.0] = 0.0
        pn = np.hypot(p[:, 0], p[:, 1])
        cap = pn > ra
        p[cap] *= (ra[cap] / pn[cap])[:, None]
        zn = np.clip(za + p, lo, hi)
        dz = zn - za
        step = np.hypot(dz[:, 0], dz[:, 1])
        mu_n, g_n, H_n = gp.predict_mean_derivatives(zn)
        ok = (mu_n >= mu[a]) & (step > 0.0)
        acc = a[ok]
        Z[acc], mu[acc], g[acc], H[acc] = zn[ok], mu_n[ok], g_n[ok], H_n[ok]
        r[acc] = np.minimum(2.0 * ra[ok], r_max)
        r[a[~ok]] = 0.25 * step[~ok]
        done = (ok & (step <= tol_m)) | (~ok & (r[a] <= tol_m)) | (gn == 0.0)
        active[a[done]] = False
    return Z, mu


def ray_lengths(position: np.ndarray, directions: np.ndarray, arena: Arena) -> np.ndarray:
    """Distance from ``position`` along each unit direction to the arena boundary."""
    p = arena.clip(np.asarray(position, dtype=np.float64))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        t_hi = np.where(directions > 0, (arena.upper - p) / directions, np.inf)
        t_lo = np.where(directions < 0, (arena.lower - p) / directions, np.inf)
    return np.maximum(np.minimum(t_hi, t_lo).min(axis=1), 0.0)


def path_gain(
    vm: VarianceModel, start: np.ndarray, ends: np.ndarray, n_nodes: int = 17
) -> np.ndarray:
    """Eq. (12) for arbitrary end points: the trapezoid mean of σ/σ_f along each straight path.

    Args:
        vm: variance model (data + pseudo-inputs).
        start: x_r, shape (2,).
        ends: end points, shape (k, 2).
        n_nodes: trapezoid nodes per path, including both ends.
    """
    ends = np.atleast_2d(np.asarray(ends, dtype=np.float64))
    u = np.linspace(0.0, 1.0, n_nodes)
    pts = start[None, None, :] + u[None, :, None] * (ends - start)[:, None, :]
    s = vm.std_normalized(pts.reshape(-1, 2)).reshape(len(ends), n_nodes)
    return (s[:, 1:] + s[:, :-1]).sum(axis=1) / (2.0 * (n_nodes - 1))


def _ray_gain(
    vm: VarianceModel | DiscVariance, position, dirs, lengths, n_radii
) -> tuple[np.ndarray, np.ndarray]:
    """g at radii r_k = k·len/n_radii (k = 1..n_radii) of every ray, sharing σ samples.

    Returns (points (n_rays, n_radii, 2), g (n_rays, n_radii)).
    """
    pts = ray_points(position, dirs, lengths, n_radii)
    v0, v = vm.variance_on_rays(position, dirs, lengths, n_radii)
    s0, s = math.sqrt(v0), np.sqrt(v)
    # cumulative trapezoid with equal steps; mean over the path = integral / length
    seg = 0.5 * (s + np.concatenate([np.full((len(dirs), 1), s0), s[:, :-1]], axis=1))
    g = np.cumsum(seg, axis=1) / np.arange(1, n_radii + 1)
    return pts, g


def pseudo_inputs(segments: np.ndarray, spacing_m: float) -> np.ndarray:
    """Peers' planned sample points: along each segment (start, end) every ``spacing_m`` metres
    after the start, and the end point itself (the samples the peer will take).

    Segment by segment in order: points a + u(b - a) at u = k·spacing/|b - a|, k = 1, 2, ...,
    ⌊|b - a|/spacing + 1e-9⌋, then u = 1 unless the last step already lands within 1e-9 of the
    end; a segment shorter than 1e-12 m gives its end b. All segments at once (at 100 robots a
    decision samples 99 of them), with the arithmetic of the one-segment formula.
    """
    segs = np.asarray(segments, dtype=np.float64).reshape(-1, 2, 2)
    if not len(segs):
        return np.zeros((0, 2))
    a, b = segs[:, 0], segs[:, 1]
    d = b - a
    length = np.hypot(d[:, 0], d[:, 1])
    moving = length > 1e-12
    safe = np.where(moving, length, 1.0)
    steps = np.where(moving, np.floor(length / spacing_m + 1e-9), 0.0).astype(np.int64)
    lands = moving & (steps > 0) & ((steps * spacing_m) / safe >= 1.0 - 1e-9)
    count = np.where(moving, steps + ~lands, 1)
    seg = np.repeat(np.arange(len(segs)), count)
    k = np.arange(len(seg)) - np.repeat(np.cumsum(count) - count, count) + 1
    u = np.where(k <= steps[seg], (k * spacing_m) / safe[seg], 1.0)
    pts = a[seg] + u[:, None] * d[seg]
    still = ~moving[seg]
    pts[still] = b[seg[still]]
    return pts


@dataclass
class AcquisitionResult:
    """The chosen waypoint and the terms of the objective there.

    ``dh`` and ``dg`` are the spreads (max - min) of h and g over the coarse candidate fan, i.e.
    over the reachable disc; ``alpha`` is the α the objective used (given, or computed from the
    spreads by a callable ``alpha``).
    """

    waypoint: np.ndarray
    value: float
    h: float
    g: float
    exploratory: bool
    n_candidates: int
    dh: float = 0.0
    dg: float = 0.0
    alpha: float = math.nan


def maximize_acquisition(
    vm: VarianceModel,
    x_star: np.ndarray,
    position: np.ndarray,
    reach_m: float,
    arena: Arena,
    *,
    alpha: float | Callable[[float, float], float],
    min_step_m: float,
    n_rays: int = 64,
    n_radii: int = 8,
    phase: float = 0.0,
    refine_rounds: int = 3,
    refine_radii: int = 16,
    near_source_m: float = 5e-3,
) -> AcquisitionResult:
    """Eqs. (8)-(9): maximise α·h + (1-α)·g over the reachable disc inside the arena.

    Candidates: ``n_rays`` rays at angles (j + phase)·2π/n_rays plus one ray aimed at x̄*, each
    clipped to min(reach, distance to the arena boundary), scored at ``n_radii`` radii (so x̄*
    itself is a candidate when within reach). Refinement: ``refine_rounds`` rounds of four rays
    at ±¼, ±½ of the current angular spacing around the best ray (halving the spacing each
    round), each scored at ``refine_radii`` radii. Every candidate satisfies both constraints by
    construction. σ comes from ``disc_variance(vm, x_r, reach_m)`` when it applies (the same
    values to float64 rounding, a fraction of the cost), else from ``vm`` directly.

    ``alpha`` is α of Eq. (8), or a function ``alpha(dh, dg)`` of the spreads of h and g over the
    coarse fan (an adaptive α, ``agents.brain.alpha``); it is evaluated once, before refinement.

    No standing still: if the best step is shorter than ``min_step_m`` and is not the final
    approach onto a reachable x̄* (farther than ``near_source_m``), the robot takes the
    exploratory step: the end point of the full-length ray (length ≥ ``min_step_m``) with the
    largest g, ties to the lowest angle index.
    """
    position = arena.clip(np.asarray(position, dtype=np.float64))
    x_star = np.asarray(x_star, dtype=np.float64)
    ang = (np.arange(n_rays) + phase) * (2.0 * math.pi / n_rays)
    dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    to_star = x_star - position
    d_star = float(np.hypot(*to_star))
    if d_star > 1e-12:
        dirs = np.vstack([dirs, to_star / d_star])
    lengths = np.minimum(ray_lengths(position, dirs, arena), reach_m)
    if d_star > 1e-12:
        lengths[-1] = min(lengths[-1], d_star)
    disc = disc_variance(vm, position, reach_m)
    sigma: VarianceModel | DiscVariance = vm if disc is None else disc
    pts, g = _ray_gain(sigma, position, dirs, lengths, n_radii)
    h = source_term(pts, x_star)
    live = lengths > 0.0
    dh = float(np.ptp(h[live])) if live.any() else 0.0
    dg = float(np.ptp(g[live])) if live.any() else 0.0
    if callable(alpha):
        alpha = float(alpha(dh, dg))
    f = alpha * h + (1.0 - alpha) * g
    f[~live] = -np.inf
    n_cand = f.size
    j, k = np.unravel_index(int(np.argmax(f)), f.shape)
    best = (float(f[j, k]), pts[j, k].copy(), float(h[j, k]), float(g[j, k]))
    best_angle = math.atan2(dirs[j, 1], dirs[j, 0])
    spacing = 2.0 * math.pi / n_rays
    for _ in range(refine_rounds):
        a = best_angle + spacing * np.array([-0.5, -0.25, 0.25, 0.5])
        rd = np.stack([np.cos(a), np.sin(a)], axis=1)
        rl = np.minimum(ray_lengths(position, rd, arena), reach_m)
        rp, rg = _ray_gain(sigma, position, rd, rl, refine_radii)
        rh = source_term(rp, x_star)
        rf = alpha * rh + (1.0 - alpha) * rg
        rf[rl <= 0.0] = -np.inf
        n_cand += rf.size
        jj, kk = np.unravel_index(int(np.argmax(rf)), rf.shape)
        if rf[jj, kk] > best[0]:
            best = (float(rf[jj, kk]), rp[jj, kk].copy(), float(rh[jj, kk]), float(rg[jj, kk]))
            best_angle = float(a[jj])
        spacing *= 0.5
    value, wp, hv, gv = best
    step = float(np.hypot(*(wp - position)))
    star_reachable = d_star <= reach_m + 1e-12 and d_star > near_source_m
    # A short step is allowed only when it is the final approach onto a reachable x̄* (the last
    # centimetres); any other short step is standing still (at α = 0 it looped forever).
    onto_star = star_reachable and float(np.hypot(*(wp - x_star))) <= near_source_m
    exploratory = False
    if step < min_step_m and not onto_star:
        full = np.where(lengths[:n_rays] >= min_step_m)[0]
        if full.size:
            jj = int(full[np.argmax(g[full, -1])])
            wp, hv, gv = pts[jj, -1].copy(), float(h[jj, -1]), float(g[jj, -1])
            value = alpha * hv + (1.0 - alpha) * gv
            exploratory = True
    # numerical safety: projection onto the box then onto the disc never increases the step
    wp = arena.clip(wp)
    d = wp - position
    dn = float(np.hypot(*d))
    if dn > reach_m:
        wp = position + d * (reach_m / dn)
    return AcquisitionResult(wp, value, hv, gv, exploratory, n_cand, dh, dg, float(alpha))
