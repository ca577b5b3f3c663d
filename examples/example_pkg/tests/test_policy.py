"""Integration tests of GradientPolicy with the framework's testing kit.

Everything here comes from the installed packages: the fixtures (``mission``, ``swarm_hub``,
``spawn_simulator``, ``spawn_agents``) from the ``swarm.testing`` pytest plugin, which
installing bayes-swarm-zenoh registers; async tests run with pytest-asyncio
(``asyncio_mode = "auto"`` in pyproject.toml). Real Zenoh sessions on loopback, real processes.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from agents.brain import DecisionState, MotionSpec
from agents.policies import PolicyError, get_policy, make_policy
from swarm.testing import assert_same_result, run_swarm
from transport.geometry import Arena

from example_pkg.policy import GradientPolicy

PATH = "example_pkg.policy:GradientPolicy"


# -- the policy on its own: pure, no mission --------------------------------------------------


def test_a_decision_stays_inside_the_arena_and_within_reach():
    arena, motion = Arena([[0.0, 1.2], [0.0, 1.2]]), MotionSpec(speed_mps=0.1)
    policy = make_policy(PATH, arena, motion, robot=1, n_robots=3)
    rng = np.random.default_rng(0)
    X = rng.uniform(0.0, 1.2, size=(40, 2))
    state = DecisionState(
        robot=1, n_robots=3, position=np.array([0.3, 0.3]), X=X,
        y=np.exp(-np.sum((X - 0.9) ** 2, axis=1)), own_mask=np.ones(40, bool),
        peer_segments=np.empty((0, 2, 2)), horizon_s=10.0, decision_index=3,
    )  # fmt: skip
    waypoint = policy.decide(state).waypoint
    assert arena.contains(waypoint[None, :])[0]
    assert np.hypot(*(waypoint - state.position)) <= 0.1 * 10.0 + 1e-9


def test_a_bad_parameter_is_refused_with_its_name():
    arena = Arena([[0.0, 1.0], [0.0, 1.0]])
    with pytest.raises(PolicyError, match=r"'step_m' must be > 0 \(got 0\)"):
        make_policy(PATH, arena, MotionSpec(), params={"step_m": 0})


def test_the_entry_point_and_the_import_path_name_the_same_class():
    assert get_policy("gradient").cls is GradientPolicy
    assert get_policy(PATH).cls is GradientPolicy
    assert get_policy("gradient").third_party


# -- missions -----------------------------------------------------------------------------------


async def test_it_finds_the_source_on_smoke(mission):
    result = await mission("smoke", policy="gradient")
    assert result.success and result.reason == "found"
    assert result.completion_time_s < 30.0  # the source is 1.27 m away at 0.1 m/s
    assert result.policy == "gradient" and result.lost_robots == []


async def test_it_is_deterministic_across_placements(mission, swarm_hub):
    """One process, two spawned workers on the runner's own hub, and two workers on a hub
    that already runs: the same result, field for field (wall time and run identity aside)."""
    here = await mission("smoke", seed=3, policy=GradientPolicy)
    spawned = await mission("smoke", seed=3, policy=GradientPolicy, processes=2)
    on_hub = await mission("smoke", seed=3, policy=GradientPolicy, processes=2, hub=swarm_hub)
    assert here.policy == PATH  # a class is named by its import path
    assert (spawned.processes, on_hub.processes, on_hub.placement) == (2, 2, "workers-on-hub")
    assert_same_result(here, spawned)
    assert_same_result(here, on_hub)


async def test_it_survives_loss_and_a_crash(mission):
    """30 % of radio messages lost and the robot heading straight for the source crashed at
    5 s: the others still find it, and the faulty mission repeats exactly across processes."""
    faults = ["loss=0.3", "crash=1@5"]
    result = await mission("smoke", policy=GradientPolicy, faults=faults)
    assert result.success and result.lost_robots == [1] and result.found_by != 1
    assert result.dropped_by_cause.get("loss", 0) > 0
    across = await mission("smoke", policy=GradientPolicy, faults=faults, processes=2)
    assert_same_result(result, across)


async def test_agents_and_simulator_as_separate_processes(
    mission, swarm_hub, spawn_simulator, spawn_agents
):
    """``swarm sim`` and two ``swarm agents`` groups against one hub, as on three machines."""
    sim = spawn_simulator(swarm_hub, "smoke", policy="gradient", seed=2)
    spawn_agents(swarm_hub, "smoke", sim.run, robots="0-1", policy="gradient", seed=2)
    spawn_agents(swarm_hub, "smoke", sim.run, robots=[2], policy="gradient", seed=2)
    across = sim.result(timeout=120)
    assert across.success
    assert_same_result(await mission("smoke", policy="gradient", seed=2), across)


# -- the command line -------------------------------------------------------------------------


def test_swarm_run_takes_the_import_path_and_the_entry_point():
    by_path = run_swarm("run", "smoke", "--policy", PATH, "--json", "--quiet")
    by_name = run_swarm("run", "smoke", "--policy", "gradient", "--json", "--quiet")
    assert by_path.returncode == 0, by_path.stderr
    assert by_name.returncode == 0, by_name.stderr
    a, b = json.loads(by_path.stdout), json.loads(by_name.stdout)
    assert (a["policy"], b["policy"]) == (PATH, "gradient")
    assert_same_result(a, b, ignore=["policy"])


def test_swarm_policies_lists_it_as_third_party():
    out = run_swarm("policies", "--json")
    assert out.returncode == 0, out.stderr
    rows = {row["name"]: row for row in json.loads(out.stdout)}
    assert rows["gradient"]["class"] == PATH
    assert rows["gradient"]["third_party"] and rows["gradient"]["origin"] == "entry-point"
    assert set(rows["gradient"]["params"]) == {"step_m", "radius_m"}
