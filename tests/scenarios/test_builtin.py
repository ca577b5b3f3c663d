"""The built-in case studies, exactly as tabled in the design, and their round-trips.

Sigmas are stored at full precision: sqrt(65) = 8.06225774829855 (tabled 8.0623),
sqrt(20) = 4.47213595499958 (tabled 4.4721), sqrt(1.5) = 1.224744871391589 (tabled 1.2247).
"""

from __future__ import annotations

import math

import pytest

from scenarios import (
    builtin_names,
    dumps_scenario,
    load_scenario,
    parse_scenario,
    scenario_from_dict,
)

S1, S4 = math.sqrt(65.0), math.sqrt(20.0)
BIG = ((-24.0, 24.0), (-24.0, 24.0))
CASE1_PEAK = ((15.0, -18.0), 1.0, S1)

# case: (bounds, start, spread_deg, peaks, t_max, alpha) from the design's table.
TABLE = {
    "case1": (BIG, (0.0, 0.0), 360.0, [CASE1_PEAK], 500.0, 0.4),
    "case2": (
        ((0.0, 2.4), (0.0, 2.4)),
        (0.0, 0.0),
        90.0,
        [((1.9, 2.3), 1.0, math.sqrt(1.5)), ((1.5, 0.5), 0.5, 0.5)],
        100.0,
        0.4,
    ),
    "case3": (
        BIG,
        (0.0, 0.0),
        360.0,
        [CASE1_PEAK] + [(c, 0.4, S4) for c in [(-16.0, 14.0), (18.0, 16.0), (-12.0, -20.0)]],
        500.0,
        0.4,
    ),
    "case4": (
        BIG,
        (0.0, 0.0),
        360.0,
        [((21.0, 19.0), 1.0, S1)]
        + [
            (c, 0.4, S4)
            for c in [
                (21.0, -19.0),
                (0.0, -15.0),
                (0.0, 15.0),
                (-19.0, 10.0),
                (21.0, 19.0),
                (-15.0, -15.0),
            ]
        ],
        700.0,
        0.1,
    ),
}


def test_builtin_names() -> None:
    assert builtin_names() == ["case1", "case2", "case3", "case4", "large", "smoke"]


@pytest.mark.parametrize("name", sorted(TABLE))
def test_case_matches_design_table(name: str) -> None:
    bounds, start, spread, peaks, t_max, alpha = TABLE[name]
    s = load_scenario(name)
    assert s.name == name
    assert s.arena.bounds == bounds
    assert s.robots.start == start
    assert s.robots.spread_deg == spread
    got = [(p.center, p.amplitude, p.sigma) for p in s.field.peaks]
    assert len(got) == len(peaks)
    for (gc, ga, gs), (c, a, sg) in zip(got, peaks, strict=True):
        assert gc == c and ga == a
        assert gs == pytest.approx(sg, rel=1e-15)
    assert s.mission.t_max == t_max
    assert s.policy.alpha == alpha


@pytest.mark.parametrize("name", [n for n in builtin_names() if n != "large"])
def test_common_settings(name: str) -> None:
    s = load_scenario(name)
    assert s.robots.speed == 0.1 and s.robots.sample_rate == 1.0
    assert s.mission.epsilon == 0.05
    assert (s.mission.first_horizon, s.mission.horizon) == (4.0, 10.0)
    assert s.mission.decision_time_s == 0.0
    assert s.field.noise_std == 0.0
    assert s.policy.name == "bayes-swarm" and s.policy.params["n_max"] == 400
    assert s.faults == {} and s.seed == 0
    assert s.robots.count == (3 if name == "smoke" else 5)


def test_large_is_sized_for_a_thousand_robots() -> None:
    s = load_scenario("large")
    assert s.robots.count == 1000 and len(s.robots.depots) == 4
    starts = {s.robots.start_of(i) for i in range(s.robots.count)}
    assert starts == {s.robots.start, *map(tuple, s.robots.depots)}
    assert s.faults == {"range_m": 15.0, "latency_s": 0.1}  # a limited radio, and lookahead
    assert len(s.field.peaks) == 5  # a source and four decoys


def test_smoke_is_small_and_fast() -> None:
    s = load_scenario("smoke")
    assert s.arena.bounds == ((0.0, 1.2), (0.0, 1.2))
    assert len(s.field.peaks) == 1 and s.mission.t_max == 60.0 and s.robots.count == 3


@pytest.mark.parametrize("name", builtin_names())
def test_round_trips(name: str) -> None:
    s = load_scenario(name)
    assert scenario_from_dict(s.model_dump()) == s
    assert parse_scenario(dumps_scenario(s)) == s


@pytest.mark.parametrize("name", builtin_names())
def test_load_by_path_equals_load_by_name(name: str, write_file) -> None:
    s = load_scenario(name)
    path = write_file(dumps_scenario(s), f"{name}-copy.toml")
    assert load_scenario(path) == s
