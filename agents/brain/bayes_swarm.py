"""The Bayes-Swarm policy (Alg. 2, takeDecision), built on the GP and the acquisition."""

from __future__ import annotations

import math
import time

import numpy as np

from agents.brain.acquisition import expected_source, maximize_acquisition, pseudo_inputs
from agents.brain.alpha import AdaptiveAlpha
from agents.brain.downsample import IncrementalThinner, downsample
from agents.brain.first_decision import first_waypoint
from agents.brain.gp import GaussianProcess
from agents.brain.policy import Decision, DecisionState, MotionSpec
from transport.geometry import Arena
from transport.rng import keyed_uniform

__all__ = ["PSEUDO_AUTO", "BayesSwarmPolicy", "arena_gp"]

PSEUDO_AUTO = (50, 200)
"""``pseudo_max="auto"``: all peers' pseudo-inputs below this many robots, at most this many
above (measured in ``docs/performance.md``)."""


def arena_gp(
    arena: Arena,
    motion: MotionSpec,
    *,
    min_points_for_mle: int = 30,
    refit_every: int = 1,
    prior_length_scale_m: float | None = None,
    mle_max_points: int | None = None,
    warm_max_iter: int | None = None,
    noise_var_min: float = 1e-6,
) -> GaussianProcess:
    """The knowledge model's GP with priors and bounds set from the arena and the sampling.

    Prior length-scale a quarter of the arena's shorter side (used until ``min_points_for_mle``
    points exist); length-scale bounds from two sample spacings to twice the arena diagonal;
    normalised signal variance 1e-2..1e2; noise variance ``noise_var_min``..1 (normalised
    units: 1e-4 is MATLAB fitrgp's floor σ_n >= 1e-2·std(y)). ``mle_max_points`` and
    ``warm_max_iter`` bound a refit's cost (``GaussianProcess``); by default the MLE is exact.
    """
    spacing = motion.speed_mps / motion.sample_rate_hz
    size = arena.size
    diag = float(np.hypot(*size))
    ell0 = float(min(size)) / 4.0 if prior_length_scale_m is None else prior_length_scale_m
    ell_lo = min(2.0 * spacing, ell0)
    return GaussianProcess(
        length_scale=ell0,
        signal_var=1.0,
        noise_var=max(1e-4, noise_var_min),
        length_scale_bounds=(ell_lo, max(2.0 * diag, ell0)),
        signal_var_bounds=(1e-2, 1e2),
        noise_var_bounds=(noise_var_min, 1.0),
        min_points_for_mle=min_points_for_mle,
        refit_every=refit_every,
        mle_max_points=mle_max_points,
        warm_max_iter=warm_max_iter,
    )


class BayesSwarmPolicy:
    """Bayes-Swarm (Ghassemi & Chowdhury, IDETC 2019), one instance per robot.

    Args:
        arena: the arena bounds.
        motion: speed V, sample rate, Alg. 1's spread Δθ, success radius ε.
        seed: mission seed; with (robot, decision index) it sets the angular phase of the
            candidate rays (``keyed_uniform(seed, "policy", "bayes-swarm", robot, k)``).
        robot, n_robots: this robot's id and the swarm size (every policy takes them; the
            decision state carries them too).
        alpha: exploitation coefficient α of Eq. (8): a number in [0, 1], or ``"auto"`` (the
            default) for the situation-adaptive α of :class:`agents.brain.alpha.AdaptiveAlpha`.
        auto_rule, auto_lo, auto_hi, auto_gamma, auto_decoy, auto_decoy_radius_m, auto_norm,
        auto_tabu, auto_local_w: the adaptive α's settings (``AdaptiveAlpha``'s ``rule, lo, hi,
            gamma, decoy, decoy_radius_m, norm, tabu, local_w``); ignored with a fixed α.
        n_max: down-sampling budget N_max (Alg. 2).
        refit_every: hyperparameters are re-fitted every this many decisions (Cholesky appends or
            refactorisations with fixed hyperparameters in between).
        mle_max_points: a refit maximises the likelihood on at most this many of the n_max points
            (evenly strided), then factorises all of them; warm refits stop after
            ``WARM_MAX_ITER`` L-BFGS-B iterations. None: the exact MLE on all points.
        n_rays, n_radii: the candidate fan (rays × radii per ray).
        grid_size: the coarse grid of the x̄* search (grid_size² cells).
        min_points_for_mle: below this, prior hyperparameters are used.
        prior_length_scale_m: prior ℓ; default a quarter of the arena's shorter side.
        near_radius_factor: points within this × V·T of the robot are kept when thinning.
        pseudo_max: at most this many peers' pseudo-inputs, thinned like the data (nearby
            first, then spread); ``None`` or ``"all"`` keeps them all, as the paper does;
            ``"auto"`` (the default) keeps them all below ``PSEUDO_AUTO[0]`` robots and at most
            ``PSEUDO_AUTO[1]`` from there on. With N robots there are ~10·(N-1) of them, so
            above ~40 robots they outnumber the n_max observations and dominate a decision's
            cost; the cap trades exactness of g for speed (``docs/performance.md``).
        noise_var_min: lower bound of the fitted noise variance σ_n² (normalised y). The
            noise-free fields drive σ_n² to it; 1e-6 (the default) keeps K_y factorisable,
            1e-4 is MATLAB fitrgp's floor (σ_n >= 1e-2·std(y)), measured in docs/results.md.

    Raises:
        ValueError: a parameter is out of range.
    """

    name = "bayes-swarm"
    WARM_MAX_ITER = 15
    """L-BFGS-B iterations of a warm refit when ``mle_max_points`` is set."""

    def __init__(
        self,
        arena: Arena,
        motion: MotionSpec,
        *,
        seed: int = 0,
        robot: int = 0,
        n_robots: int = 1,
        alpha: float | str = "auto",
        n_max: int = 400,
        refit_every: int = 4,
        n_rays: int = 64,
        n_radii: int = 8,
        grid_size: int = 50,
        min_points_for_mle: int = 30,
        prior_length_scale_m: float | None = None,
        near_radius_factor: float = 2.0,
        pseudo_max: int | str | None = "auto",
        mle_max_points: int | None = 150,
        auto_rule: str = "role",
        auto_lo: float = 0.0,
        auto_hi: float = 1.0,
        auto_gamma: float = 2.0,
        auto_decoy: bool = True,
        auto_decoy_radius_m: float | None = None,
        auto_norm: bool = False,
        auto_tabu: bool = True,
        auto_local_w: float = 0.5,
        noise_var_min: float = 1e-6,
    ) -> None:
        auto = alpha == "auto"
        if not auto and not (
            isinstance(alpha, int | float) and not isinstance(alpha, bool) and 0.0 <= alpha <= 1.0
        ):
            raise ValueError(f"'alpha' must be a number in [0, 1] or 'auto' (got {alpha!r})")
        if n_max < 16:
            raise ValueError(f"'n_max' must be >= 16 (got {n_max!r})")
        if n_rays < 4 or n_radii < 1 or grid_size < 2:
            raise ValueError(
                f"need n_rays >= 4, n_radii >= 1, grid_size >= 2 "
                f"(got {n_rays!r}, {n_radii!r}, {grid_size!r})"
            )
        ok_cap = (
            isinstance(pseudo_max, int) and not isinstance(pseudo_max, bool) and pseudo_max >= 1
        )
        if not (pseudo_max in (None, "auto", "all") or ok_cap):
            raise ValueError(
                f"'pseudo_max' must be an int >= 1, 'auto', 'all' or None (got {pseudo_max!r})"
            )
        if mle_max_points is not None and not (
            isinstance(mle_max_points, int) and mle_max_points >= 30
        ):
            raise ValueError(
                f"'mle_max_points' must be an int >= 30 or None (got {mle_max_points!r})"
            )
        if not (isinstance(noise_var_min, int | float) and 0.0 < noise_var_min <= 1.0):
            raise ValueError(f"'noise_var_min' must be a number in (0, 1] (got {noise_var_min!r})")
        if not (motion.speed_mps > 0 and motion.sample_rate_hz > 0):
            raise ValueError(f"speed and sample rate must be > 0 (got {motion!r})")
        self.arena = arena
        self.motion = motion
        self.alpha: float | str = "auto" if auto else float(alpha)
        self.auto_alpha: AdaptiveAlpha | None = (
            AdaptiveAlpha(
                rule=auto_rule,
                lo=auto_lo,
                hi=auto_hi,
                gamma=auto_gamma,
                decoy=auto_decoy,
                decoy_radius_m=auto_decoy_radius_m,
                norm=auto_norm,
                tabu=auto_tabu,
                local_w=auto_local_w,
                epsilon_m=motion.epsilon_m,
            )
            if auto
            else None
        )
        self.n_max = int(n_max)
        self.refit_every = int(refit_every)
        self.seed = int(seed)
        self.n_rays = int(n_rays)
        self.n_radii = int(n_radii)
        self.grid_size = int(grid_size)
        self.near_radius_factor = float(near_radius_factor)
        if pseudo_max == "auto":
            pseudo_max = None if n_robots < PSEUDO_AUTO[0] else PSEUDO_AUTO[1]
        elif pseudo_max == "all":
            pseudo_max = None
        self.pseudo_max = pseudo_max
        self.gp = arena_gp(
            arena,
            motion,
            min_points_for_mle=min_points_for_mle,
            refit_every=refit_every,
            prior_length_scale_m=prior_length_scale_m,
            mle_max_points=mle_max_points,
            warm_max_iter=None if mle_max_points is None else self.WARM_MAX_ITER,
            noise_var_min=float(noise_var_min),
        )
        self._thinner = IncrementalThinner(self.n_max)
        self.x_star_: np.ndarray | None = None

    def knowledge_model(self) -> GaussianProcess | None:
        """The robot's knowledge model: this policy's GP once it has been fitted."""
        return self.gp if self.gp.fitted else None

    @property
    def sample_spacing_m(self) -> float:
        return self.motion.speed_mps / self.motion.sample_rate_hz

    def decide(self, state: DecisionState) -> Decision:
        """Alg. 2: the next waypoint for ``state``; see the module and ``docs/policies.md``."""
        reach = self.motion.speed_mps * state.horizon_s
        position = self.arena.clip(np.asarray(state.position, dtype=np.float64))
        X = np.asarray(state.X, dtype=np.float64).reshape(-1, 2)
        y = np.asarray(state.y, dtype=np.float64).ravel()
        if state.decision_index == 0 or X.shape[0] == 0:
            # Alg. 1 (also the fallback when nothing has been observed yet)
            wp = first_waypoint(
                state.robot,
                state.n_robots,
                position,
                self.motion.spread_deg,
                self.motion.speed_mps,
                state.horizon_s,
                self.arena,
            )
            return Decision(waypoint=wp, expected_source=None, info={"first": 1.0})
        t0 = time.perf_counter()  # diagnostics only: never feeds a decision
        n_raw = X.shape[0]
        X_raw = X
        # incremental: the cost follows n_max and the new rows, not the whole log
        keep = self._thinner.update(X, position, self.near_radius_factor * reach)
        if keep.size < n_raw:
            X, y = X[keep], y[keep]
        action = self.gp.update(X, y, ids=keep)
        t1 = time.perf_counter()
        x_star, mu_star = expected_source(
            self.gp, self.arena, grid_size=self.grid_size, x0=self.x_star_
        )
        self.x_star_ = x_star
        P = pseudo_inputs(state.peer_segments, self.sample_spacing_m)
        if self.pseudo_max is not None and P.shape[0] > self.pseudo_max:
            P = P[downsample(P, self.pseudo_max, position, self.near_radius_factor * reach)]
        vm = self.gp.with_pseudo_inputs(P)
        if self.auto_alpha is not None:
            choice = self.auto_alpha.choose(
                self.gp, self.arena, x_star, position, X_raw, state.peer_segments
            )
            alpha, target = choice.alpha, choice.target
        else:
            choice, alpha, target = None, self.alpha, x_star
        phase = keyed_uniform(self.seed, "policy", self.name, state.robot, state.decision_index)
        res = maximize_acquisition(
            vm,
            target,
            position,
            reach,
            self.arena,
            alpha=alpha,
            min_step_m=self.sample_spacing_m,
            n_rays=self.n_rays,
            n_radii=self.n_radii,
            phase=phase,
            near_source_m=0.1 * self.motion.epsilon_m,
        )
        t2 = time.perf_counter()
        hp = self.gp.hyperparameters_
        info = {
            "fit_ms": 1e3 * (t1 - t0),
            "acq_ms": 1e3 * (t2 - t1),
            "n": float(X.shape[0]),
            "n_raw": float(n_raw),
            "n_pseudo": float(P.shape[0]),
            "g": res.g,
            "h": res.h,
            "objective": res.value,
            "refit": float(action == "fit"),
            "exploratory": float(res.exploratory),
            "mu_star": float(mu_star),
            "length_scale": hp["length_scale"],
            "noise_var": hp["noise_var"],
            "step_m": float(math.hypot(*(res.waypoint - position))),
            "alpha": res.alpha,
            "dh": res.dh,
            "dg": res.dg,
        }
        if choice is not None:
            if choice.coverage is not None:
                info["C"] = choice.coverage
            info.update(
                role=choice.role,
                decoy=choice.decoy,
                d_sample_m=choice.d_sample_m,
                refuted=choice.refuted,
                local=choice.local,
            )
        return Decision(waypoint=res.waypoint, expected_source=x_star, info=info)
