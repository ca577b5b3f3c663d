"""Timing of one steady-state Bayes-Swarm decision (``swarm bench decision``).

The field is a case-4-like Gaussian mixture written inline (``agents`` never imports
``scenarios``). The robot and its peers walk random 1 m legs at 1 Hz; each timed decision sees
the data of the last leg of every robot appended, down-sampled to ``n`` and 4 peers' fresh 1 m
plans, exactly as the policy sees it mid-mission (it refits on its own schedule, so the figures
mix refit and non-refit decisions in the policy's proportion).

The baseline is a plain scikit-learn pipeline of the same decision: ``GaussianProcessRegressor``
(Constant × RBF + White, ``normalize_y``, no restarts) fitted every decision, the mean on the same
50×50 grid plus training points, and the std on the same number of candidate points with the
pseudo-inputs given fake y values (the usual trick without a variance-only update).
"""

from __future__ import annotations

import math
import time
import warnings

import numpy as np
from threadpoolctl import threadpool_limits

from agents.brain.bayes_swarm import BayesSwarmPolicy
from agents.brain.policy import DecisionState, MotionSpec
from transport.geometry import Arena
from transport.rng import keyed_rng

__all__ = ["bench_decision", "case4_like_field"]

_PEAKS = (
    ((21.0, 19.0), 1.0, 8.0623),
    ((21.0, -19.0), 0.4, 4.4721),
    ((0.0, -15.0), 0.4, 4.4721),
    ((0.0, 15.0), 0.4, 4.4721),
    ((-19.0, 10.0), 0.4, 4.4721),
    ((21.0, 19.0), 0.4, 4.4721),
    ((-15.0, -15.0), 0.4, 4.4721),
)


def case4_like_field(X: np.ndarray) -> np.ndarray:
    """f(x) = Σ aᵢ exp(-|x - cᵢ|² / (2σᵢ²)) with case 4's peaks."""
    X = np.atleast_2d(X)
    out = np.zeros(X.shape[0])
    for c, a, s in _PEAKS:
        out += a * np.exp(-((X - np.asarray(c)) ** 2).sum(axis=1) / (2.0 * s * s))
    return out


def _walk(rng: np.random.Generator, start: np.ndarray, n_legs: int, arena: Arena):
    """Random 1 m legs sampled at 0.1 m (1 Hz at 0.1 m/s); returns (samples, last leg)."""
    pts, p = [], start.copy()
    leg = (p, p)
    for _ in range(n_legs):
        a = rng.uniform(0.0, 2.0 * math.pi)
        q = arena.clip(p + np.array([math.cos(a), math.sin(a)]))
        u = np.arange(1, 11) / 10.0
        pts.append(p + u[:, None] * (q - p))
        leg, p = (p, q), q
    return np.vstack(pts), leg


def _percentiles(ms: list[float]) -> tuple[float, float]:
    return float(np.percentile(ms, 50)), float(np.percentile(ms, 95))


def bench_decision(
    n: int = 400,
    peers: int = 4,
    repeats: int = 30,
    seed: int = 0,
    baseline_repeats: int = 10,
    refit_every: int | None = None,
    pseudo_max: int | str | None = "auto",
    alpha: float | str = 0.1,
) -> dict:
    """Time full steady-state decisions with one BLAS thread.

    Args:
        n: observations per decision (the policy's ``n_max``).
        peers: peers whose planned 1 m segments condition the variance.
        repeats: timed decisions.
        seed: seed of the random walks.
        baseline_repeats: timed scikit-learn decisions (each ~0.1-0.5 s); 0 skips the baseline.
        refit_every: override the policy's refit interval (1 = fit every decision).
        pseudo_max: the policy's cap on peers' pseudo-inputs (None: all; "auto": the policy's
            default for a swarm of ``peers + 1``).
        alpha: the policy's α: 0.1 (the fixed α the bench's series was started with) or
            ``"auto"`` (the policy's default, which adds the adaptive α's work: the decoy check,
            and an explorer's ascent of μ to the peak of its basin).

    Returns:
        ``n, peers, repeats, alpha, p50_ms, p95_ms`` (wall, all decisions); ``refit_ms_p50``,
        ``refit_ms_p95`` (decisions that refit the hyperparameters), ``plain_ms_p50``,
        ``plain_ms_p95`` (the others), ``refit_over_plain`` (ratio of their medians); the same
        in process CPU time (``cpu_*``: robust to a shared machine, where wall time includes
        waiting for a core); ``refit_every, fit_ms_p50`` (thinning + GP update),
        ``acq_ms_p50`` (x̄*, pseudo-inputs, acquisition), ``pseudo_inputs_p50``,
        ``baseline_p50_ms, baseline_p95_ms, speedup`` (baseline p50 / p50).
    """
    arena = Arena(((-24.0, 24.0), (-24.0, 24.0)))
    motion = MotionSpec(speed_mps=0.1, sample_rate_hz=1.0, spread_deg=360.0)
    n_walkers = peers + 1
    # start with enough history that every decision down-samples to n
    legs0 = max(1, math.ceil(1.2 * n / (10 * n_walkers)))
    walks = []
    for w in range(n_walkers):
        rng = keyed_rng(seed, "bench", "walk", w)
        start = rng.uniform(-20.0, 20.0, size=2)
        walks.append((rng, *_walk(rng, start, legs0, arena)))
    X = np.vstack([w[1] for w in walks])
    owner = np.concatenate([np.full(len(w[1]), i) for i, w in enumerate(walks)])
    kw: dict = {} if refit_every is None else {"refit_every": refit_every}
    policy = BayesSwarmPolicy(
        arena,
        motion,
        alpha=alpha,
        n_max=n,
        seed=seed,
        n_robots=n_walkers,
        pseudo_max=pseudo_max,
        **kw,
    )

    def step(k: int) -> tuple[DecisionState, list[tuple[np.ndarray, np.ndarray]]]:
        nonlocal X, owner
        segs = []
        new_pts, new_own = [], []
        for i, (rng, _, leg) in enumerate(walks):
            pts, nleg = _walk(rng, leg[1], 1, arena)
            walks[i] = (rng, pts, nleg)
            new_pts.append(pts)
            new_own.append(np.full(len(pts), i))
            if i > 0:
                segs.append(np.stack(nleg))
        X = np.vstack([X, *new_pts])
        owner = np.concatenate([owner, *new_own])
        state = DecisionState(
            robot=0,
            n_robots=n_walkers,
            position=walks[0][2][1],
            X=X,
            y=case4_like_field(X),
            own_mask=owner == 0,
            peer_segments=np.array(segs).reshape(-1, 2, 2),
            horizon_s=10.0,
            decision_index=k + 1,
        )
        return state, segs

    ms, cpu, refit, fit_ms, acq_ms, n_pseudo = [], [], [], [], [], []
    with threadpool_limits(1):
        for k in range(2 * policy.refit_every + repeats):
            state, _ = step(k)
            c0, t0 = time.process_time(), time.perf_counter()
            d = policy.decide(state)
            dt = 1e3 * (time.perf_counter() - t0)
            dc = 1e3 * (time.process_time() - c0)
            if k >= 2 * policy.refit_every:  # warm-up: the policy is mid-mission
                ms.append(dt)
                cpu.append(dc)
                refit.append(bool(d.info["refit"]))
                fit_ms.append(d.info["fit_ms"])
                acq_ms.append(d.info["acq_ms"])
                n_pseudo.append(d.info["n_pseudo"])
        base = _baseline(policy, step, repeats + 2 * policy.refit_every, baseline_repeats)
    rf = np.array(refit, dtype=bool)
    p50, p95 = _percentiles(ms)
    out = {
        "n": n,
        "peers": peers,
        "repeats": repeats,
        "refit_every": policy.refit_every,
        "alpha": policy.alpha,
        "p50_ms": p50,
        "p95_ms": p95,
        "fit_ms_p50": float(np.median(fit_ms)),
        "acq_ms_p50": float(np.median(acq_ms)),
        "pseudo_inputs_p50": float(np.median(n_pseudo)),
    }
    out["cpu_p50_ms"], out["cpu_p95_ms"] = _percentiles(cpu)
    for prefix, arr in (("", np.array(ms)), ("cpu_", np.array(cpu))):
        for name, sel in (("refit", rf), ("plain", ~rf)):
            if sel.any():
                a, b = _percentiles(list(arr[sel]))
                out[f"{prefix}{name}_ms_p50"], out[f"{prefix}{name}_ms_p95"] = a, b
        if rf.any() and (~rf).any():
            out[f"{prefix}refit_over_plain"] = (
                out[f"{prefix}refit_ms_p50"] / out[f"{prefix}plain_ms_p50"]
            )
    if base:
        out["baseline_p50_ms"], out["baseline_p95_ms"] = _percentiles(base)
        out["speedup"] = out["baseline_p50_ms"] / p50
    return out


def _baseline(policy: BayesSwarmPolicy, step, k0: int, repeats: int) -> list[float]:
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, WhiteKernel
    from sklearn.gaussian_process.kernels import ConstantKernel as C

    from agents.brain.acquisition import pseudo_inputs
    from agents.brain.downsample import downsample

    arena = policy.arena
    g = policy.grid_size
    xs = arena.lower[0] + (np.arange(g) + 0.5) * arena.size[0] / g
    ys = arena.lower[1] + (np.arange(g) + 0.5) * arena.size[1] / g
    grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    n_cand = (policy.n_rays + 1) * policy.n_radii + 4 * 3 * 16
    out = []
    for k in range(repeats):
        state, _ = step(k0 + k)
        t0 = time.perf_counter()
        keep = downsample(state.X, policy.n_max, state.position, 2.0)
        X, y = state.X[keep], state.y[keep]
        kern = C(1.0, (1e-2, 1e2)) * RBF(5.0, (0.2, 100.0)) + WhiteKernel(1e-4, (1e-6, 1.0))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            gpr = GaussianProcessRegressor(kern, normalize_y=True).fit(X, y)
        mu = gpr.predict(np.vstack([grid, X]))
        x_star = np.vstack([grid, X])[int(np.argmax(mu))]
        P = pseudo_inputs(state.peer_segments, policy.sample_spacing_m)
        aug = GaussianProcessRegressor(gpr.kernel_, normalize_y=True, optimizer=None)
        aug.fit(np.vstack([X, P]), np.concatenate([y, gpr.predict(P)]))
        ang = np.linspace(0.0, 2.0 * math.pi, n_cand, endpoint=False)
        cand = state.position + np.stack([np.cos(ang), np.sin(ang)], axis=1)
        _, sd = aug.predict(cand, return_std=True)
        _ = float(np.argmax(0.1 / (1.0 + ((cand - x_star) ** 2).sum(1)) + 0.9 * sd))
        out.append(1e3 * (time.perf_counter() - t0))
    return out
