"""Schema behaviour: defaults, overrides (revalidated), name resolution, round-trip properties."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scenarios import (
    Scenario,
    ScenarioError,
    dumps_scenario,
    load_scenario,
    parse_scenario,
    scenario_from_dict,
)

MINIMAL = {
    "name": "mini",
    "arena": {"bounds": [[0, 10], [0, 5]]},
    "field": {"peaks": [{"center": [3, 3], "amplitude": 1, "sigma": 2}]},
    "robots": {"start": [1, 1]},
    "mission": {"t_max": 100},
}


def test_defaults_are_the_papers_settings() -> None:
    s = scenario_from_dict(MINIMAL)
    assert (s.robots.count, s.robots.speed, s.robots.sample_rate, s.robots.spread_deg) == (
        5,
        0.1,
        1.0,
        360.0,
    )
    assert (s.mission.epsilon, s.mission.first_horizon, s.mission.horizon) == (0.05, 4.0, 10.0)
    assert s.mission.decision_time_s == 0.0
    assert (s.policy.name, s.policy.alpha, s.policy.params) == ("bayes-swarm", None, {})
    assert s.field.noise_std == 0.0 and s.faults == {} and s.seed == 0 and s.description == ""
    # TOML integers are accepted for floats and stored as floats.
    assert s.arena.bounds == ((0.0, 10.0), (0.0, 5.0)) and isinstance(s.mission.t_max, float)
    assert s.arena.size.tolist() == [10.0, 5.0] and s.arena.lower.tolist() == [0.0, 0.0]
    assert s.arena.upper.tolist() == [10.0, 5.0]


def test_models_are_frozen() -> None:
    s = scenario_from_dict(MINIMAL)
    with pytest.raises(ValueError, match="frozen"):
        s.seed = 3  # type: ignore[misc]
    with pytest.raises(ValueError, match="frozen"):
        s.robots.count = 3  # type: ignore[misc]


def test_start_on_the_boundary_is_inside() -> None:
    s = scenario_from_dict({**MINIMAL, "robots": {"start": [10, 0]}})
    assert s.robots.start == (10.0, 0.0)


def test_params_and_faults_pass_through() -> None:
    d = {
        **MINIMAL,
        "policy": {"name": "levy", "params": {"mu": 2.0, "steps": 3, "mode": "x", "on": True}},
        "faults": {"loss": 0.2, "latency": {"mean_s": 0.05}},
    }
    s = scenario_from_dict(d)
    assert s.policy.params == {"mu": 2.0, "steps": 3, "mode": "x", "on": True}
    assert [type(v) for v in s.policy.params.values()] == [float, int, str, bool]
    assert s.faults == {"loss": 0.2, "latency": {"mean_s": 0.05}}
    assert parse_scenario(dumps_scenario(s)) == s


# --- with_overrides -----------------------------------------------------------------------------


def test_overrides_apply_and_leave_the_original() -> None:
    base = load_scenario("case4")
    s = base.with_overrides(robots=10, alpha=0.05, policy="random-walk", seed=7, t_max=50.0)
    assert (s.robots.count, s.policy.alpha, s.policy.name, s.seed, s.mission.t_max) == (
        10,
        0.05,
        "random-walk",
        7,
        50.0,
    )
    assert base.robots.count == 5 and base.policy.alpha == "auto"
    assert base.with_overrides() == base
    assert s.with_overrides(noise_std=0.01).field.noise_std == 0.01


def test_overrides_merge_params_and_faults() -> None:
    base = load_scenario("smoke").with_overrides(params={"a": 1}, faults={"loss": 0.1})
    s = base.with_overrides(params={"b": "x"}, faults={"loss": 0.3, "range_m": 5.0})
    assert s.policy.params == {"alpha": "auto", "n_max": 400, "a": 1, "b": "x"}
    assert s.faults == {"loss": 0.3, "range_m": 5.0}


def test_dotted_updates() -> None:
    s = load_scenario("smoke").with_overrides(updates={"robots.speed": 0.2, "mission.epsilon": 0.1})
    assert (s.robots.speed, s.mission.epsilon) == (0.2, 0.1)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"robots": 0}, "case4 (overrides): robots.count: must be >= 1 (got 0)"),
        ({"seed": -1}, "case4 (overrides): seed: must be >= 0 (got -1)"),
        ({"t_max": 0.0}, "case4 (overrides): mission.t_max: must be > 0 (got 0.0)"),
        ({"policy": "bad name"}, "case4 (overrides): policy.name: must be a policy name"),
        ({"params": {"k": [1]}}, "case4 (overrides): policy.params.k: must be a number"),
        (
            {"updates": {"robots.sped": 1.0}},
            "case4 (overrides): robots.sped: unknown key; did you mean 'speed'?",
        ),
        (
            {"updates": {"robots.start": [99.0, 0.0]}},
            "case4 (overrides): robots.start: must lie inside",
        ),
        ({"updates": {"seed.x": 1}}, "case4 (overrides): seed.x: 'seed' is not a table (got 1)"),
        ({"updates": {"robots..x": 1}}, "case4 (overrides): robots..x: not a dotted field path"),
    ],
)
def test_overrides_revalidate(kwargs: dict, message: str) -> None:
    with pytest.raises(ScenarioError, match="^" + re.escape(message)):
        load_scenario("case4").with_overrides(**kwargs)


# --- name resolution ----------------------------------------------------------------------------


def test_builtin_name_wins_over_a_local_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    Path("case1").write_text(dumps_scenario(load_scenario("smoke")))
    assert load_scenario("case1").name == "case1"
    assert load_scenario("./case1").name == "smoke"
    assert load_scenario(Path("case1")).name == "smoke"


def test_file_without_toml_suffix(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    Path("mine").write_text(dumps_scenario(load_scenario("smoke")))
    assert load_scenario("mine").name == "smoke"


# --- properties ---------------------------------------------------------------------------------

finite = st.floats(-1e6, 1e6, allow_nan=False)
positive = st.floats(1e-6, 1e6, allow_nan=False)


@st.composite
def scenario_dicts(draw: st.DrawFn) -> dict:
    x0, y0 = draw(finite), draw(finite)
    w, h = draw(positive), draw(positive)
    if x0 + w <= x0 or y0 + h <= y0:  # absorbed by rounding
        w, h = abs(x0) + 1.0, abs(y0) + 1.0
    peak = st.fixed_dictionaries(
        {"center": st.tuples(finite, finite), "amplitude": positive, "sigma": positive}
    )
    params = st.dictionaries(
        st.text(min_size=1, max_size=8),
        st.one_of(st.booleans(), st.integers(-(2**40), 2**40), finite, st.text(max_size=10)),
        max_size=3,
    )
    return {
        "name": draw(st.from_regex(r"\A[A-Za-z0-9][A-Za-z0-9_.\-]{0,20}\Z")),
        "description": draw(st.text(max_size=40)),
        "seed": draw(st.integers(0, 2**63 - 1)),
        "arena": {"bounds": [[x0, x0 + w], [y0, y0 + h]]},
        "field": {
            "noise_std": draw(st.floats(0, 10)),
            "peaks": draw(st.lists(peak, min_size=1, max_size=4)),
        },
        "robots": {
            "count": draw(st.integers(1, 200)),
            "start": [x0, y0 + h],
            "speed": draw(positive),
            "sample_rate": draw(st.floats(1e-3, 10.0)),  # <= 4096 samples per leg
            "spread_deg": draw(st.floats(1e-3, 360.0)),
        },
        "mission": {
            "epsilon": draw(positive),
            "t_max": draw(st.floats(1e-3, 1e4)),  # <= 2e7 observations per mission
            "first_horizon": draw(st.floats(1e-3, 400.0)),
            "horizon": draw(st.floats(1e-3, 400.0)),
            "decision_time_s": draw(st.floats(0, 10)),
        },
        "policy": {
            "name": draw(st.sampled_from(["bayes-swarm", "random-walk", "levy", "pso"])),
            "params": draw(params)
            | {"alpha": draw(st.floats(0, 1)), "n_max": draw(st.integers(10, 10_000))},
        },
        "faults": draw(st.dictionaries(st.sampled_from(["loss", "range_m"]), positive, max_size=2)),
    }


@settings(max_examples=150, deadline=None)
@given(scenario_dicts())
def test_round_trip_property(d: dict) -> None:
    s = scenario_from_dict(d)
    assert scenario_from_dict(s.model_dump()) == s
    text = dumps_scenario(s)
    assert parse_scenario(text) == s
    assert tomllib.loads(text)["name"] == s.name


toml_scalars = st.one_of(st.booleans(), st.integers(), st.floats(), st.text(max_size=5), st.none())
hostile_values = st.recursive(
    toml_scalars,
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=10,
)


@settings(max_examples=200, deadline=None)
@given(
    st.dictionaries(
        st.sampled_from(
            ["name", "arena", "field", "robots", "mission", "policy", "faults", "seed", "x"]
        ),
        hostile_values,
        max_size=9,
    )
)
def test_hostile_dicts_raise_only_scenario_error(d: dict) -> None:
    try:
        scenario_from_dict(d)
    except ScenarioError as err:
        assert "\n" not in str(err) and str(err).startswith("<dict>: ")


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=200))
def test_hostile_text_raises_only_scenario_error(text: str) -> None:
    with pytest.raises(ScenarioError):
        parse_scenario(text)


def test_scenario_type() -> None:
    assert isinstance(load_scenario("smoke"), Scenario)
