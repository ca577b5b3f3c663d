"""Generated fields (scenarios/generate.py): determinism, validity, the decoy rules, names."""

from __future__ import annotations

import math

import numpy as np
import pytest

from scenarios import (
    GaussianMixtureField,
    ScenarioError,
    dumps_scenario,
    load_scenario,
    parse_scenario,
)
from scenarios.generate import (
    FAMILIES,
    T_MAX_FACTOR,
    generate,
    generated_name,
    parse_generated_name,
)

SEEDS = range(8)


@pytest.fixture(autouse=True)
def _one_blas_thread() -> None:
    from agents.blas import pin_one_blas_thread

    pin_one_blas_thread()  # the rules' small maximisations are ~30x slower with a BLAS pool


def test_same_key_same_scenario_other_seed_other_field() -> None:
    a, b = generate("large", 3), generate("large", 3)
    assert a == b and dumps_scenario(a) == dumps_scenario(b)
    assert generate("large", 4).field != a.field
    assert generate("small", 3).field.peaks[0].center != a.field.peaks[0].center
    assert a.name == "gen-large-3" and a.seed == 3


@pytest.mark.parametrize("family", sorted(FAMILIES))
@pytest.mark.parametrize("seed", SEEDS)
def test_fields_follow_the_rules(family: str, seed: int) -> None:
    s = generate(family, seed)
    L = FAMILIES[family].arena_m
    assert s.arena.bounds == ((-L / 2, L / 2), (-L / 2, L / 2))
    assert parse_scenario(dumps_scenario(s)) == s  # valid under the schema, round-trips
    assert s.policy.name == "bayes-swarm" and s.policy.params == {}  # the default α applies
    corner = s.robots.start == (-L / 2, -L / 2)
    assert corner or s.robots.start == (0.0, 0.0)
    assert s.robots.spread_deg == (90.0 if corner else 360.0)
    peaks = s.field.peaks
    assert 3 <= len(peaks) <= 6 and peaks[0].amplitude == 1.0
    assert all(0.3 <= p.amplitude <= 0.7 for p in peaks[1:])
    field = GaussianMixtureField.from_scenario(s)
    source, value = field.global_source()
    src_c = np.asarray(peaks[0].center)
    start = np.asarray(s.robots.start)
    # the source peak is the global source, clearly above every other local maximum
    assert np.hypot(*(source - src_c)) <= 0.25 * peaks[0].sigma
    others = [m.value for m in field.local_maxima()[1:]]
    assert not others or value >= 1.2 * max(others) * (1 - 1e-9)
    # every decoy is a strict local maximum near its own centre: a trap for the GP
    locs = [m.location for m in field.local_maxima()[1:]]
    for p in peaks[1:]:
        assert any(np.hypot(*(loc - p.center)) <= 0.5 * p.sigma for loc in locs)
    # the path decoy lies between the start and the source, near the straight way
    d = src_c - start
    rel = np.asarray(peaks[1].center) - start
    along = float(rel @ d) / float(d @ d)
    side = abs(float(rel[0] * d[1] - rel[1] * d[0])) / float(np.hypot(*d))
    assert 0.25 - 1e-9 <= along <= 0.6 + 1e-9 and side <= 0.12 * L + 1e-9
    # distances and the time limit
    dist = float(np.hypot(*(src_c - start)))
    assert 0.4 * L <= dist <= 0.9 * L
    bound = (float(np.hypot(*(source - start))) - s.mission.epsilon) / s.robots.speed
    # t_max from the global source the referee uses (the refinement here may differ from the
    # generator's own ascent in the last digits, so compare to the 10 s rounding step)
    assert 0.0 <= s.mission.t_max - T_MAX_FACTOR * bound < 10.0 + 1e-6
    centres = np.array([p.center for p in peaks])
    gaps = np.hypot(*(centres[:, None] - centres[None, :]).transpose(2, 0, 1))
    assert gaps[~np.eye(len(peaks), dtype=bool)].min() >= 0.15 * L - 1e-9


def test_arena_rescales_the_layout() -> None:
    small, scaled = generate("small", 5), generate("small", 5, arena_m=24.0)
    assert scaled.name == "gen-small-5-a24" and scaled.arena.bounds == ((-12.0, 12.0),) * 2
    for p, q in zip(small.field.peaks, scaled.field.peaks, strict=True):
        assert q.center == pytest.approx((p.center[0] * 10, p.center[1] * 10), rel=1e-12)
        assert q.sigma == pytest.approx(p.sigma * 10, rel=1e-12) and q.amplitude == p.amplitude
    assert generate("small", 5, arena_m=2.4) == small


def test_names_resolve_in_load_scenario() -> None:
    assert load_scenario("gen:large:7") == generate("large", 7)
    assert load_scenario("gen:small:2:12") == generate("small", 2, 12.0)
    assert parse_generated_name("gen:medium:11") == ("medium", 11, None)
    assert generated_name("large", 7) == "gen-large-7"


@pytest.mark.parametrize(
    ("name", "match"),
    [
        ("gen:huge:1", "unknown family 'huge'"),
        ("gen:large:x", "the seed must be an integer >= 0"),
        ("gen:large:-1", "the seed must be an integer >= 0"),
        ("gen:large", r"gen:FAMILY:SEED\[:ARENA\]"),
        ("gen:large:1:0", "the arena must be a side in metres > 0"),
    ],
)
def test_bad_names_are_scenario_errors(name: str, match: str) -> None:
    with pytest.raises(ScenarioError, match=match):
        load_scenario(name)


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="unknown family"):
        generate("tiny", 0)
    with pytest.raises(ValueError, match="'seed' must be an integer"):
        generate("small", -1)
    with pytest.raises(ValueError, match="'arena' must be a side"):
        generate("small", 0, arena_m=math.inf)
