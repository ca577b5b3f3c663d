"""The adaptive exploitation weight (agents/brain/alpha.py), on constructed GP states.

References are independent of the code under test: the coverage C against the GP posterior
variance written out with a dense inverse (Rasmussen & Williams Eq. 2.26), the spread
normalisation against a brute-force argmax of the normalised objective.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.brain import BayesSwarmPolicy, DecisionState, MotionSpec
from agents.brain.alpha import (
    AdaptiveAlpha,
    ascend,
    best_unrefuted,
    coverage,
    normalised_alpha,
)
from agents.brain.bayes_swarm import arena_gp
from agents.brain.gp import GaussianProcess
from transport.geometry import Arena

ARENA = Arena(((0.0, 2.4), (0.0, 2.4)))
MOTION = MotionSpec(speed_mps=0.1, spread_deg=90.0)


def _fixed_gp(X: np.ndarray, ell: float = 0.6) -> GaussianProcess:
    """A GP with fixed (prior) hyperparameters: no likelihood fit below 10**6 points."""
    gp = GaussianProcess(length_scale=ell, signal_var=1.0, noise_var=1e-4, min_points_for_mle=10**6)
    return gp.fit(X, np.sin(X[:, 0]) + np.cos(X[:, 1]))


def _path(n: int) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n)
    return np.column_stack([0.1 + 2.2 * t, 0.3 + 1.8 * t**2])


def test_coverage_matches_the_posterior_variance_written_out() -> None:
    X = _path(12)
    gp = _fixed_gp(X)
    # independent reference: σ²(x) = k(x,x) - k(x,X) (K + σ_n² I + jσ_f² I)⁻¹ k(X,x), σ_f² = 1
    g = 16
    c = (np.arange(g) + 0.5) * 2.4 / g
    P = np.stack(np.meshgrid(c, c, indexing="ij"), axis=-1).reshape(-1, 2)

    def k(A, B):
        return np.exp(-((A[:, None, :] - B[None, :, :]) ** 2).sum(-1) / (2 * 0.6**2))

    K = k(X, X) + (1e-4 + 1e-8) * np.eye(len(X))
    ks = k(X, P)
    var = 1.0 - np.einsum("ij,ij->j", ks, np.linalg.inv(K) @ ks)
    assert coverage(gp, ARENA, grid_size=g) == pytest.approx(
        1.0 - np.clip(var, 0, 1).mean(), abs=1e-9
    )


def test_coverage_is_in_unit_interval_and_grows_with_data() -> None:
    values = [coverage(_fixed_gp(_path(n)), ARENA) for n in (1, 2, 4, 8, 16, 32, 64)]
    assert all(0.0 <= v <= 1.0 for v in values)
    assert values == sorted(values)  # variance reduction is monotone in the data
    assert values[0] < 0.2 and values[-1] > values[0] + 0.2
    dense = np.stack(np.meshgrid(np.linspace(0, 2.4, 25), np.linspace(0, 2.4, 25)), -1)
    assert coverage(_fixed_gp(dense.reshape(-1, 2)), ARENA) > 0.99


@pytest.mark.parametrize("w", [0.1, 0.5, 0.9])
def test_normalised_alpha_has_the_argmax_of_the_normalised_objective(w: float) -> None:
    rng = np.random.default_rng(7)
    for _ in range(200):
        h = rng.uniform(0.0, 1.0, 50) * rng.uniform(1e-4, 1.0)
        g = rng.uniform(0.0, 1.0, 50) * rng.uniform(1e-4, 1.0)
        dh, dg = np.ptp(h), np.ptp(g)
        want = int(np.argmax(w * h / dh + (1 - w) * g / dg))
        a = normalised_alpha(w, dh, dg)
        assert int(np.argmax(a * h + (1 - a) * g)) == want
    assert normalised_alpha(0.3, 0.0, 0.0) == 0.3
    assert normalised_alpha(0.3, 0.0, 1e-3) == 0.0  # h flat over the fan: g alone decides
    assert normalised_alpha(0.3, 1e-3, 0.0) == 1.0  # g flat: h alone


def _choose(rule: AdaptiveAlpha, X, position, peers, x_star=(1.9, 2.3)):
    gp = _fixed_gp(np.asarray(X, float))
    return rule.choose(
        gp, ARENA, np.asarray(x_star, float), np.asarray(position, float), np.asarray(X, float),
        np.asarray(peers, float).reshape(-1, 2, 2),
    )  # fmt: skip


def test_decoy_clause_drops_alpha_once_a_sample_is_within_epsilon_of_x_star() -> None:
    # without tabu and local lean: a refuted x̄* leaves pure knowledge gain for everyone
    rule = AdaptiveAlpha(rule="role", lo=0.02, hi=1.0, epsilon_m=0.05, tabu=False, local_w=0.0)
    assert rule.decoy_radius_m == 0.025  # ε/2 by default
    X = _path(20)
    far = _choose(rule, X, position=(1.0, 1.0), peers=[])
    assert (far.alpha, far.decoy, far.role) == (1.0, 0.0, 1.0)
    # a sample 2 cm from x̄*: the mission went on, so x̄* is not the source
    near = _choose(rule, np.vstack([X, [[1.9, 2.28]]]), position=(1.0, 1.0), peers=[])
    assert (near.alpha, near.decoy) == (0.0, 1.0)
    assert near.d_sample_m == pytest.approx(0.02)
    # 3 cm is not within ε/2: the source may still be within ε/2 of x̄*
    assert _choose(rule, np.vstack([X, [[1.9, 2.27]]]), (1.0, 1.0), []).decoy == 0.0
    wide = AdaptiveAlpha(rule="role", decoy_radius_m=0.05, tabu=False, local_w=0.0)
    assert _choose(wide, np.vstack([X, [[1.9, 2.26]]]), (1.0, 1.0), []).decoy == 1.0
    # without the clause the rule is left alone
    off = AdaptiveAlpha(rule="role", lo=0.02, hi=1.0, decoy=False, local_w=0.0)
    assert _choose(off, np.vstack([X, [[1.9, 2.3]]]), (1.0, 1.0), []).alpha == 1.0


def test_the_robot_nearest_to_x_star_verifies_and_the_others_explore() -> None:
    rule = AdaptiveAlpha(rule="role", lo=0.05, hi=0.9, local_w=0.0)
    X = _path(20)
    peers = [[[0.0, 0.0], [1.5, 2.0]], [[0.0, 0.0], [0.2, 0.2]]]  # one peer's plan ends nearer
    assert _choose(rule, X, position=(1.0, 1.0), peers=peers).alpha == 0.05
    assert _choose(rule, X, position=(1.8, 2.2), peers=peers).alpha == 0.9
    assert _choose(rule, X, position=(1.0, 1.0), peers=[]).alpha == 0.9  # alone: verifies


A, B = np.array([0.6, 0.6]), np.array([1.65, 1.95])


def _two_bumps() -> tuple[GaussianProcess, np.ndarray]:
    """A GP of two bumps, A (1.0, on a sample) and B (0.6, 15+ cm from every sample)."""
    g = np.linspace(0.0, 2.4, 9)  # 0.3 m spacing: A = (0.6, 0.6) is a node, B is not
    X = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    y = np.exp(-((X - A) ** 2).sum(1) / 0.18) + 0.6 * np.exp(-((X - B) ** 2).sum(1) / 0.18)
    gp = GaussianProcess(length_scale=0.3, signal_var=1.0, noise_var=1e-6, min_points_for_mle=10**6)
    return gp.fit(X, y), X


def test_tabu_hands_the_verifier_the_best_unrefuted_local_maximum() -> None:
    gp, X = _two_bumps()
    x_star = ascend(gp, ARENA, A + 0.05)
    assert np.hypot(*(x_star - A)) < 0.025  # Eq. (11)'s x̄* sits on the sample at A: refuted
    nxt, refuted = best_unrefuted(gp, ARENA, X, 0.025)
    assert nxt is not None and np.hypot(*(nxt - B)) < 0.1 and refuted == 1
    rule = AdaptiveAlpha(rule="role", local_w=0.0)
    near_b = rule.choose(gp, ARENA, x_star, np.array([1.5, 1.8]), X, np.array([[A, A]]))
    assert near_b.decoy == 1.0 and near_b.refuted == 1.0 and near_b.role == 1.0
    assert near_b.alpha == 1.0 and np.allclose(near_b.target, nxt)
    # a peer's plan ends nearer B: this robot explores
    far = rule.choose(gp, ARENA, x_star, np.array([0.2, 2.2]), X, np.array([[A, B]]))
    assert (far.role, far.alpha) == (0.0, 0.0)
    # visit each hypothesis in turn: once every local maximum is refuted, there is none left
    X_all, h = X, nxt
    for _ in range(10):
        X_all = np.vstack([X_all, h[None, :]])
        h, _ = best_unrefuted(gp, ARENA, X_all, 0.025)
        if h is None:
            break
    assert h is None


def test_an_explorer_leans_towards_the_unrefuted_peak_of_its_own_basin() -> None:
    gp, X = _two_bumps()
    rule = AdaptiveAlpha(rule="role", local_w=0.5)
    peers = np.array([[A, A]])  # the verifier of A
    unsampled_a = X[np.hypot(*(X - A).T) > 0.1]  # as if A had not been visited
    c = rule.choose(gp, ARENA, A, np.array([2.1, 2.1]), unsampled_a, peers)
    assert c.role == 0.0 and c.local == 1.0
    assert np.hypot(*(c.target - B)) < 0.1  # its basin's peak, not x̄*
    assert callable(c.alpha) and c.alpha(0.5, 1e-3) == pytest.approx(
        normalised_alpha(0.5, 0.5, 1e-3)
    )
    # in A's basin the peak is A, which has been sampled: no lean, pure knowledge gain
    c = rule.choose(gp, ARENA, B, np.array([0.8, 0.5]), X, np.array([[B, B]]))
    assert (c.role, c.local, c.alpha) == (0.0, 0.0, 0.0)
    # the verifier never leans
    assert rule.choose(gp, ARENA, B, B + 0.2, X, np.array([[A, A]])).local == 0.0


def test_coverage_rule_follows_the_schedule() -> None:
    rule = AdaptiveAlpha(rule="coverage", lo=0.02, hi=0.9, gamma=2.0, decoy=False)
    X = _path(16)
    c = _choose(rule, X, (1.0, 1.0), [])
    assert c.alpha == pytest.approx(0.02 + 0.88 * c.coverage**2)
    assert 0.0 < c.coverage < 1.0


def test_norm_gives_a_function_of_the_spreads() -> None:
    rule = AdaptiveAlpha(rule="const", hi=0.5, norm=True)
    c = _choose(rule, _path(16), (1.0, 1.0), [])
    assert callable(c.alpha) and c.alpha(1e-3, 1e-3) == 0.5
    assert c.alpha(0.5, 1e-3) == pytest.approx(1e-3 / (1e-3 + 0.5))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"rule": "ucb"}, "'auto_rule' must be one of role, coverage, const"),
        ({"lo": -0.1}, r"'auto_lo' must be a number in \[0, 1\]"),
        ({"hi": 2}, r"'auto_hi' must be a number in \[0, 1\]"),
        ({"lo": 0.5, "hi": 0.2}, "'auto_lo' must be <= 'auto_hi'"),
        ({"gamma": 0}, "'auto_gamma' must be a finite number > 0"),
        ({"decoy_radius_m": -1.0}, "'auto_decoy_radius_m' must be a number >= 0"),
        ({"local_w": 1.5}, r"'auto_local_w' must be a number in \[0, 1\]"),
    ],
)
def test_bad_settings_name_the_parameter(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        AdaptiveAlpha(**kwargs)


@pytest.mark.parametrize("bad", [-0.1, 1.5, "fast", True, None])
def test_policy_alpha_is_a_fraction_or_auto(bad) -> None:
    with pytest.raises(ValueError, match=r"'alpha' must be a number in \[0, 1\] or 'auto'"):
        BayesSwarmPolicy(ARENA, MOTION, alpha=bad)
    assert BayesSwarmPolicy(ARENA, MOTION).alpha == "auto"  # the default
    assert BayesSwarmPolicy(ARENA, MOTION, alpha=1).alpha == 1.0


def _state(X, y, position, k=3, peers=()):
    X = np.asarray(X, float)
    return DecisionState(
        robot=0, n_robots=2, position=np.asarray(position, float), X=X, y=np.asarray(y, float),
        own_mask=np.ones(len(X), bool), peer_segments=np.asarray(peers, float).reshape(-1, 2, 2),
        horizon_s=10.0, decision_index=k,
    )  # fmt: skip


def test_decision_info_logs_alpha_coverage_and_spreads() -> None:
    X = _path(40)
    y = np.exp(-((X - [1.9, 2.3]) ** 2).sum(1) / 3.0)
    for alpha, rule in (("auto", "coverage"), ("auto", "role"), (0.3, None)):
        params = {} if rule is None else {"auto_rule": rule}
        d = BayesSwarmPolicy(ARENA, MOTION, alpha=alpha, **params).decide(_state(X, y, X[-1]))
        keys = ("alpha", "dh", "dg") + (("role", "decoy") if alpha == "auto" else ())
        keys += ("C",) if rule == "coverage" else ()
        for key in keys:
            assert isinstance(d.info[key], float) and math.isfinite(d.info[key]), key
        assert 0.0 <= d.info["alpha"] <= 1.0 and d.info["dh"] > 0.0 and d.info["dg"] > 0.0
        # the coverage is computed by the rule that reads it only
        assert ("C" in d.info) == (rule == "coverage")
    assert d.info["alpha"] == 0.3


def test_a_fixed_alpha_decides_as_before_the_auto_machinery() -> None:
    # The spreads are diagnostics: at a fixed α the waypoint is the plain Eq. (8) argmax, so the
    # acquisition called with a constant function of the spreads gives the same waypoint.
    X = _path(40)
    y = np.exp(-((X - [1.9, 2.3]) ** 2).sum(1) / 3.0)
    a = BayesSwarmPolicy(ARENA, MOTION, alpha=0.4).decide(_state(X, y, X[-1]))
    b = BayesSwarmPolicy(ARENA, MOTION, alpha="auto", auto_rule="const", auto_hi=0.4,
                         auto_decoy=False).decide(_state(X, y, X[-1]))  # fmt: skip
    np.testing.assert_array_equal(a.waypoint, b.waypoint)


def test_auto_decisions_stay_feasible_and_deterministic() -> None:
    gp_arena = Arena(((-24.0, 24.0), (-24.0, 24.0)))
    motion = MotionSpec(speed_mps=0.1, spread_deg=360.0)
    rng = np.random.default_rng(3)
    X = rng.uniform(-5, 5, (120, 2))
    y = np.exp(-((X - [21.0, 19.0]) ** 2).sum(1) / 130.0)
    peers = rng.uniform(-5, 5, (4, 2, 2))
    s = _state(X, y, X[-1], peers=peers)
    d1 = BayesSwarmPolicy(gp_arena, motion, seed=5).decide(s)
    d2 = BayesSwarmPolicy(gp_arena, motion, seed=5).decide(s)
    np.testing.assert_array_equal(d1.waypoint, d2.waypoint)
    assert np.hypot(*(d1.waypoint - X[-1])) <= 1.0 + 1e-9
    assert gp_arena.contains(d1.waypoint).all()
    assert arena_gp(gp_arena, motion).length_scale == 12.0
