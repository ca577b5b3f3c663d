"""The testing kit (``swarm.testing``) and policies from outside the package.

The fixtures are the plugin's own (the package's ``pytest11`` entry point registers it for this
suite as for any other); a pytest run in a new interpreter checks that the plugin is cheap to
load and that it stops a test's processes when the test fails.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path

import pytest

from agents.errors import PolicyError
from agents.policies import POLICIES, get_policy, policy_for_class
from scenarios import load_scenario
from swarm.testing import (
    MissionRunner,
    assert_same_result,
    assert_same_run,
    result_diff,
    run_diff,
    run_swarm,
)
from swarm.testing.procs import swarm_env

pytestmark = pytest.mark.timeout(180)

POLICY_MODULE = '''
import numpy as np
from agents.brain import Decision, first_waypoint


class TowardsBest:
    """Head for the best observation known, then one sample spacing beyond it."""

    name = "towards-best"

    def __init__(self, arena, motion, *, seed, robot, n_robots, overshoot=1.0):
        self.arena, self.motion = arena, motion
        self.robot, self.n_robots, self.overshoot = robot, n_robots, overshoot

    def decide(self, state):
        reach = self.motion.speed_mps * state.horizon_s
        if len(state.y) == 0:
            return Decision(first_waypoint(
                self.robot, self.n_robots, state.position, self.motion.spread_deg,
                self.motion.speed_mps, state.horizon_s, self.arena))
        best = state.X[int(np.argmax(state.y))]
        leg = best - state.position
        d = float(np.hypot(*leg))
        if d < 1e-9:
            leg, d = np.array([1.0, 1.0]), 2 ** 0.5
        step = min(reach, d + self.overshoot * self.motion.speed_mps)
        return Decision(self.arena.clip(state.position + leg / d * step), expected_source=best)


class NoName(TowardsBest):
    name = ""


class NoDecide:
    name = "no-decide"

    def __init__(self, arena, motion, *, seed, robot, n_robots):
        pass


class BadSignature:
    name = "bad-signature"

    def __init__(self, arena):
        pass

    def decide(self, state):
        return None


NOT_A_CLASS = 3
'''


@pytest.fixture
def policy_module(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    """A module of policies outside the package, importable here and in spawned workers."""
    name = f"kit_policies_{os.getpid()}_{abs(hash(tmp_path)) % 10**6}"
    (tmp_path / f"{name}.py").write_text(POLICY_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield name
    for key in [k for k in POLICIES if k.startswith(f"{name}:")]:
        del POLICIES[key]
    sys.modules.pop(name, None)


# -- assert_same_result ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def smoke_results():
    runner = MissionRunner()
    return runner.sync("smoke", seed=1), runner.sync("smoke", seed=2)


def test_same_results_pass_and_the_varying_fields_are_left_out(smoke_results):
    a, _ = smoke_results
    b = a.model_copy(update={"wall_time_s": a.wall_time_s + 5, "run_id": "x", "processes": 4})
    assert_same_result(a, b)
    assert_same_result(a, json.loads(a.model_dump_json()))  # a result and its JSON
    assert result_diff(a.model_dump(mode="json"), b) == []


def test_a_difference_is_listed_per_field_with_full_floats_shortest_first(smoke_results):
    a, b = smoke_results
    nudged = a.model_copy(
        update={
            "t_end_s": math.nextafter(a.t_end_s, math.inf),
            "distance_per_robot_m": [*a.distance_per_robot_m[:-1], 0.1],
        }
    )
    lines = result_diff(a, nudged)
    assert lines == sorted(lines, key=lambda s: (len(s), s)) and len(lines) == 2
    assert f"t_end_s: {a.t_end_s!r} != {nudged.t_end_s!r}" in lines[0] + lines[1]
    assert any(line.startswith("distance_per_robot_m[2]: ") for line in lines)
    with pytest.raises(AssertionError, match=r"differ in 2 field\(s\)(.|\n)*t_end_s: "):
        assert_same_result(a, nudged)
    assert_same_result(a, nudged, ignore=["t_end_s", "distance_per_robot_m"])
    assert len(result_diff(a, b)) > 3  # another seed: another mission
    assert "seed: 1 != 2" in result_diff(a, b)


# -- assert_same_run / swarm diff -------------------------------------------------------------


@pytest.fixture(scope="module")
def smoke_folders(tmp_path_factory) -> tuple[Path, Path, Path]:
    """A smoke mission (with a snapshot, so every data file is written) in one process and
    across two, and another seed's."""
    from swarm.cli import main

    root = tmp_path_factory.mktemp("runs")
    common = ["run", "smoke", "--snapshot-at", "5", "--quiet", "--json"]
    for name, more in [("one", ["--seed", "1"]), ("two", ["--seed", "1", "--processes", "2"]),
                       ("other", ["--seed", "2"])]:  # fmt: skip
        assert main([*common, *more, "--out", str(root / name)]) == 0
    return root / "one", root / "two", root / "other"


def _copy(folder: Path, to: Path) -> Path:
    import shutil

    return Path(shutil.copytree(folder, to))


def test_one_mission_in_two_placements_is_the_same_run_in_every_data_file(smoke_folders):
    one, two, _ = smoke_folders
    names = {"result.json", "scenario.toml", "legs.csv", "messages.csv", "decisions.csv",
             "snapshots.json", "knowledge.npz"}  # fmt: skip
    assert names <= {p.name for p in one.iterdir()}  # all of them are compared below
    assert run_diff(one, two) == []
    assert_same_run(one, two)


def test_a_run_diff_names_the_file_the_line_and_the_values(smoke_folders, tmp_path):
    import numpy as np

    one, _, other = smoke_folders
    b = _copy(one, tmp_path / "b")
    legs = (b / "legs.csv").read_text().splitlines()
    legs[3] = legs[3].replace(",", ";", 1)
    (b / "legs.csv").write_text("\n".join(legs) + "\n")
    with np.load(b / "knowledge.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays["std"] = arrays["std"].copy()
    arrays["std"].flat[7] += 1.0
    np.savez(b / "knowledge.npz", **arrays)
    (b / "decisions.csv").unlink()
    lines = run_diff(one, b)
    assert lines[0] == f"legs.csv line 4: {legs[3].replace(';', ',', 1)!r} != {legs[3]!r}"
    assert lines[1] == f"legs.csv: 1 of {len(legs)} lines differ"
    assert lines[2].startswith("decisions.csv: only in a")
    assert lines[3].startswith("knowledge.npz: 'std' differs in 1 of ")
    assert "largest |b - a| = 1.0" in lines[3] and len(lines) == 4
    with pytest.raises(AssertionError, match="differ \\(4 line"):
        assert_same_run(one, b)
    other_lines = run_diff(one, other)
    assert "result.json: seed: 1 != 2" in other_lines
    assert any(line.startswith("messages.csv: ") for line in other_lines)
    # at most `limit` lines per file, then the count
    assert sum(line.startswith("legs.csv line") for line in run_diff(one, other, limit=2)) <= 2


def test_run_diff_refuses_a_folder_without_a_result_and_ignores_result_fields(
    smoke_folders, tmp_path
):
    one, _, _ = smoke_folders
    with pytest.raises(ValueError, match="not a mission folder"):
        run_diff(one, tmp_path)
    b = _copy(one, tmp_path / "b")
    result = json.loads((b / "result.json").read_text())
    result["mapping_rmse"] += 1.0
    (b / "result.json").write_text(json.dumps(result))
    assert [line.split(":")[1] for line in run_diff(one, b)] == [" mapping_rmse"]
    assert run_diff(one, b, ignore=["mapping_rmse"]) == []


def test_swarm_diff_exits_0_when_same_1_when_not_and_2_for_a_non_mission(
    smoke_folders, tmp_path, capsys
):
    from swarm.cli import main

    one, two, other = smoke_folders
    assert main(["diff", str(one), str(two)]) == 0
    assert "same: result.json, scenario.toml, legs.csv" in capsys.readouterr().err
    assert main(["diff", str(one), str(other)]) == 1
    assert "result.json: seed: 1 != 2" in capsys.readouterr().out.splitlines()
    assert main(["diff", str(one), str(other), "--json", "--ignore", "seed"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["same"] is False and "knowledge.npz" in out["compared"]
    assert not any(line.startswith("result.json: seed:") for line in out["differences"])
    assert "scenario.toml line 3: 'seed = 1' != 'seed = 2'" in out["differences"]
    assert main(["diff", str(one), str(tmp_path)]) == 2
    assert "not a mission folder" in capsys.readouterr().err


def test_ignore_refuses_a_field_neither_result_has(smoke_results):
    a, _ = smoke_results
    with pytest.raises(ValueError, match="no field 'sucess'"):
        result_diff(a, a, ignore=["sucess"])
    with pytest.raises(TypeError, match="MissionResult or a dict"):
        result_diff(a, [1, 2])
    nan = {**a.model_dump(mode="json"), "mapping_rmse": float("nan")}
    assert_same_result(nan, dict(nan))  # NaN equals NaN here


# -- placements through the mission fixture ---------------------------------------------------


@pytest.mark.slow
async def test_a_mission_on_a_running_hub_matches_one_process(mission, swarm_hub):
    """The acceptance check of the kit, in our own suite: ``mission`` in this process, then
    on ``swarm_hub`` with two spawned workers, and on the hub with the robots here."""
    here = await mission("smoke", seed=4)
    workers = await mission("smoke", seed=4, hub=swarm_hub, processes=2)
    clients = await mission("smoke", seed=4, hub=swarm_hub)
    assert here.success and workers.placement == "workers-on-hub" and workers.processes == 2
    assert workers.endpoints == [swarm_hub] == clients.endpoints
    assert_same_result(here, workers)
    assert_same_result(here, clients)
    assert len(mission.outcomes) == 3 and mission.last_outcome.end is not None


def test_mission_runs_from_a_plain_test_too(mission):
    result = mission.sync("smoke", seed=0, faults={"loss": 0.3})
    assert result.dropped_by_cause.get("loss", 0) > 0 and result.faults == {"loss": 0.3}


async def test_processes_of_a_scenario_object_match_the_runner(
    mission, swarm_hub, spawn_simulator, spawn_agents
):
    """A scenario object (not a built-in) goes to the processes as a TOML file."""
    scenario = load_scenario("smoke").with_overrides(robots=2, t_max=40.0)
    sim = spawn_simulator(swarm_hub, scenario, seed=3)
    agents = spawn_agents(swarm_hub, scenario, sim.run, seed=3)
    across = sim.result()
    assert agents.wait(30) == 0, agents.tail()
    assert across.robots == 2
    assert_same_result(await mission(scenario, seed=3), across)


# -- policies from outside the package ----------------------------------------------------------


async def test_a_policy_by_import_path_runs_in_spawned_workers_too(mission, policy_module):
    path = f"{policy_module}:TowardsBest"
    here = await mission("smoke", seed=1, policy=path, params={"overshoot": 2.0})
    assert here.policy == path and here.success
    info = get_policy(path)
    assert (info.origin, info.third_party, info.label) == ("import-path", True, "towards-best")
    assert info.params == {"overshoot": 1.0}
    across = await mission("smoke", seed=1, policy=path, params={"overshoot": 2.0}, processes=2)
    assert_same_result(here, across)


async def test_a_policy_class_is_registered_under_its_import_path(mission, policy_module):
    module = sys.modules.get(policy_module) or __import__(policy_module)
    result = await mission("smoke", seed=1, policy=module.TowardsBest)
    assert result.policy == f"{policy_module}:TowardsBest"
    assert policy_for_class(module.TowardsBest).name == result.policy
    from agents.brain.baselines import RandomWalkPolicy

    assert policy_for_class(RandomWalkPolicy).name == "random-walk"  # a built-in keeps its name

    class Local(module.TowardsBest):
        pass

    with pytest.raises(ValueError, match="defined in a function, so another process cannot"):
        await mission("smoke", policy=Local, processes=2)


@pytest.mark.parametrize(
    ("attr", "message"),
    [
        ("Nope", r"has no attribute 'Nope'"),
        ("TowardBest", r"did you mean 'TowardsBest'\?"),
        ("NOT_A_CLASS", r"expected a class, got a value of type 'int'"),
        ("NoName", r"NoName has no 'name'"),
        ("NoDecide", r"has no decide\(state\) method"),
        ("BadSignature", r"must accept arena, motion, seed, robot, n_robots \(missing motion"),
    ],
)
def test_an_import_path_that_is_not_a_policy_is_a_clear_error(policy_module, attr, message):
    with pytest.raises(PolicyError, match=rf"policy '{policy_module}:{attr}': .*{message}"):
        get_policy(f"{policy_module}:{attr}")


@pytest.mark.parametrize(
    ("name", "message"),
    [
        ("no_such_pkg.policy:Cls", r"cannot import 'no_such_pkg.policy' \(No module named "),
        ("pkg.mod:", r"must be 'package.module:Class' \(got 'pkg.mod:'\)"),
        ("pkg-x.mod:Cls", r"must be 'package.module:Class'"),
        ("nope", r"unknown policy 'nope'; known: .*bayes-swarm.*'package.module:Class'"),
    ],
)
def test_a_bad_policy_name_is_a_clear_error(name: str, message: str):
    with pytest.raises(PolicyError, match=message):
        get_policy(name)


def test_the_cli_takes_an_import_path_and_names_what_failed():
    p = run_swarm("run", "smoke", "--policy", "no_such_pkg.policy:Cls", "--quiet")
    assert p.returncode == 2
    assert p.stderr.strip().splitlines() == [
        "error: smoke: policy 'no_such_pkg.policy:Cls': cannot import 'no_such_pkg.policy' "
        "(No module named 'no_such_pkg'); is its package installed in this environment "
        "(pip install ...)?"
    ]
    p = run_swarm("run", "smoke", "--policy", "a:b:c", "--quiet")
    assert p.returncode == 2 and "'package.module:Class'" in p.stderr


def _fake_distribution(site: Path) -> None:
    """An installed distribution with two ``swarm.policies`` entry points, one broken: what
    ``pip install`` of a third-party package leaves in site-packages."""
    info = site / "kitdemo-0.1.dist-info"
    info.mkdir(parents=True)
    (site / "kitdemo_policy.py").write_text(POLICY_MODULE)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: kitdemo\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[swarm.policies]\n"
        "towards-best = kitdemo_policy:TowardsBest\n"
        "broken = kitdemo_missing:Cls\n"
        "pso = kitdemo_policy:TowardsBest\n"
    )


@pytest.mark.slow
def test_entry_point_policies_are_listed_and_run(tmp_path: Path):
    site = tmp_path / "site"
    _fake_distribution(site)
    path = os.pathsep.join(p for p in (str(site), swarm_env().get("PYTHONPATH")) if p)
    env = {"PYTHONPATH": path}
    p = run_swarm("policies", "--json", env=env)
    assert p.returncode == 0, p.stderr
    rows = {r["name"]: r for r in json.loads(p.stdout)}
    demo = rows["towards-best"]
    assert (demo["origin"], demo["third_party"], demo["class"]) == (
        "entry-point",
        True,
        "kitdemo_policy:TowardsBest",
    )
    assert demo["params"] == {"overshoot": 1.0} and rows["bayes-swarm"]["third_party"] is False
    assert "cannot import 'kitdemo_missing'" in rows["broken"]["error"]
    pso = [r for r in json.loads(p.stdout) if r["name"] == "pso"]
    assert [r["origin"] for r in pso] == ["built-in"]  # listed once, as itself
    assert (
        "warning: policy 'pso' not available: entry point 'pso' of package 'kitdemo' is "
        "shadowed by the built-in policy of that name"
    ) in p.stderr
    assert "warning: policy 'broken' not available" in p.stderr
    table = run_swarm("policies", env=env)
    assert "third-party: entry-point" in table.stdout
    run = run_swarm("run", "smoke", "--policy", "towards-best", "--json", "--quiet", env=env)
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout)["policy"] == "towards-best"
    bad = run_swarm("run", "smoke", "--policy", "broken", "--quiet", env=env)
    assert bad.returncode == 2
    assert "policy 'broken' (entry point of package 'kitdemo'): cannot import" in bad.stderr


# -- the plugin in a test run of its own --------------------------------------------------------

INNER_TEST = """
import os
import sys

HEAVY = ("zenoh", "numpy", "pydantic", "swarm.mission", "transport.bus", "agents.policies")


def test_unrelated_runs_with_the_plugin_loaded_but_no_runtime():
    assert "swarm.testing.plugin" in sys.modules
    assert [m for m in HEAVY if m in sys.modules] == []


def test_fails_with_a_hub_running(spawn_hub):
    hub = spawn_hub()
    with open(os.environ["KIT_PID_FILE"], "w") as f:
        f.write(str(hub.pid))
    assert hub.running()
    raise AssertionError("on purpose")
"""


def test_the_plugin_loads_cheaply_and_stops_processes_of_a_failed_test(tmp_path: Path):
    """A suite of its own: the plugin is there (an entry point) and loads nothing heavy for a
    test that uses no fixture of it; a process started by a test that fails is stopped."""
    (tmp_path / "test_inner.py").write_text(textwrap.dedent(INNER_TEST))
    pid_file = tmp_path / "hub.pid"
    env = {**swarm_env(), "KIT_PID_FILE": str(pid_file)}
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-q"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert run.returncode == 1 and "1 failed, 1 passed" in run.stdout, run.stdout
    assert "on purpose" in run.stdout
    assert "--- hub (exit" in run.stdout  # the processes' report, shown with the failure
    pid = int(pid_file.read_text())
    assert not Path(f"/proc/{pid}").exists() or _zombie(pid), "the hub outlived its test"


def _zombie(pid: int) -> bool:
    try:
        return (Path(f"/proc/{pid}") / "stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True


# -- random missions across placements (swarm.testing.fuzz) -------------------------------------


def test_random_missions_repeat_by_seed_stay_in_their_ranges_and_are_valid_runs(capsys):
    from swarm.cli import main
    from swarm.testing.fuzz import random_mission

    missions = [random_mission(s, robots=(2, 6), t_max=(20.0, 80.0)) for s in range(30)]
    assert missions[3] == random_mission(3, robots=(2, 6), t_max=(20.0, 80.0))
    assert len({m.args for m in missions}) == 30
    faults = [a.split("=")[0] for m in missions for a in m.args[m.args.index("--policy") :]
              if "=" in a]  # fmt: skip
    assert {"latency", "jitter", "loss", "burst", "range", "partition", "blackout",
            "crash"} <= set(faults)  # fmt: skip
    for m in missions:
        opts = dict(zip(m.args[1::2], m.args[2::2], strict=False))
        n, t_max = int(opts["--robots"]), float(opts["--t-max"])
        assert 2 <= n <= 6 and 20.0 <= t_max <= 80.0
        for crash in [a for a in m.args if a.startswith("crash=")]:
            robot, t = crash.removeprefix("crash=").split("@")
            assert int(robot) < n and 0 < float(t) < t_max
        assert main(["run", *m.args, "--dry-run"]) == 0, str(m)  # a run would accept it
    capsys.readouterr()
    only = random_mission(1, faults=["crash"], policies=["pso"], scenarios=["case2"])
    assert only.args[0] == "case2" and "pso" in only.args
    assert all(a.startswith("crash=") for a in only.args if "=" in a)
    with pytest.raises(ValueError, match="unknown kind 'lag'"):
        random_mission(0, faults=["lag"])


def test_a_failing_run_of_a_placement_check_names_its_command(tmp_path):
    from swarm.testing.fuzz import placement_diff

    with pytest.raises(RuntimeError, match=r"exit 2: .*swarm\.cli run no-such-scenario"):
        placement_diff(["no-such-scenario"], (0,), root=tmp_path)


@pytest.mark.slow
def test_random_missions_repeat_across_placements_in_every_data_file(tmp_path):
    from swarm.testing.fuzz import placement_diff, random_mission

    # 4: Bayes-Swarm with jitter, a partition, a blackout and a crash; 27: with a latency and
    # two robots crashing at one time (the setting of the race in docs/performance.md, Round 10;
    # that race depends on timing and is forced by its own test in tests/transport/test_clock.py)
    for seed in (4, 27):
        mission = random_mission(seed, robots=(3, 5), t_max=(20.0, 50.0))
        assert placement_diff(mission, (0, 2), root=tmp_path / str(seed)) == [], str(mission)


def test_a_campaign_runs_missions_until_its_time_is_up_and_keeps_only_what_differs(
    tmp_path, capsys
):
    from swarm.testing.fuzz import _campaign

    argv = ["--minutes", "0.0001", "--scenario", "smoke", "--robots", "2-3", "--t-max", "10",
            "--processes", "0,1", "--out", str(tmp_path)]  # fmt: skip
    assert _campaign(argv) == 0  # the time is up after the first mission
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("same     swarm run smoke --robots ") and "--t-max 10 " in out[0]
    assert out[-1] == "1 missions, 0 differed or failed (seeds 0..0)"
    assert list(tmp_path.iterdir()) == []  # a mission that agreed leaves nothing behind
    with pytest.raises(SystemExit) as bad:
        _campaign(["--robots", "5-3", "--out", str(tmp_path)])
    assert bad.value.code == 2
