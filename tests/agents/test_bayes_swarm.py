"""BayesSwarmPolicy: Alg. 1, constraints, determinism, diagnostics, public surface."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import agents.brain as brain
from agents.brain import BayesSwarmPolicy, DecisionState, MotionSpec, Policy
from agents.brain.bench import bench_decision
from agents.brain.first_decision import first_heading_deg
from transport.geometry import Arena

CASE2 = Arena(((0.0, 2.4), (0.0, 2.4)))
CASE4 = Arena(((-24.0, 24.0), (-24.0, 24.0)))


def _field(X):
    X = np.atleast_2d(X)
    return np.exp(-((X - [1.9, 2.3]) ** 2).sum(1) / (2 * 1.224744871391589**2)) + 0.5 * np.exp(
        -((X - [1.5, 0.5]) ** 2).sum(1) / (2 * 0.25)
    )


def _state(rng, n=60, k=3, robot=1, position=None, horizon=10.0, n_peers=3):
    X = rng.uniform(0.0, 2.4, (n, 2))
    pos = X[-1] if position is None else np.asarray(position, float)
    segs = rng.uniform(0.0, 2.4, (n_peers, 2, 2))
    return DecisionState(
        robot=robot,
        n_robots=5,
        position=pos,
        X=X,
        y=_field(X),
        own_mask=np.arange(n) % 5 == robot,
        peer_segments=segs,
        horizon_s=horizon,
        decision_index=k,
        t=10.0 * k,
    )


def test_public_surface():
    for name in brain.__all__:
        assert hasattr(brain, name), name
    assert isinstance(BayesSwarmPolicy(CASE2, MotionSpec()), Policy)


@pytest.mark.parametrize(
    ("spread", "expected"),
    [(90.0, [15.0, 30.0, 45.0, 60.0, 75.0]), (360.0, [72.0, 144.0, 216.0, 288.0, 360.0])],
)
def test_first_decisions_match_alg1(spread, expected):
    arena = CASE2 if spread == 90.0 else CASE4
    motion = MotionSpec(speed_mps=0.1, spread_deg=spread)
    for r in range(5):
        assert first_heading_deg(r, 5, spread) == pytest.approx(expected[r])
        pol = BayesSwarmPolicy(arena, motion)
        st_ = DecisionState(
            robot=r,
            n_robots=5,
            position=np.zeros(2),
            X=np.zeros((0, 2)),
            y=np.zeros(0),
            own_mask=np.zeros(0, bool),
            peer_segments=np.zeros((0, 2, 2)),
            horizon_s=4.0,
            decision_index=0,
        )
        wp = pol.decide(st_).waypoint
        th = math.radians(expected[r])
        np.testing.assert_allclose(wp, [0.4 * math.cos(th), 0.4 * math.sin(th)], atol=1e-15)
        assert arena.contains(wp).all()


def test_first_decision_is_projected_into_the_arena():
    pol = BayesSwarmPolicy(CASE2, MotionSpec(spread_deg=360.0))
    st_ = DecisionState(
        robot=1,
        n_robots=4,
        position=np.zeros(2),
        X=np.zeros((0, 2)),
        y=np.zeros(0),
        own_mask=np.zeros(0, bool),
        peer_segments=np.zeros((0, 2, 2)),
        horizon_s=4.0,
        decision_index=0,
    )  # θ = 180°: straight out of the arena
    np.testing.assert_allclose(pol.decide(st_).waypoint, [0.0, 0.0], atol=1e-15)


def test_same_inputs_same_waypoint_bit_for_bit():
    outs = []
    for _ in range(2):
        pol = BayesSwarmPolicy(CASE2, MotionSpec(), seed=7)
        rng = np.random.default_rng(3)
        outs.append([pol.decide(_state(rng, n=40 + 10 * k, k=k)).waypoint for k in range(1, 6)])
    for a, b in zip(*outs, strict=True):
        assert a.tobytes() == b.tobytes()


def test_seed_changes_the_candidate_fan():
    wps = set()
    for seed in range(4):
        pol = BayesSwarmPolicy(CASE2, MotionSpec(), alpha=0.0, seed=seed)
        wps.add(pol.decide(_state(np.random.default_rng(0))).waypoint.tobytes())
    assert len(wps) > 1


def test_diagnostics():
    d = BayesSwarmPolicy(CASE2, MotionSpec()).decide(_state(np.random.default_rng(1)))
    for key in ("fit_ms", "acq_ms", "n", "g", "h", "refit"):
        assert key in d.info
    assert 0.0 <= d.info["g"] <= 1.0 and 0.0 < d.info["h"] <= 1.0
    assert d.info["refit"] == 1.0
    assert CASE2.contains(d.expected_source).all()


def test_downsamples_to_n_max():
    pol = BayesSwarmPolicy(CASE2, MotionSpec(), n_max=100)
    d = pol.decide(_state(np.random.default_rng(2), n=500))
    assert d.info["n"] <= 100 and d.info["n_raw"] == 500


def test_pseudo_input_cap_thins_peers_points_and_is_exact_when_not_reached():
    rng_state = np.random.default_rng(4)
    state = _state(rng_state, n=80, n_peers=30)  # 30 peers' segments: hundreds of pseudo-inputs
    exact = BayesSwarmPolicy(CASE2, MotionSpec(), seed=1).decide(state)
    m = int(exact.info["n_pseudo"])
    assert m > 100
    loose = BayesSwarmPolicy(CASE2, MotionSpec(), seed=1, pseudo_max=m).decide(state)
    assert loose.waypoint.tobytes() == exact.waypoint.tobytes()  # cap not reached: no change
    capped = BayesSwarmPolicy(CASE2, MotionSpec(), seed=1, pseudo_max=50).decide(state)
    assert capped.info["n_pseudo"] == 50
    assert CASE2.contains(capped.waypoint).all()


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"alpha": 1.5}, "alpha"),
        ({"n_max": 3}, "n_max"),
        ({"pseudo_max": 0}, "pseudo_max"),
        ({"pseudo_max": "some"}, "pseudo_max"),
        ({"pseudo_max": True}, "pseudo_max"),
        ({"mle_max_points": 10}, "mle_max_points"),
    ],
)
def test_bad_parameters(kw, match):
    with pytest.raises(ValueError, match=match):
        BayesSwarmPolicy(CASE2, MotionSpec(), **kw)


@settings(max_examples=30, deadline=None)
@given(
    st.integers(0, 2**31 - 1),
    st.floats(-0.3, 2.7),
    st.floats(-0.3, 2.7),
    st.floats(0.0, 1.0),
    st.sampled_from([4.0, 10.0, 0.5]),
    st.integers(1, 80),
)
def test_property_waypoint_in_disc_and_arena(seed, px, py, alpha, horizon, n):
    rng = np.random.default_rng(seed)
    pos = np.array([px, py])
    pol = BayesSwarmPolicy(CASE2, MotionSpec(), alpha=alpha, seed=seed)
    state = _state(rng, n=n, position=pos, horizon=horizon)
    wp = pol.decide(state).waypoint
    start = CASE2.clip(pos)
    assert np.linalg.norm(wp - start) <= 0.1 * horizon + 1e-9
    assert CASE2.contains(wp, tol=0.0).all()


def test_bench_smoke():
    out = bench_decision(n=100, peers=2, repeats=3, baseline_repeats=1)
    for key in ("n", "peers", "repeats", "p50_ms", "p95_ms", "baseline_p50_ms", "speedup"):
        assert key in out
    for key in ("refit_ms_p50", "plain_ms_p50", "refit_over_plain", "cpu_p50_ms"):
        assert key in out
    assert out["n"] == 100 and out["p50_ms"] > 0
    # the policy's default decision (adaptive α) is timed the same way, without the baseline
    auto = bench_decision(n=100, peers=2, repeats=3, baseline_repeats=0, alpha="auto")
    assert out["alpha"] == 0.1 and auto["alpha"] == "auto"
    assert auto["p50_ms"] > 0 and "baseline_p50_ms" not in auto


def test_pseudo_input_budget_by_default_from_the_auto_swarm_size():
    small, large = brain.bayes_swarm.PSEUDO_AUTO
    below = BayesSwarmPolicy(CASE4, MotionSpec(), n_robots=small - 1)
    at = BayesSwarmPolicy(CASE4, MotionSpec(), n_robots=small)
    assert below.pseudo_max is None and at.pseudo_max == large
    assert BayesSwarmPolicy(CASE4, MotionSpec(), n_robots=500, pseudo_max=None).pseudo_max is None
    assert BayesSwarmPolicy(CASE4, MotionSpec(), n_robots=500, pseudo_max="all").pseudo_max is None
    assert BayesSwarmPolicy(CASE4, MotionSpec(), n_robots=2, pseudo_max=7).pseudo_max == 7


def test_log_is_thinned_incrementally_and_refits_use_the_subset():
    rng = np.random.default_rng(8)
    pol = BayesSwarmPolicy(CASE2, MotionSpec(), n_max=100, mle_max_points=40, refit_every=1)
    X = rng.uniform(0.0, 2.4, (600, 2))
    for k, n in enumerate(range(150, 601, 150), start=1):
        st = _state(rng, n=n, k=k)
        st = DecisionState(**{**st.__dict__, "X": X[:n], "y": _field(X[:n])})
        d = pol.decide(st)
        assert d.info["n"] == 100 and d.info["n_raw"] == n
        assert pol.gp.n_mle_ == 40 and pol.gp.L_.shape == (100, 100)
    assert pol._thinner.n_seen_ == 600
