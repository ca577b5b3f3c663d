"""Baseline policies: constraints, determinism, statistics, coverage, convergence, registry."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

import agents.brain.baselines as baselines
from agents.brain import DecisionState, MotionSpec, Policy
from agents.brain.baselines import (
    ExhaustivePolicy,
    LevyWalkPolicy,
    PSOPolicy,
    RandomWalkPolicy,
    boustrophedon,
    partition,
    reflect_step,
    truncated_pareto_cdf,
)
from agents.policies import PolicyError, make_policy, policy_names
from transport.geometry import Arena

BASELINES = ["random-walk", "levy-walk", "exhaustive", "pso"]
RANDOM = ["random-walk", "levy-walk", "pso"]
MOTION = MotionSpec()  # V = 0.1 m/s, ε = 5 cm
CASE2 = Arena(((0.0, 2.4), (0.0, 2.4)))
HUGE = Arena(((-1e6, 1e6), (-1e6, 1e6)))  # no wall is ever reached in the statistics tests


def _state(position, k, *, robot=0, n_robots=1, X=None, y=None, own=None, horizon=10.0):
    X = np.empty((0, 2)) if X is None else np.asarray(X, float)
    y = np.empty(0) if y is None else np.asarray(y, float)
    own = np.ones(len(y), bool) if own is None else np.asarray(own, bool)
    return DecisionState(
        robot=robot,
        n_robots=n_robots,
        position=np.asarray(position, float),
        X=X,
        y=y,
        own_mask=own,
        peer_segments=np.empty((0, 2, 2)),
        horizon_s=horizon,
        decision_index=k,
    )


def _drive(policy, start, n, *, horizon=10.0, robot=0, n_robots=1, observe=True):
    """Decide ``n`` times, moving to each waypoint; observations: a bowl around the origin."""
    pos = np.asarray(start, float)
    X, y, out = [], [], []
    for k in range(n):
        if observe:
            X.append(pos.copy())
            y.append(-float(np.sum(pos**2)))
        s = _state(
            pos, k, robot=robot, n_robots=n_robots, X=X or None, y=y or None, horizon=horizon
        )
        pos = np.asarray(policy.decide(s).waypoint, float)
        out.append(pos)
    return np.array(out)


# --- the interface and the registry ------------------------------------------------------------


def test_public_surface():
    for name in baselines.__all__:
        assert hasattr(baselines, name), name
    assert set(BASELINES) <= set(policy_names())


@pytest.mark.parametrize("name", BASELINES)
def test_registry_builds_a_policy(name):
    p = make_policy(name, CASE2, MOTION, seed=3, robot=1, n_robots=2)
    assert isinstance(p, Policy)
    assert p.name == name


@pytest.mark.parametrize("name", BASELINES)
def test_baselines_take_no_alpha(name):
    # alpha is Bayes-Swarm's: a baseline given one says so, and names what it takes.
    with pytest.raises(PolicyError, match=rf"policy '{name}' takes no parameter 'alpha'"):
        make_policy(name, CASE2, MOTION, params={"alpha": 0.9})


@pytest.mark.parametrize("name", BASELINES)
def test_unknown_param_is_a_policy_error(name):
    with pytest.raises(PolicyError, match=rf"policy '{name}' takes no parameter 'no_such_param'"):
        make_policy(name, CASE2, MOTION, params={"no_such_param": 1})


@pytest.mark.parametrize(
    ("cls", "params", "match"),
    [
        (RandomWalkPolicy, {"turn_std_deg": -1.0}, "'turn_std_deg' must be"),
        (RandomWalkPolicy, {"min_frac": 0.0}, r"'min_frac' must be in \(0, 1\]"),
        (LevyWalkPolicy, {"mu": 1.0}, r"'mu' must be in \(1, 3\]"),
        (LevyWalkPolicy, {"min_flight_m": 2.0, "max_flight_m": 1.0}, "'max_flight_m' must be >"),
        (ExhaustivePolicy, {"lane_spacing_m": 0.0}, "'lane_spacing_m' must be > 0"),
        (ExhaustivePolicy, {"lane_spacing_m": 1e-7}, "use a larger spacing"),
        (ExhaustivePolicy, {"robot": 2, "n_robots": 2}, r"'robot' must be in \[0, n_robots=2\)"),
        (PSOPolicy, {"w_decay_decisions": 0}, "'w_decay_decisions' must be an int >= 1"),
        (PSOPolicy, {"c1": -1.0}, "'c1' must be"),
        (PSOPolicy, {"kick_frac": 0.0}, "'kick_frac' must be in"),
    ],
)
def test_bad_values_name_the_parameter(cls, params, match):
    with pytest.raises(ValueError, match=match):
        cls(CASE2, MOTION, **params)


# --- constraints: in the arena, within V·T, never standing still -------------------------------


def test_reflect_step_mirrors_off_walls():
    arena = Arena(((0.0, 2.0), (0.0, 2.0)))
    end, flip = reflect_step(arena, np.array([1.0, 1.0]), np.array([1.5, -0.25]))
    np.testing.assert_allclose(end, [1.5, 0.75])  # 2.5 -> 1.5 off the wall x = 2
    np.testing.assert_array_equal(flip, [-1.0, 1.0])
    end, flip = reflect_step(arena, np.array([0.5, 0.5]), np.array([-4.0, 0.2]))  # two bounces
    np.testing.assert_allclose(end, [0.5, 0.7])
    np.testing.assert_array_equal(flip, [1.0, 1.0])


@settings(max_examples=60, deadline=None)
@given(
    name=st.sampled_from(BASELINES),
    x0=st.floats(-50, 50),
    y0=st.floats(-50, 50),
    w=st.floats(0.3, 30),
    h=st.floats(0.3, 30),
    n_robots=st.integers(1, 6),
    data=st.data(),
)
def test_waypoints_stay_in_arena_and_in_reach(name, x0, y0, w, h, n_robots, data):
    arena = Arena(((x0, x0 + w), (y0, y0 + h)))
    robot = data.draw(st.integers(0, n_robots - 1))
    seed = data.draw(st.integers(0, 2**31))
    params = {"lane_spacing_m": max(w, h) / 50} if name == "exhaustive" else {}
    policy = make_policy(
        name, arena, MOTION, seed=seed, robot=robot, n_robots=n_robots, params=params
    )
    rng = np.random.default_rng(seed)
    pos = arena.lower + rng.random(2) * arena.size
    for k in range(12):
        horizon = data.draw(st.sampled_from([4.0, 10.0, 0.5, 60.0]))
        n = int(rng.integers(0, 20))
        X = arena.lower + rng.random((n, 2)) * arena.size
        state = _state(
            pos,
            k,
            robot=robot,
            n_robots=n_robots,
            X=X,
            y=rng.normal(size=n),
            own=rng.random(n) < 0.5,
            horizon=horizon,
        )
        wp = np.asarray(policy.decide(state).waypoint, float)
        reach = MOTION.speed_mps * horizon
        assert wp.shape == (2,)
        assert arena.contains(wp, tol=1e-9).all(), (k, wp)
        step = float(np.linalg.norm(wp - pos))
        assert step <= reach * (1 + 1e-9), (k, step, reach)
        assert step > 0.0, k
        # usually arrive; sometimes stop short (the runtime may re-plan early)
        pos = wp if rng.random() < 0.8 else pos + 0.5 * (wp - pos)


# --- determinism --------------------------------------------------------------------------------


@pytest.mark.parametrize("name", BASELINES)
def test_same_seed_same_trace(name):
    a = _drive(make_policy(name, CASE2, MOTION, seed=11, robot=1, n_robots=3), [0.3, 0.4], 40)
    b = _drive(make_policy(name, CASE2, MOTION, seed=11, robot=1, n_robots=3), [0.3, 0.4], 40)
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("name", RANDOM)
def test_different_seed_or_robot_different_trace(name):
    a = _drive(make_policy(name, CASE2, MOTION, seed=11, robot=1, n_robots=3), [0.3, 0.4], 10)
    b = _drive(make_policy(name, CASE2, MOTION, seed=12, robot=1, n_robots=3), [0.3, 0.4], 10)
    c = _drive(make_policy(name, CASE2, MOTION, seed=11, robot=2, n_robots=3), [0.3, 0.4], 10)
    assert not np.allclose(a, b)
    assert not np.allclose(a, c)


# --- random walk: the turn distribution ---------------------------------------------------------


def _turns(waypoints, start):
    legs = np.diff(np.vstack([start, waypoints]), axis=0)
    heading = np.arctan2(legs[:, 1], legs[:, 0])
    return np.angle(np.exp(1j * np.diff(heading))), np.linalg.norm(legs, axis=1)


@pytest.mark.parametrize("turn_std_deg", [10.0, 45.0])
def test_random_walk_turns_are_wrapped_normal(turn_std_deg):
    n = 3000
    p = RandomWalkPolicy(HUGE, MOTION, seed=5, turn_std_deg=turn_std_deg, min_frac=0.2)
    wps = _drive(p, [0.0, 0.0], n, observe=False)
    turns, lengths = _turns(wps, [0.0, 0.0])
    # The sample std of n normal draws has relative sd 1/sqrt(2n) ≈ 1.3 % at n = 3000; 5 % is
    # ~4 sd. Wrapping at ±180° changes a 45° normal by P(|z| > 4) ≈ 6e-5: negligible.
    assert np.degrees(turns.std()) == pytest.approx(turn_std_deg, rel=0.05)
    assert abs(np.degrees(turns.mean())) < 4 * turn_std_deg / math.sqrt(n)
    # KS against N(0, σ) at the 1 % level (fixed seed: deterministic; a wrong σ fails by far).
    assert stats.kstest(np.degrees(turns), stats.norm(0, turn_std_deg).cdf).pvalue > 0.01
    assert stats.kstest(np.degrees(turns), stats.norm(0, 1.2 * turn_std_deg).cdf).pvalue < 1e-3
    # step lengths uniform in [min_frac, 1]·V·T = [0.2, 1] m
    assert lengths.min() >= 0.2 - 1e-12 and lengths.max() <= 1.0 + 1e-12
    assert stats.kstest(lengths, stats.uniform(0.2, 0.8).cdf).pvalue > 0.01


def test_random_walk_reflects_and_keeps_heading_at_walls():
    arena = Arena(((0.0, 1.0), (0.0, 1.0)))
    p = RandomWalkPolicy(arena, MOTION, seed=2, turn_std_deg=0.0, min_frac=1.0)
    wps = _drive(p, [0.5, 0.5], 200)
    assert arena.contains(wps).all()
    # no turning: every leg is exactly V·T = 1 m of billiard travel; the walk visits all quarters
    assert ((wps[:, 0] < 0.5) & (wps[:, 1] < 0.5)).any() and ((wps > 0.5).all(axis=1)).any()


# --- Lévy walk: power-law flights, split into legs ----------------------------------------------


def test_levy_flights_follow_truncated_power_law():
    lo, hi, mu = 1.0, 100.0, 2.0
    p = LevyWalkPolicy(HUGE, MOTION, seed=9, mu=mu, min_flight_m=lo, max_flight_m=hi)
    wps = _drive(p, [0.0, 0.0], 8000, observe=False)
    legs = np.diff(np.vstack([[0.0, 0.0], wps]), axis=0)
    length = np.linalg.norm(legs, axis=1)
    assert length.max() <= 1.0 + 1e-12  # each leg respects V·T = 1 m
    d = legs / length[:, None]
    # consecutive legs with the same direction belong to one flight (headings are continuous:
    # two flights sharing a direction to 1e-6 rad has probability ~1e-3 over the whole run)
    new = np.concatenate([[True], np.linalg.norm(np.diff(d, axis=0), axis=1) > 1e-6])
    flight_id = np.cumsum(new) - 1
    flights = np.bincount(flight_id, weights=length)[:-1]  # the last one may be unfinished
    # inside a flight every leg but the last is a full V·T
    last_leg = np.concatenate([new[1:], [True]])
    np.testing.assert_allclose(length[~last_leg], 1.0, rtol=1e-9)
    assert len(flights) > 1000
    assert flights.min() >= lo - 1e-9 and flights.max() <= hi + 1e-9
    # KS at the 1 % level against the truncated Pareto CDF; its power: the same test rejects
    # mu = 2.3 (a wrong exponent) decisively with ~1500 flights.
    cdf = lambda x, m: truncated_pareto_cdf(x, m, lo, hi)  # noqa: E731
    assert stats.kstest(flights, lambda x: cdf(x, mu)).pvalue > 0.01
    assert stats.kstest(flights, lambda x: cdf(x, 2.3)).pvalue < 1e-3
    # log-log slope of the density: -mu ± 0.25 (bins of 0.2 decades with ≥ 20 counts)
    edges = np.logspace(0, 2, 11)
    counts, _ = np.histogram(flights, edges)
    dens = counts / np.diff(edges)
    mid = np.sqrt(edges[1:] * edges[:-1])
    ok = counts >= 20
    slope = np.polyfit(np.log(mid[ok]), np.log(dens[ok]), 1)[0]
    assert slope == pytest.approx(-mu, abs=0.25)


# --- exhaustive: partition, coverage, traversal -------------------------------------------------


def _area(b):
    return (b[0][1] - b[0][0]) * (b[1][1] - b[1][0])


def _overlap(a, b):
    dx = min(a[0][1], b[0][1]) - max(a[0][0], b[0][0])
    dy = min(a[1][1], b[1][1]) - max(a[1][0], b[1][0])
    return max(dx, 0.0) * max(dy, 0.0)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5])
def test_partition_equal_disjoint_parts(n):
    arena = Arena(((-24.0, 24.0), (-10.0, 14.0)))
    parts = partition(arena, n)
    assert len(parts) == n
    total = _area(arena.bounds)
    for i, a in enumerate(parts):
        assert _area(a) == pytest.approx(total / n, rel=1e-12)
        assert arena.contains(np.array([[a[0][0], a[1][0]], [a[0][1], a[1][1]]])).all()
        for b in parts[i + 1 :]:
            assert _overlap(a, b) == 0.0
    if n == 4:
        assert parts == [
            ((-24.0, 0.0), (-10.0, 2.0)),
            ((0.0, 24.0), (-10.0, 2.0)),
            ((-24.0, 0.0), (2.0, 14.0)),
            ((0.0, 24.0), (2.0, 14.0)),
        ]
    else:  # vertical strips, left to right
        assert all(p[1] == (-10.0, 14.0) for p in parts)
        np.testing.assert_allclose([p[0][0] for p in parts], np.linspace(-24, 24, n + 1)[:-1])


def _dist_to_polyline(P, V):
    a, b = V[:-1], V[1:]
    ab = b - a
    L2 = np.maximum((ab**2).sum(1), 1e-300)
    t = np.clip(((P[:, None, :] - a) * ab).sum(2) / L2, 0.0, 1.0)
    closest = a + t[..., None] * ab
    return np.sqrt(((P[:, None, :] - closest) ** 2).sum(2)).min(1)


@pytest.mark.parametrize(
    ("bounds", "n_robots", "spacing"),
    [
        (((0.0, 2.4), (0.0, 2.4)), 5, 0.1),  # case 2, five strips
        (((0.0, 2.4), (0.0, 2.4)), 4, 0.1),  # four quarters
        (((-1.0, 2.0), (0.5, 1.8)), 3, 0.17),  # wide strips: lanes along x
        (((0.0, 1.0), (0.0, 1.0)), 2, 0.3),  # spacing not dividing the width
    ],
)
def test_lanes_cover_the_arena(bounds, n_robots, spacing):
    arena = Arena(bounds)
    g = np.stack(np.meshgrid(*[np.linspace(lo, hi, 97) for lo, hi in bounds]), -1).reshape(-1, 2)
    d = np.full(len(g), np.inf)
    for part in partition(arena, n_robots):
        lanes = boustrophedon(part, spacing)
        assert Arena(part).contains(lanes).all()
        d = np.minimum(d, _dist_to_polyline(g, lanes))
    assert d.max() <= spacing / 2 + 1e-9


def test_four_robots_sweep_four_quarters():
    arena = Arena(((-24.0, 24.0), (-24.0, 24.0)))
    mids = []
    for r in range(4):
        p = ExhaustivePolicy(arena, MOTION, robot=r, n_robots=4, lane_spacing_m=2.0)
        mids.append(np.sign(p.sweep.mean(axis=0)))
        assert Arena(p.part).contains(p.sweep).all()
    assert sorted(map(tuple, mids)) == [(-1, -1), (-1, 1), (1, -1), (1, 1)]


def _expected_cursor_trace(path, reach):
    """An independent walk along ``path``: legs of ``reach``, stopping at every vertex."""
    out = []
    for a, b in itertools.pairwise(path):
        L = float(np.linalg.norm(b - a))
        for j in range(1, math.ceil(L / reach - 1e-12) + 1):
            out.append(a + min(j * reach, L) / L * (b - a))
    return np.array(out)


def test_exhaustive_drives_its_polyline_in_order_then_back():
    arena = Arena(((0.0, 2.4), (0.0, 2.4)))
    robot, n_robots, spacing = 1, 5, 0.1
    part = partition(arena, n_robots)[robot]
    lanes = boustrophedon(part, spacing)
    start = np.array([part[0][0], part[1][0]])  # the part's lower-left corner: enter at lanes[0]
    # first decision T = 4 s (0.4 m), then T = 10 s (1 m)
    p = ExhaustivePolicy(arena, MOTION, robot=robot, n_robots=n_robots, lane_spacing_m=spacing)
    first = np.asarray(p.decide(_state(start, 0, robot=robot, n_robots=5, horizon=4.0)).waypoint)
    expected_first = _expected_cursor_trace(np.vstack([start, lanes]), 0.4)[0]
    np.testing.assert_allclose(first, expected_first, atol=1e-12)
    pos, got = first, []
    forward = _expected_cursor_trace(np.vstack([first, lanes]), 1.0)
    back = _expected_cursor_trace(lanes[::-1], 1.0)
    for k in range(1, len(forward) + len(back) + 1):
        pos = np.asarray(p.decide(_state(pos, k, robot=robot, n_robots=5)).waypoint)
        got.append(pos)
    np.testing.assert_allclose(np.array(got), np.vstack([forward, back]), atol=1e-9)
    assert len(forward) > 2 * len(lanes) // 2  # lanes are longer than a leg: several per lane


# --- PSO ----------------------------------------------------------------------------------------


def test_pso_inertia_schedule():
    p = PSOPolicy(CASE2, MOTION, w_decay_decisions=50)
    assert [p.inertia(k) for k in (0, 25, 50, 500)] == pytest.approx([0.9, 0.65, 0.4, 0.4])


def test_pso_follows_a_peers_better_observation():
    # no inertia, no personal term: the step is 2·r2·(gbest − x), within 90° of the peer's best
    p = PSOPolicy(CASE2, MOTION, w_start=0.0, w_end=0.0, c1=0.0, kick_below_frac=0.0)
    X = [[0.5, 0.5], [2.0, 1.5]]
    pos = np.array([0.5, 0.5])
    p.decide(_state(pos, 0, X=X[:1], y=[0.0]))  # decision 0: the random initial velocity
    s = _state(pos, 1, X=X, y=[0.0, 5.0], own=[True, False])
    wp = np.asarray(p.decide(s).waypoint)
    assert np.dot(wp - pos, np.array(X[1]) - pos) > 0
    np.testing.assert_array_equal(p.gbest_[0], X[1])
    np.testing.assert_array_equal(p.pbest_[0], X[0])


def test_pso_never_plans_a_zero_length_leg_even_without_inertia_or_attraction():
    p = PSOPolicy(CASE2, MOTION, w_start=0.0, w_end=0.0, c1=0.0, c2=0.0, kick_below_frac=0.0)
    pos = np.array([1.2, 1.2])
    for k in range(5):
        wp = np.asarray(p.decide(_state(pos, k, X=[[1.2, 1.2]], y=[1.0])).waypoint)
        assert np.linalg.norm(wp - pos) > 0.0
        pos = wp


def test_pso_bests_from_new_rows_equal_a_full_scan():
    # growing data with many ties, NaNs and a shrink (a runtime that forgets): at every decision
    # the bests must be the first maximum over everything seen, own rows and all rows
    rng = np.random.default_rng(3)
    p = PSOPolicy(CASE2, MOTION)
    X = rng.uniform(0.0, 2.4, size=(400, 2))
    y = rng.integers(0, 6, size=400).astype(float)
    y[rng.random(400) < 0.05] = np.nan
    own = rng.random(400) < 0.5
    sizes = [0, 3, 3, 40, 41, 120, 90, 200, 400]  # 120 -> 90: fewer rows, full rescan
    best_own = best_all = None
    for k, n in enumerate(sizes):
        p.decide(_state(np.array([1.2, 1.2]), k, X=X[:n], y=y[:n], own=own[:n]))
        for mask, name in ((own[:n], "own"), (np.ones(n, bool), "all")):
            ok = mask & np.isfinite(y[:n])
            if ok.any():
                i = np.flatnonzero(ok)[int(np.argmax(y[:n][ok]))]
                prev = best_own if name == "own" else best_all
                if prev is None or y[i] > prev[1]:
                    prev = (X[i], y[i])
                if name == "own":
                    best_own = prev
                else:
                    best_all = prev
        for got, want in ((p.pbest_, best_own), (p.gbest_, best_all)):
            if want is None:
                assert got is None
            else:
                np.testing.assert_array_equal(got[0], want[0])
                assert got[1] == want[1]


def test_pso_converges_to_the_maximum_of_a_unimodal_field():
    arena = Arena(((0.0, 10.0), (0.0, 10.0)))
    source = np.array([7.0, 3.0])

    def field(P):  # one Gaussian peak, written here: agents never see scenarios
        return np.exp(-((np.atleast_2d(P) - source) ** 2).sum(1) / (2 * 3.0**2))

    n = 4
    pols = [PSOPolicy(arena, MOTION, seed=1, robot=r, n_robots=n) for r in range(n)]
    pos = [np.array([1.0 + 0.5 * r, 8.0]) for r in range(n)]
    Xs, ys, owner = [np.array(pos)], [field(np.array(pos))], [np.arange(n)]
    u = np.linspace(0.0, 1.0, 11)[1:, None]  # 1 Hz samples along a 10 s leg
    for k in range(120):  # synchronous rounds; everyone hears everyone
        X, y, o = np.vstack(Xs), np.concatenate(ys), np.concatenate(owner)
        horizon = 4.0 if k == 0 else 10.0
        new = [
            pols[r]
            .decide(_state(pos[r], k, robot=r, n_robots=n, X=X, y=y, own=o == r, horizon=horizon))
            .waypoint
            for r in range(n)
        ]
        for r in range(n):
            pts = pos[r] + u * (new[r] - pos[r])
            Xs.append(pts), ys.append(field(pts)), owner.append(np.full(len(pts), r))
            pos[r] = np.asarray(new[r])
    X, y = np.vstack(Xs), np.concatenate(ys)
    assert min(np.linalg.norm(np.array([1.0 + 0.5 * r, 8.0]) - source) for r in range(n)) > 6.0
    # the swarm's best observation is within ε = 5 cm of the peak, and so is its estimate
    assert np.linalg.norm(X[np.argmax(y)] - source) < MOTION.epsilon_m
    assert np.linalg.norm(pols[0].gbest_[0] - source) < MOTION.epsilon_m
    # and the robots gather around it (kicks keep them moving within ~V·T of it)
    assert max(np.linalg.norm(p - source) for p in pos) < 1.0
