"""A situation-adaptive exploitation weight α for Bayes-Swarm's Eq. (8) (``alpha = "auto"``).

The paper fixes α by hand and names a situation-adaptive α as its future work (Sec. 6). A fixed
α fails across arenas because it sets a *capture radius* around x̄*: over the reachable disc
(radius V·T) the spread of g, Δg, collapses when V·T is small against the GP length-scale
(~1e-3 on a 48 m arena, ~0.1 on a 2.4 m one), while h's spread Δh falls like 4/d³ with the
distance d to x̄*. Exploitation wins where α·Δh > (1-α)·Δg, so α fixes a radius (3 m at 0.02,
11 m at 0.4 on case 4) inside which the swarm is pulled onto x̄*, a decoy as readily as the
source.

:class:`AdaptiveAlpha` computes α per decision from what the robot knows (its data, the peers'
plans, its GP), never by comparing values of μ: the GP's amplitude reflects only what was seen,
so it is confidently wrong on a decoy. The default rule (``rule="role"``):

- **verifier**: the robot nearest to the hypothesis (its own position against the peers'
  planned end points) exploits it with α = ``hi`` (1): it heads straight for it. The hypothesis
  is x̄* (Eq. 11), or, once x̄* is refuted (below), the best unrefuted local maximum of μ
  (``tabu``). One robot checks the swarm's best guess — the behaviour the paper's Fig. 5(b) shows
  at its best α ("one robot reaches the source while the others are still exploring");
- **explorers**: every other robot gains knowledge (Eqs. 12-13) and leans towards the peak of
  its *own* basin of μ (gradient ascent of μ from its position), when nobody has sampled that
  peak: the spread-normalised objective w·h/Δh + (1 - w)·g/Δg with w = ``local_w`` (0.5), i.e.
  α' = w·Δg / (w·Δg + (1 - w)·Δh) (:func:`normalised_alpha`). Normalising by the spreads over the
  reachable disc makes the lean the same on a 2.4 m and a 48 m arena: a slope the explorer
  crosses is climbed, whatever the length-scale, while a flat or refuted basin leaves pure
  exploration (α = ``lo`` = 0). Swarm size enters by itself (one verifier among N);
- **decoy clause** (``decoy=True``): the mission ends when a robot comes within ε of the source,
  so an observation p taken while the mission goes on has |source - p| > ε. If a hypothesis lies
  within ε - e of p, the source is not within e of it: it is refuted, a decoy. With e = ε/2
  (``decoy_radius_m`` = ε/2 by default). This is Bayes-Swarm-P's "known fake source" rule with
  the one fact a robot can rely on. A radius of ε itself (e = 0) also fires when x̄* is a
  refined estimate of the true source a few centimetres from a sample, and stops the final
  approach (measured: gen:small:105). No memory is kept: a noisy field can put x̄* off a sample
  near the true source, and the next x̄* is checked again.

Rejected candidates stay reachable for their measurements (``docs/policies.md``, "Adaptive α:
candidates and measurements"): ``rule="coverage"`` (α = lo + (hi - lo)·C^γ with the coverage
C = 1 - mean σ²/σ_f² over a grid of the arena, the posterior variance reduction behind GP-UCB's
information-gain bound; Srinivas et al. 2010), ``rule="const"`` with ``norm=True`` (one
spread-normalised weight for every robot), ``tabu=False``, ``local_w=0``. C is computed, and
logged, only by the rule that uses it (``coverage``): a 12² grid of posterior variances against
400 points costs ~1.4 ms a decision, for a number no other rule reads.

Pure numpy/scipy: no I/O, no clock, deterministic.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from agents.brain.gp import GaussianProcess
from transport.geometry import Arena

__all__ = [
    "RULES",
    "AdaptiveAlpha",
    "AlphaChoice",
    "ascend",
    "best_unrefuted",
    "coverage",
    "nearest_distance",
    "normalised_alpha",
]

RULES = ("role", "coverage", "const")
"""The α rules :class:`AdaptiveAlpha` knows (``const``: ``hi`` always; with the decoy clause)."""


def coverage(gp: GaussianProcess, arena: Arena, grid_size: int = 12) -> float:
    """C = 1 - mean σ²(x)/σ_f² over a ``grid_size``² grid of cell centres of the arena.

    σ² is the GP's latent posterior variance given its data (Eq. 4), σ_f² its prior variance, so
    C ∈ [0, 1]: 0 before any observation, → 1 as the data cover the arena at the GP's
    length-scale. Adding data never lowers it (variance reduction is monotone).

    Args:
        gp: a fitted GP.
        arena: the arena.
        grid_size: nodes per axis.

    Returns:
        C in [0, 1].
    """
    lo, hi = arena.lower, arena.upper
    xs = lo[0] + (np.arange(grid_size) + 0.5) * (hi[0] - lo[0]) / grid_size
    ys = lo[1] + (np.arange(grid_size) + 0.5) * (hi[1] - lo[1]) / grid_size
    pts = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    var = gp.with_pseudo_inputs(None).variance_normalized(pts)
    return float(np.clip(1.0 - var.mean(), 0.0, 1.0))


def nearest_distance(X: np.ndarray, x: np.ndarray) -> float:
    """Distance from ``x`` to the nearest row of ``X`` (inf when X is empty)."""
    X = np.asarray(X, dtype=np.float64).reshape(-1, 2)
    if not len(X):
        return math.inf
    d = X - np.asarray(x, dtype=np.float64)
    return float(np.sqrt(np.einsum("ij,ij->i", d, d).min()))


def ascend(gp: GaussianProcess, arena: Arena, x0: np.ndarray) -> np.ndarray:
    """The local maximum of μ reached from ``x0`` by L-BFGS-B ascent inside the arena (the peak
    of x0's basin; the analytic gradient of the GP mean, coordinates scaled by the arena)."""
    lo, hi = arena.lower, arena.upper
    scale = float(np.max(hi - lo))

    def neg(z: np.ndarray) -> tuple[float, np.ndarray]:
        m, g = gp.predict_mean_grad(z * scale)
        return -m, -g * scale

    res = minimize(neg, arena.clip(np.asarray(x0, dtype=np.float64)) / scale, jac=True,
                   method="L-BFGS-B", bounds=list(zip(lo / scale, hi / scale, strict=True)),
                   options={"ftol": 1e-12, "gtol": 1e-9, "maxiter": 100})  # fmt: skip
    return arena.clip(res.x * scale)


def best_unrefuted(
    gp: GaussianProcess,
    arena: Arena,
    X: np.ndarray,
    radius_m: float,
    *,
    grid_size: int = 50,
    max_candidates: int = 8,
) -> tuple[np.ndarray | None, int]:
    """The highest local maximum of the GP mean that no observation refutes.

    Eq. (11) takes x̄* = argmax μ. Once x̄* is refuted (an observation within ``radius_m``: the
    mission would have ended were it the source), the next hypothesis is the next local maximum
    of μ: the grid nodes (``grid_size``² cell centres) no lower than their 8 neighbours, highest
    first, each refined by :func:`ascend` (an ascent stays in its basin), skipping refined points
    within ``radius_m`` of an observation or of a point already tried.

    Args:
        gp: the fitted GP.
        arena: the arena.
        X: every observation known (before down-sampling), shape (n, 2).
        radius_m: the refutation radius (the decoy clause's).
        grid_size: nodes per axis of the grid of μ.
        max_candidates: most local maxima refined.

    Returns:
        (the hypothesis, or None when every candidate is refuted; how many were refuted).
    """
    lo, hi = arena.lower, arena.upper
    xs = lo[0] + (np.arange(grid_size) + 0.5) * (hi[0] - lo[0]) / grid_size
    ys = lo[1] + (np.arange(grid_size) + 0.5) * (hi[1] - lo[1]) / grid_size
    M = gp.predict_mean_grid(xs, ys)
    P = np.pad(M, 1, constant_values=-np.inf)
    core = P[1:-1, 1:-1]
    peak = np.ones_like(core, dtype=bool)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if di or dj:
                peak &= core >= P[1 + di : P.shape[0] - 1 + di, 1 + dj : P.shape[1] - 1 + dj]
    ii, jj = np.nonzero(peak)
    order = np.argsort(-M[ii, jj], kind="stable")[:max_candidates]
    tried: list[np.ndarray] = []
    refuted = 0
    for k in order:
        x = ascend(gp, arena, np.array([xs[ii[k]], ys[jj[k]]]))
        if any(float(np.hypot(*(x - t))) <= radius_m for t in tried):
            continue  # the same maximum reached from another node
        tried.append(x)
        if nearest_distance(X, x) > radius_m:
            return x, refuted
        refuted += 1
    return None, refuted


def normalised_alpha(w: float, dh: float, dg: float) -> float:
    """α' with argmax of α'·h + (1-α')·g equal to that of w·h/Δh + (1-w)·g/Δg.

    w·h/Δh + (1-w)·g/Δg = K·(α'·h + (1-α')·g) with K = w/Δh + (1-w)/Δg > 0, hence
    α' = w·Δg / (w·Δg + (1-w)·Δh). A term that is flat over the fan cannot decide: Δh = 0 gives
    α' = 0 (g alone), Δg = 0 gives α' = 1 (h alone), both zero give w.
    """
    if dh <= 0.0 and dg <= 0.0:
        return float(w)
    if dh <= 0.0:
        return 0.0
    if dg <= 0.0:
        return 1.0
    return float(w * dg / (w * dg + (1.0 - w) * dh))


def _normalised(w: float) -> Callable[[float, float], float]:
    return lambda dh, dg: normalised_alpha(w, dh, dg)


@dataclass(frozen=True)
class AlphaChoice:
    """One decision's α, the point h pulls towards, and why.

    Attributes:
        alpha: α of Eq. (8) (a number), or a function of the fan's spreads (Δh, Δg) when it is
            spread-normalised (then the acquisition reports the number it used).
        target: the point h pulls towards (Eq. 10's x̄*): the hypothesis, or an explorer's local
            peak.
        coverage: C of :func:`coverage`, in [0, 1], under the ``coverage`` rule; None under
            the others (which do not read it).
        role: 1.0 for the verifier (the robot nearest the hypothesis), 0.0 for an explorer.
        decoy: 1.0 when x̄* (Eq. 11) is refuted (an observation within ``decoy_radius_m``).
        d_sample_m: distance from x̄* to the nearest observation, metres.
        refuted: how many local maxima of μ were refuted before the hypothesis (0: x̄* itself).
        local: 1.0 when an explorer leans towards its local peak.
    """

    alpha: float | Callable[[float, float], float]
    target: np.ndarray
    coverage: float | None
    role: float
    decoy: float
    d_sample_m: float
    refuted: float = 0.0
    local: float = 0.0


class AdaptiveAlpha:
    """The situation-adaptive α of ``alpha = "auto"`` (see the module docstring).

    Args:
        rule: ``"role"`` (verifier ``hi``, explorers ``lo`` or their local lean), ``"coverage"``
            (lo + (hi - lo)·C^γ for every robot) or ``"const"`` (``hi`` for every robot).
        lo, hi: the low and high α (in [0, 1], lo <= hi).
        gamma: the coverage exponent γ (> 0).
        decoy: apply the decoy clause.
        decoy_radius_m: an observation this close refutes a hypothesis; default half the
            mission's ε (``epsilon_m``).
        norm: read the rule's value as the weight w of the spread-normalised objective.
        tabu: once x̄* is refuted, pursue the best unrefuted local maximum of μ (else α = 0
            until x̄* moves).
        local_w: the explorers' spread-normalised lean towards the unrefuted peak of their own
            basin of μ, in [0, 1] (0: pure knowledge gain); ``role`` only.
        grid_size: nodes per axis of the coverage grid.
        epsilon_m: the mission's success radius ε.

    Raises:
        ValueError: a parameter out of range.
    """

    def __init__(
        self,
        *,
        rule: str = "role",
        lo: float = 0.0,
        hi: float = 1.0,
        gamma: float = 2.0,
        decoy: bool = True,
        decoy_radius_m: float | None = None,
        norm: bool = False,
        tabu: bool = True,
        local_w: float = 0.5,
        grid_size: int = 12,
        epsilon_m: float = 0.05,
    ) -> None:
        if rule not in RULES:
            raise ValueError(f"'auto_rule' must be one of {', '.join(RULES)} (got {rule!r})")
        for name, v in (("auto_lo", lo), ("auto_hi", hi), ("auto_local_w", local_w)):
            if not (isinstance(v, int | float) and not isinstance(v, bool) and 0.0 <= v <= 1.0):
                raise ValueError(f"'{name}' must be a number in [0, 1] (got {v!r})")
        if lo > hi:
            raise ValueError(f"'auto_lo' must be <= 'auto_hi' (got {lo!r} > {hi!r})")
        if not (isinstance(gamma, int | float) and math.isfinite(gamma) and gamma > 0.0):
            raise ValueError(f"'auto_gamma' must be a finite number > 0 (got {gamma!r})")
        radius = 0.5 * epsilon_m if decoy_radius_m is None else decoy_radius_m
        if not (isinstance(radius, int | float) and math.isfinite(radius) and radius >= 0.0):
            raise ValueError(f"'auto_decoy_radius_m' must be a number >= 0 (got {radius!r})")
        if not (isinstance(grid_size, int) and grid_size >= 2):
            raise ValueError(f"'grid_size' must be an int >= 2 (got {grid_size!r})")
        self.rule = rule
        self.lo = float(lo)
        self.hi = float(hi)
        self.gamma = float(gamma)
        self.decoy = bool(decoy)
        self.decoy_radius_m = float(radius)
        self.norm = bool(norm)
        self.tabu = bool(tabu)
        self.local_w = float(local_w)
        self.grid_size = int(grid_size)

    def choose(
        self,
        gp: GaussianProcess,
        arena: Arena,
        x_star: np.ndarray,
        position: np.ndarray,
        X: np.ndarray,
        peer_segments: np.ndarray,
    ) -> AlphaChoice:
        """α and the target of h for one decision.

        Order: the decoy clause on x̄* (and the tabu hypothesis), then the role against the
        hypothesis, then the rule's α, then an explorer's local lean.

        Args:
            gp: the robot's fitted GP (its data only; the peers' plans do not enter C).
            arena: the arena.
            x_star: x̄* of this decision (Eq. 11).
            position: the robot's position x_r.
            X: every observation the robot knows (own and peers', before down-sampling: a
                thinned set could drop the sample that refutes a hypothesis), shape (n, 2).
            peer_segments: the peers' planned segments (start, end), shape (m, 2, 2).

        Returns:
            The choice with its diagnostics.
        """
        x_star = np.asarray(x_star, dtype=np.float64)
        position = np.asarray(position, dtype=np.float64)
        X = np.asarray(X, dtype=np.float64).reshape(-1, 2)
        c = coverage(gp, arena, self.grid_size) if self.rule == "coverage" else None
        d_sample = nearest_distance(X, x_star)
        is_decoy = self.decoy and d_sample <= self.decoy_radius_m
        hypothesis: np.ndarray | None = x_star
        refuted = 0
        if is_decoy:  # x̄* is known not to be the source: the next hypothesis, if any
            hypothesis, refuted = (
                best_unrefuted(gp, arena, X, self.decoy_radius_m) if self.tabu else (None, 0)
            )
            refuted = max(refuted, 1)  # x̄* itself is usually the first grid candidate
        aim = x_star if hypothesis is None else hypothesis
        ends = np.asarray(peer_segments, dtype=np.float64).reshape(-1, 2, 2)[:, 1, :]
        d_self = float(np.hypot(*(position - aim)))
        d_peer = float(np.sqrt(((ends - aim) ** 2).sum(axis=1)).min()) if len(ends) else math.inf
        verifier = d_self <= d_peer
        if hypothesis is None:
            value = 0.0  # every hypothesis refuted: knowledge gain only
        elif self.rule == "role":
            value = self.hi if verifier else self.lo
        elif c is not None:  # the coverage rule
            value = self.lo + (self.hi - self.lo) * c**self.gamma
        else:
            value = self.hi
        alpha: float | Callable[[float, float], float] = value
        if self.norm and hypothesis is not None:
            alpha = _normalised(value)
        local = False
        if self.rule == "role" and not verifier and self.local_w > 0.0:
            peak = ascend(gp, arena, position)
            if nearest_distance(X, peak) > self.decoy_radius_m:
                aim, alpha, local = peak, _normalised(self.local_w), True
        return AlphaChoice(
            alpha=alpha,
            target=aim,
            coverage=c,
            role=float(verifier),
            decoy=float(is_decoy),
            d_sample_m=d_sample if math.isfinite(d_sample) else -1.0,
            refuted=float(refuted),
            local=float(local),
        )
