"""The `swarm` CLI, driven as a user would: exit codes, stdout, stderr, files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from PIL import Image

from swarm.cli import main
from swarm.testing import run_swarm


def test_run_json_prints_exactly_one_object(tmp_path: Path):
    p = run_swarm("run", "case2", "--robots", "5", "--seed", "0", "--json")
    assert p.returncode == 0, p.stderr
    result = json.loads(p.stdout)  # exactly one JSON document: json.loads rejects extra data
    for key in (
        "scenario",
        "policy",
        "robots",
        "alpha",
        "seed",
        "clock",
        "success",
        "completion_time_s",
        "found_by",
        "t_max_s",
        "mapping_rmse",
        "decisions_per_robot",
        "distance_m",
        "messages_sent",
        "messages_delivered",
        "messages_dropped",
        "bytes_sent",
        "bytes_per_observation",
        "decision_ms_p50",
        "decision_ms_p95",
        "wall_time_s",
        "version",
    ):
        assert key in result, key
    assert result["scenario"] == "case2" and result["robots"] == 5 and result["success"]


@pytest.mark.slow
def test_run_out_and_plot_write_the_files(tmp_path: Path):
    out = tmp_path / "mission"
    p = run_swarm("run", "smoke", "--out", str(out), "--plot", "--quiet")
    assert p.returncode == 0, p.stderr
    result = json.loads((out / "result.json").read_text())
    assert result["scenario"] == "smoke"
    legs = (out / "legs.csv").read_text().splitlines()
    assert legs[0].startswith("robot,leg,t_start_s")
    assert len(legs) - 1 == sum(result["decisions"])
    msgs = (out / "messages.csv").read_text().splitlines()
    assert msgs[0].startswith("t_send_s,sender,receiver")
    assert len(msgs) - 1 == result["messages_received"]
    with Image.open(out / "snapshot.png") as im:
        assert im.size[0] > 800
    with Image.open(out / "mission.gif") as im:
        assert im.n_frames > 10
    assert "success" in p.stdout  # the summary table


@pytest.mark.slow
def test_snapshot_at_writes_knowledge_over_time(tmp_path: Path):
    out = tmp_path / "mission"
    p = run_swarm("run", "smoke", "--out", str(out), "--plot", "--quiet", "--snapshot-at", "2,1")
    assert p.returncode == 0, p.stderr
    snaps = json.loads((out / "snapshots.json").read_text())
    assert [s["t_s"] for s in snaps] == [1.0, 2.0]
    robots = json.loads((out / "result.json").read_text())["robots"]
    for s in snaps:
        assert len(s["mapping_rmse"]) == robots
        assert s["mapping_rmse_mean"] == pytest.approx(sum(s["mapping_rmse"].values()) / robots)
    for t in ("1", "2"):
        with Image.open(out / f"snapshot_t{t}.png") as im:
            assert im.size[0] > 800


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["run", "cas2"], "unknown scenario 'cas2'"),
        (["run", "case2", "--alpha", "1.5"], "--alpha: must be a number in [0, 1] or 'auto'"),
        (["run", "case2", "--alpha", "adaptive"], "(got 'adaptive')"),
        (["scenarios", "generate", "huge"], "unknown family 'huge'"),
        (["scenarios", "generate"], "needs a family"),
        (["run", "gen:large:x"], "the seed must be an integer >= 0"),
        (["run", "case2", "--robots", "0"], "--robots: must be an integer >= 1"),
        (["run", "case2", "--fault", "loss=2"], "loss"),
        (["run", "case2", "--policy", "nope"], "unknown policy 'nope'"),
        (["run", "case2", "--param", "bogus=1"], "bogus"),
        (["run", "case2", "--clock", "sundial"], "invalid choice"),
        (["run", "case2", "--snapshot-at", "5,,9"], "--snapshot-at: must be comma-separated"),
        (["run", "case2", "--snapshot-at", "-1"], "must be a finite number >= 0 (got '-1')"),
        (["run", "case2", "--snapshot-at", "5,100"], "--snapshot-at: 100 not before"),
        (["run", "case2", "--snapshot-at", "5", "--clock", "wall"], "needs the virtual clock"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, needle, capsys):
    code = main(args)
    err = capsys.readouterr().err
    assert code == 2
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("error: ")
    assert needle in lines[0]


def test_usage_errors_exit_2_from_the_console_script():
    p = run_swarm("run", "case2", "--clock", "sundial")
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "usage" not in p.stderr


def test_malformed_toml_names_file_and_exits_2(tmp_path: Path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n[arena]\nbounds = [[0, 1], [0, 1]\n')
    p = run_swarm("run", str(bad))
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and "bad.toml" in p.stderr and "Traceback" not in p.stderr


def test_invalid_field_value_names_field_and_value(tmp_path: Path):
    text = (Path(__file__).parents[2] / "scenarios" / "builtin" / "case2.toml").read_text()
    bad = tmp_path / "slow.toml"
    bad.write_text(text.replace("speed = 0.1", "speed = -0.1"))
    p = run_swarm("run", str(bad))
    assert p.returncode == 2
    assert "slow.toml" in p.stderr and "robots.speed" in p.stderr and "-0.1" in p.stderr


def test_scenarios_list_and_show():
    p = run_swarm("scenarios", "--json")
    names = [s["name"] for s in json.loads(p.stdout)]
    assert {"case1", "case2", "case3", "case4"} <= set(names)
    p = run_swarm("scenarios", "show", "case4", "--json")
    info = json.loads(p.stdout)
    assert len(info["local_maxima"]) == 5
    assert info["source"]["value"] == pytest.approx(1.40, abs=0.01)


def test_scenarios_generate_prints_or_writes_the_toml(tmp_path: Path):
    from scenarios import load_scenario, parse_scenario

    p = run_swarm("scenarios", "generate", "large", "--seed", "7")
    assert p.returncode == 0, p.stderr
    assert p.stdout.startswith("# swarm scenarios generate large --seed 7; also loadable as")
    assert parse_scenario(p.stdout) == load_scenario("gen:large:7")
    out = tmp_path / "field.toml"
    args = ["--seed", "3", "--arena", "12", "--out", str(out)]
    p = run_swarm("scenarios", "generate", "small", *args)
    assert p.returncode == 0 and p.stdout == "" and "wrote" in p.stderr
    s = load_scenario(out)
    assert s == load_scenario("gen:small:3:12") and s.arena.bounds == ((-6.0, 6.0), (-6.0, 6.0))
    p = run_swarm("scenarios", "show", "gen:small:3", "--json")
    assert len(json.loads(p.stdout)["local_maxima"]) >= 2


def test_run_with_alpha_auto_and_fixed(capsys):
    assert main(["run", "smoke", "--alpha", "auto", "--json", "--quiet"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["alpha"] == "auto" and r["success"] and r["bound_s"] > 0
    assert main(["run", "smoke", "--alpha", "0.3", "--json", "--quiet"]) == 0
    assert json.loads(capsys.readouterr().out)["alpha"] == 0.3


def test_policies_lists_bayes_swarm_and_baselines():
    p = run_swarm("policies")
    names = p.stdout.split()
    assert {"bayes-swarm", "random-walk", "levy-walk", "exhaustive", "pso"} <= set(names)


def test_closed_stdout_ends_quietly():
    # `swarm scenarios | head -0`: the reader is gone before the listing is written
    p = subprocess.Popen(
        [sys.executable, "-m", "swarm.cli", "scenarios", "show", "case4", "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    p.stdout.close()
    _, err = p.communicate(timeout=60)
    assert p.returncode == 141, err
    assert b"Traceback" not in err


def _smoke_with(tmp_path: Path, name: str, old: str, new: str) -> str:
    from importlib import resources

    text = resources.files("scenarios").joinpath("builtin", "smoke.toml").read_text()
    assert old in text
    path = tmp_path / name
    path.write_text(text.replace(old, new))
    return str(path)


@pytest.mark.parametrize(
    ("make_args", "status", "needle"),
    [
        # bad input: exit 2, found before any work starts
        (lambda d: ["agents", "case2", "--connect", "127.0.0.1:7447", "--run", "r", "--robots",
                    "0"], 2, "has no protocol; write it as 'tcp/127.0.0.1:7447'"),
        (lambda d: ["hub", "--listen", "tls/127.0.0.1:0"], 2, "TLS endpoints need certificates"),
        (lambda d: ["run", _smoke_with(d, "deep.toml", "[mission]",
                    "nest = " + "[" * 5000 + "]" * 5000 + "\n[mission]")], 2, "nested too deeply"),
        (lambda d: ["run", _smoke_with(d, "rate.toml", "sample_rate = 1.0",
                    "sample_rate = 1e9")], 2, "robots.sample_rate: gives 1e+10 samples per leg"),
        (lambda d: ["run", "case2", "--param", "alpha=1.5"], 2,
         "'alpha' must be a number in [0, 1] or 'auto'"),
        # a run that failed: exit 1
        (lambda d: ["agents", "case2", "--connect", "tcp/127.0.0.1:9", "--run", "r", "--robots",
                    "0"], 1, "no hub answers at tcp/127.0.0.1:9"),
        (lambda d: ["sim", "case2", "--connect", "tcp/127.0.0.1:9", "--run", "r"], 1,
         "no hub answers"),
    ],
)  # fmt: skip
def test_expected_failures_are_one_error_line(tmp_path: Path, make_args, status, needle):
    p = run_swarm(*make_args(tmp_path), timeout=60)
    assert p.returncode == status, p.stderr
    lines = [line for line in p.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), p.stderr
    assert needle in lines[0] and "Traceback" not in p.stderr
