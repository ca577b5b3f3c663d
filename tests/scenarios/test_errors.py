"""Bad scenario files: every validation rule, syntax errors, unknown keys and wrong types.

Each case edits the valid smoke scenario one line at a time, writes it to ``bad.toml`` and checks
that the one-line message names the file, the dotted field path and the bad value.
"""

from __future__ import annotations

import pickle
import re

import pytest

from scenarios import (
    MISSING,
    ScenarioError,
    ScenarioNotFound,
    load_scenario,
    parse_scenario,
    scenario_from_dict,
)

# (old text, new text, expected start of the message after "bad.toml: "; "$" anchors the end)
BAD_VALUES = [
    ("speed = 0.1", "speed = -0.1", "robots.speed: must be > 0 (got -0.1)"),
    ("speed = 0.1", "speed = 0", "robots.speed: must be > 0 (got 0)"),
    ("speed = 0.1", "speed = nan", "robots.speed: must be a finite number (got nan)"),
    ("speed = 0.1", 'speed = "fast"', "robots.speed: must be a number (got 'fast')"),
    ("speed = 0.1", "speed = true", "robots.speed: must be a number (got True)"),
    ("sample_rate = 1.0", "sample_rate = 0.0", "robots.sample_rate: must be > 0 (got 0.0)"),
    ("spread_deg = 90.0", "spread_deg = 0.0", "robots.spread_deg: must be > 0 (got 0.0)"),
    ("spread_deg = 90.0", "spread_deg = 361", "robots.spread_deg: must be <= 360 (got 361)"),
    ("count = 3", "count = 0", "robots.count: must be >= 1 (got 0)"),
    ("count = 3", "count = 1001", "robots.count: must be <= 1000 (got 1001)"),
    ("count = 3", "count = 2.5", "robots.count: must be an integer (got 2.5)"),
    ("count = 3", "count = true", "robots.count: must be an integer (got True)"),
    (
        "start = [0.0, 0.0]",
        "start = [1.5, 0.0]",
        "robots.start: must lie inside the arena [[0.0, 1.2], [0.0, 1.2]] (got [1.5, 0.0])",
    ),
    ("start = [0.0, 0.0]", "start = [0.0]", "robots.start: must have exactly 2 items (got [0.0])"),
    (
        "start = [0.0, 0.0]",
        "start = [0.0, 0.0, 0.0]",
        "robots.start: must have exactly 2 items (got [0.0, 0.0, 0.0])",
    ),
    ("start = [0.0, 0.0]", 'start = "origin"', "robots.start: must be an array (got 'origin')"),
    ("epsilon = 0.05", "epsilon = -0.05", "mission.epsilon: must be > 0 (got -0.05)"),
    ("t_max = 60.0", "t_max = 0.0", "mission.t_max: must be > 0 (got 0.0)"),
    ("t_max = 60.0", "t_max = inf", "mission.t_max: must be a finite number (got inf)"),
    ("first_horizon = 4.0", "first_horizon = 0", "mission.first_horizon: must be > 0 (got 0)"),
    ("horizon = 10.0", "horizon = -10.0", "mission.horizon: must be > 0 (got -10.0)"),
    (
        "horizon = 10.0",
        "horizon = 10.0\ndecision_time_s = -1.0",
        "mission.decision_time_s: must be >= 0 (got -1.0)",
    ),
    (
        'name = "bayes-swarm"',
        'name = ""',
        "policy.name: must not be empty (got '')",
    ),
    (
        "n_max = 400",
        "n_max = 400\nlevy_mu = [1, 2]",
        "policy.params.levy_mu: must be a number, a string or a boolean (got [1, 2])",
    ),
    (
        "n_max = 400",
        "n_max = 400\nmu = nan",
        "policy.params.mu: must be a finite number (got nan)",
    ),
    (
        "bounds = [[0.0, 1.2], [0.0, 1.2]]",
        "bounds = [[1.2, 0.0], [0.0, 1.2]]",
        "arena.bounds[0]: xmin must be < xmax (got [1.2, 0.0])",
    ),
    (
        "bounds = [[0.0, 1.2], [0.0, 1.2]]",
        "bounds = [[0.0, 1.2], [1.0, 1.0]]",
        "arena.bounds[1]: ymin must be < ymax (got [1.0, 1.0])",
    ),
    ("noise_std = 0.0", "noise_std = -0.1", "field.noise_std: must be >= 0 (got -0.1)"),
    ("sigma = 0.5", "sigma = 0.0", "field.peaks[0].sigma: must be > 0 (got 0.0)"),
    ("amplitude = 1.0", "amplitude = -1.0", "field.peaks[0].amplitude: must be > 0 (got -1.0)"),
    ("center = [0.9, 0.9]", "center = [0.9, nan]", "field.peaks[0].center[1]: must be a finite"),
    (
        "  { center = [0.9, 0.9], amplitude = 1.0, sigma = 0.5 },\n",
        "",
        "field.peaks: must have at least 1 item(s) (got [])",
    ),
    (
        "sigma = 0.5 }",
        "sigma = 0.5, width = 2 }",
        "field.peaks[0].width: unknown key; expected one of: center, amplitude, sigma (got 2)",
    ),
    ("speed = 0.1", "speeed = 0.1", "robots.speeed: unknown key; did you mean 'speed'? (got 0.1)"),
    ("[mission]", "[mision]", "mision: unknown key; did you mean 'mission'?"),
    ("t_max = 60.0", "# no t_max", "mission.t_max: is required$"),
    ('name = "smoke"', 'name = "smoke test"', "name: must use letters, digits"),
    ('name = "smoke"', 'name = "smoke"\nseed = -1', "seed: must be >= 0 (got -1)"),
    ('name = "smoke"', 'name = "smoke"\nseed = 1.5', "seed: must be an integer (got 1.5)"),
    ('name = "smoke"', 'name = "smoke"\nfaults = 3', "faults: must be a table (got 3)"),
    ('name = "smoke"\n', "", "name: is required"),
]


@pytest.mark.parametrize(
    ("old", "new", "expected"), BAD_VALUES, ids=[b[2][:40] for b in BAD_VALUES]
)
def test_bad_value_names_file_field_and_value(
    smoke_text: str, write_file, old: str, new: str, expected: str
) -> None:
    assert old in smoke_text
    path = write_file(smoke_text.replace(old, new, 1))
    # Literal text; a trailing "$" means the message must end there.
    literal, anchored = (expected[:-1], True) if expected.endswith("$") else (expected, False)
    pattern = "^" + re.escape("bad.toml: " + literal) + ("$" if anchored else "")
    with pytest.raises(ScenarioError, match=pattern):
        load_scenario(path)


def test_error_carries_structured_fields(smoke_text: str, write_file) -> None:
    path = write_file(smoke_text.replace("speed = 0.1", "speed = -0.1"))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    err = info.value
    assert isinstance(err, ValueError)
    assert (err.source, err.path, err.value) == ("bad.toml", "robots.speed", -0.1)
    assert err.reason == "must be > 0"
    assert str(err) == "bad.toml: robots.speed: must be > 0 (got -0.1)"


def test_several_issues_are_all_kept(smoke_text: str, write_file) -> None:
    text = smoke_text.replace("speed = 0.1", "speed = -0.1").replace("t_max = 60.0", "t_max = 0")
    with pytest.raises(ScenarioError, match=r"\[\+1 more: mission\.t_max\]$") as info:
        load_scenario(write_file(text))
    assert [i.path for i in info.value.issues] == ["robots.speed", "mission.t_max"]
    assert "\n" not in str(info.value)


def test_table_of_wrong_type(smoke_text: str) -> None:
    import tomllib

    data = tomllib.loads(smoke_text)
    data["policy"] = 1
    with pytest.raises(ScenarioError, match=re.escape("<dict>: policy: must be a table (got 1)")):
        scenario_from_dict(data)


def test_missing_key_has_no_value() -> None:
    with pytest.raises(ScenarioError, match=r"^<dict>: name: is required") as info:
        scenario_from_dict({})
    assert info.value.value is MISSING


def test_toml_syntax_error_gives_line_and_column(smoke_text: str, write_file) -> None:
    lines = smoke_text.splitlines()
    n = next(i for i, line in enumerate(lines) if line.startswith("speed")) + 1
    path = write_file(smoke_text.replace("speed = 0.1", "speed = "))
    with pytest.raises(
        ScenarioError, match=rf"^bad\.toml: line {n}, column \d+: invalid TOML: "
    ) as info:
        load_scenario(path)
    assert info.value.line == n and info.value.column is not None


def test_toml_duplicate_key(smoke_text: str, write_file) -> None:
    path = write_file(smoke_text.replace("count = 3", "count = 3\ncount = 4"))
    with pytest.raises(ScenarioError, match=r"^bad\.toml: line \d+, column \d+: invalid TOML"):
        load_scenario(path)


def test_unterminated_document() -> None:
    with pytest.raises(ScenarioError, match=r"^<string>: .*invalid TOML"):
        parse_scenario('name = "smoke')


def test_not_utf8(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bin.toml").write_bytes(b'name = "\xff"\n')
    with pytest.raises(ScenarioError, match=r"^bin\.toml: not UTF-8 text \(bad byte at offset 8\)"):
        load_scenario("bin.toml")


def test_missing_file(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ScenarioError, match=r"^nope\.toml: no such file$") as info:
        load_scenario("nope.toml")
    assert not isinstance(info.value, ScenarioNotFound)


def test_directory_is_not_a_file(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "d").mkdir()
    with pytest.raises(ScenarioError, match=r"^d: is a directory, not a file$"):
        load_scenario("./d")


def test_unknown_name_lists_builtins() -> None:
    with pytest.raises(
        ScenarioNotFound,
        match=re.escape(
            "unknown scenario 'cas2' (did you mean 'case2'?); "
            "built-ins: case1, case2, case3, case4, large, smoke; or give a path to a .toml file"
        ),
    ) as info:
        load_scenario("cas2")
    assert isinstance(info.value, ScenarioError)
    assert info.value.builtins == ["case1", "case2", "case3", "case4", "large", "smoke"]


def test_unknown_name_without_suggestion() -> None:
    with pytest.raises(ScenarioNotFound, match=r"^unknown scenario 'zzz'; built-ins: case1"):
        load_scenario("zzz")


def test_document_must_be_a_table() -> None:
    with pytest.raises(ScenarioError, match=r"^<dict>: a scenario must be a table of tables"):
        scenario_from_dict([1, 2])  # type: ignore[arg-type]


def test_errors_pickle(smoke_text: str, write_file) -> None:
    path = write_file(smoke_text.replace("speed = 0.1", "speed = -0.1"))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    again = pickle.loads(pickle.dumps(info.value))
    assert str(again) == str(info.value) and again.path == "robots.speed"
    nf = pickle.loads(pickle.dumps(ScenarioNotFound("x", ["case1"])))
    assert str(nf) == str(ScenarioNotFound("x", ["case1"]))


def test_odd_keys_are_quoted_on_one_line() -> None:
    with pytest.raises(ScenarioError, match=r"^<dict>: 'a\\nb': unknown key"):
        scenario_from_dict({"a\nb": 1})


def test_files_with_parameters_under_policy_keep_loading(smoke_text: str, write_file) -> None:
    # Before [policy.params], Bayes-Swarm's alpha and n_max sat directly under [policy].
    old = smoke_text.replace("\n[policy.params]", "").replace(
        "# what the policy takes: see `swarm policies`\n", ""
    )
    assert "[policy.params]" not in old
    s = load_scenario(write_file(old))
    assert s.policy.params == {"alpha": "auto", "n_max": 400} and s.policy.alpha == "auto"


def test_a_parameter_given_twice_says_which_to_keep(smoke_text: str, write_file) -> None:
    text = smoke_text.replace('name = "bayes-swarm"\n', 'name = "bayes-swarm"\nalpha = 0.2\n')
    with pytest.raises(ScenarioError, match=r"policy\.alpha: is given twice.*keep only policy"):
        load_scenario(write_file(text))
