"""A small synchronous next-event search loop around BayesSwarmPolicy (no transport, no clock).

Decisions are taken in order of (arrival time, robot id); at its arrival a robot samples its leg
at 1 Hz on the noise-free field (written inline: agents never import scenarios), adds the samples
to a store shared instantly by everyone, and decides. A peer's plan is (previous waypoint, next
waypoint). Success when any leg passes within ε of the true source (closed-form leg-to-point
distance); the true source is the mixture's argmax refined with scipy.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize

from agents.brain import BayesSwarmPolicy, DecisionState, MotionSpec
from transport.geometry import Arena

CASE2 = {
    "bounds": ((0.0, 2.4), (0.0, 2.4)),
    "peaks": [((1.9, 2.3), 1.0, 1.224744871391589), ((1.5, 0.5), 0.5, 0.5)],
    "start": (0.0, 0.0),
    "spread_deg": 90.0,
    "t_max": 100.0,
    "alpha": 0.4,
}
_BUMP = 4.4721
CASE4 = {
    "bounds": ((-24.0, 24.0), (-24.0, 24.0)),
    "peaks": [((21.0, 19.0), 1.0, 8.0623)]
    + [
        (c, 0.4, _BUMP)
        for c in ((21.0, -19.0), (0.0, -15.0), (0.0, 15.0), (-19.0, 10.0), (21.0, 19.0), (-15, -15))
    ],
    "start": (0.0, 0.0),
    "spread_deg": 360.0,
    "t_max": 700.0,
    "alpha": 0.1,
}


def field(case: dict, X: np.ndarray) -> np.ndarray:
    X = np.atleast_2d(X)
    out = np.zeros(X.shape[0])
    for c, a, s in case["peaks"]:
        out += a * np.exp(-((X - np.asarray(c, float)) ** 2).sum(axis=1) / (2.0 * s * s))
    return out


def true_source(case: dict) -> np.ndarray:
    """Argmax of the mixture: the best peak centre, refined by L-BFGS-B in the arena."""
    centres = np.array([c for c, _, _ in case["peaks"]], dtype=float)
    best = centres[int(np.argmax(field(case, centres)))]
    res = minimize(
        lambda z: -field(case, z)[0],
        best,
        method="L-BFGS-B",
        bounds=case["bounds"],
        options={"ftol": 1e-15, "gtol": 1e-12},
    )
    return res.x


def first_hit(a: np.ndarray, b: np.ndarray, t0: float, speed: float, src, eps: float):
    """Earliest time the leg a→b (started at t0 at ``speed``) comes within eps of src, or None."""
    d = b - a
    length = float(np.hypot(*d))
    w = a - src
    if length < 1e-12:
        return t0 if float(np.hypot(*w)) <= eps else None
    u = d / length
    # |w + s u|² = eps²  →  s² + 2 (w·u) s + |w|² - eps² = 0
    bq, cq = float(w @ u), float(w @ w) - eps * eps
    if cq <= 0.0:
        return t0
    disc = bq * bq - cq
    if disc < 0.0:
        return None
    s = -bq - math.sqrt(disc)
    if s < 0.0 or s > length:
        return None
    return t0 + s / speed


def run_search(case: dict, n_robots: int = 5, seed: int = 0, alpha: float | None = None):
    arena = Arena(case["bounds"])
    motion = MotionSpec(speed_mps=0.1, sample_rate_hz=1.0, spread_deg=case["spread_deg"])
    src = true_source(case)
    alpha = case["alpha"] if alpha is None else alpha
    policies = [BayesSwarmPolicy(arena, motion, alpha=alpha, seed=seed) for _ in range(n_robots)]
    start = np.asarray(case["start"], float)
    prev = [start.copy() for _ in range(n_robots)]  # start of the current leg
    nxt = [start.copy() for _ in range(n_robots)]  # the planned waypoint
    t_dep = [0.0] * n_robots
    arrival = [0.0] * n_robots
    k = [0] * n_robots
    Xs, ys, owner = [np.zeros((0, 2))], [np.zeros(0)], [np.zeros(0, int)]
    hit: tuple[float, int] | None = None
    while True:
        r = min(range(n_robots), key=lambda i: (arrival[i], i))
        t = arrival[r]
        if hit is not None and hit[0] <= t:
            return {"success": True, "t": hit[0], "robot": hit[1], "decisions": sum(k)}
        if t >= case["t_max"]:
            return {"success": False, "t": case["t_max"], "robot": None, "decisions": sum(k)}
        # sense the leg just travelled at 1 Hz (the arrival point last)
        dur = t - t_dep[r]
        if dur > 0:
            ts = np.arange(1, math.floor(dur * motion.sample_rate_hz + 1e-9) + 1)
            ts = ts / motion.sample_rate_hz
            if ts.size == 0 or ts[-1] < dur - 1e-9:
                ts = np.append(ts, dur)
            pts = prev[r] + (ts / dur)[:, None] * (nxt[r] - prev[r])
            Xs.append(pts)
            ys.append(field(case, pts))
            owner.append(np.full(len(pts), r))
        X, y, own = np.vstack(Xs), np.concatenate(ys), np.concatenate(owner)
        peers = np.array([[prev[p], nxt[p]] for p in range(n_robots) if p != r]).reshape(-1, 2, 2)
        state = DecisionState(
            robot=r,
            n_robots=n_robots,
            position=nxt[r].copy(),
            X=X,
            y=y,
            own_mask=own == r,
            peer_segments=peers if k[r] > 0 else np.zeros((0, 2, 2)),
            horizon_s=4.0 if k[r] == 0 else 10.0,
            decision_index=k[r],
            t=t,
        )
        wp = policies[r].decide(state).waypoint
        here = nxt[r].copy()
        step = float(np.hypot(*(wp - here)))
        assert step <= motion.speed_mps * state.horizon_s + 1e-9
        assert arena.contains(wp).all()
        prev[r], nxt[r], t_dep[r], k[r] = here, wp, t, k[r] + 1
        arrival[r] = t + max(step / motion.speed_mps, 1e-3)
        th = first_hit(here, wp, t, motion.speed_mps, src, 0.05)
        if th is not None and (hit is None or th < hit[0]):
            hit = (th, r)


def test_true_source_case2_is_near_the_main_peak():
    src = true_source(CASE2)
    assert np.linalg.norm(src - [1.9, 2.3]) < 0.01
    assert field(CASE2, src)[0] >= field(CASE2, np.array([1.9, 2.3]))[0]


def test_first_hit_closed_form():
    a, b, s = np.array([0.0, 0.0]), np.array([1.0, 0.0]), np.array([0.5, 0.03])
    # enters the 0.05 disc at x = 0.5 - 0.04
    assert first_hit(a, b, 10.0, 0.1, s, 0.05) == pytest.approx(10.0 + 4.6)
    assert first_hit(a, b, 0.0, 0.1, np.array([0.5, 0.2]), 0.05) is None


@pytest.mark.parametrize("seed", range(5))
def test_case2_five_robots_find_the_source(seed):
    out = run_search(CASE2, n_robots=5, seed=seed)
    assert out["success"], out
    assert out["t"] <= CASE2["t_max"]


if __name__ == "__main__":
    import sys
    import time

    case = CASE4 if "case4" in sys.argv else CASE2
    for seed in range(int(sys.argv[-1]) if sys.argv[-1].isdigit() else 5):
        t0 = time.perf_counter()
        out = run_search(case, seed=seed)
        print(seed, out, f"{time.perf_counter() - t0:.1f}s wall", flush=True)
