"""Missions end to end: real robots, simulator and virtual clock over real Zenoh sessions."""

from __future__ import annotations

import asyncio
import math
import multiprocessing as mp
import os
import signal
import statistics

import pytest

from swarm.mission.placement import split_robots
from swarm.mission.result import WALL_TIME_FIELDS, assemble_result
from swarm.mission.runner import run_mission, run_mission_sync
from tests.swarm.conftest import make_spec


def _result(spec, processes=0):
    return assemble_result(run_mission_sync(spec, processes), processes)


def test_split_robots_deals_the_ids_out_in_turn():
    assert split_robots(5, 2) == [[0, 2, 4], [1, 3]]
    assert split_robots(5, 3) == [[0, 3], [1, 4], [2]]
    assert split_robots(2, 5) == [[0], [1]]
    shares = split_robots(17, 4)
    assert sorted(i for share in shares for i in share) == list(range(17))
    assert [len(share) for share in shares] == [5, 4, 4, 4]


def test_case2_five_robots_finds_the_source():
    r = _result(make_spec("case2", robots=5, seed=0))
    assert r.success and r.reason == "found"
    assert r.alpha == "auto"  # the built-ins' default: the adaptive alpha
    # the straight-line bound: (|source - start| - eps) / V, and nothing beats it
    assert r.bound_s == pytest.approx((math.hypot(*r.source) - 0.05) / 0.1)
    assert r.bound_s <= r.completion_time_s <= 2.0 * r.bound_s  # per seed: see the spread below
    assert 0 < r.completion_time_s <= r.t_max_s and r.noise_std == 0.0
    assert r.found_by in range(5)
    assert r.lost_robots == []
    # Every robot decided more than once and shared its observations.
    assert min(r.decisions) >= 2
    assert r.messages_sent >= 5 * 2
    assert r.messages_delivered > 0 and r.messages_dropped == 0
    assert r.bytes_per_observation_codec == pytest.approx(6.0)
    assert r.mapping_rmse is not None and r.mapping_rmse < 0.2
    # g is the normalised mean latent std along the path: in (0, 1].
    assert 0.0 < r.knowledge_gain_mean <= 1.0


def test_case2_completion_over_seeds_stays_near_the_straight_line_bound():
    """How close to the bound one seed lands is chaotic (the last bit of the arithmetic moves it:
    seed 0 took 1.13x on an AVX2 machine, 1.47x on an AVX-512 one), so the quality is asserted on
    the spread: over seeds 0-5 the median is within 1.3x the bound and no seed takes 1.8x."""
    ratios = []
    for seed in range(6):
        r = _result(make_spec("case2", robots=5, seed=seed))
        assert r.success and r.reason == "found", seed
        ratios.append(r.completion_time_s / r.bound_s)
    assert all(1.0 <= q < 1.8 for q in ratios), ratios
    assert statistics.median(ratios) <= 1.3, ratios


@pytest.mark.slow
def test_same_seed_same_result_in_one_process_and_across_processes():
    base = _result(make_spec("case2", seed=3)).comparable()
    again = _result(make_spec("case2", seed=3)).comparable()
    assert again == base
    for processes in (2, 3):
        other = _result(make_spec("case2", seed=3), processes).comparable()
        ref = dict(base)
        assert other == ref, f"result differs with --processes {processes}"
    assert not (set(base) & WALL_TIME_FIELDS)


def test_different_seeds_give_different_missions():
    a = _result(make_spec("case2", seed=0))
    b = _result(make_spec("case2", seed=1))
    assert (a.completion_time_s, a.decisions, a.distance_m) != (
        b.completion_time_s,
        b.decisions,
        b.distance_m,
    )


def test_total_loss_delivers_nothing_and_robots_still_search():
    r = _result(make_spec("case2", faults=["loss=1.0"]))
    assert r.messages_delivered == 0
    assert r.messages_dropped == r.messages_received > 0
    assert set(r.dropped_by_cause) == {"loss"}
    assert min(r.decisions) >= 2  # each robot kept deciding alone
    assert r.distance_m > 0


def test_range_limit_drops_grow_as_range_shrinks():
    wide = _result(make_spec("case2", faults=["range=3.0"]))
    short = _result(make_spec("case2", faults=["range=0.4"]))
    assert wide.dropped_by_cause.get("range", 0) == 0
    assert short.dropped_by_cause.get("range", 0) > 0
    assert short.messages_delivered < wide.messages_delivered


def test_scheduled_crash_loses_the_robot_and_the_mission_goes_on():
    r = _result(make_spec("case2", faults=["crash=1@8"]))
    assert r.lost_robots == [1]
    assert r.reason in ("found", "timeout")
    # Robot 1 travelled 8 s at 0.1 m/s: its distance ends at the crash, not when the referee
    # last woke up (it used to stop at 4 s, the referee's own clock when the notice came).
    assert r.distance_per_robot_m[1] == pytest.approx(0.8, abs=1e-9)
    assert r.decisions[1] is None  # lost: its report never came, so no count
    assert all(d >= 2 for i, d in enumerate(r.decisions) if i != 1)


def test_scheduled_crash_is_deterministic_across_processes():
    a = _result(make_spec("case2", faults=["crash=3@15"])).comparable()
    b = _result(make_spec("case2", faults=["crash=3@15"]), 2).comparable()
    assert a == b


@pytest.mark.slow
@pytest.mark.timeout(180)
async def test_sigkill_of_a_worker_does_not_stop_the_mission():
    spec = make_spec("case4", robots=6, alpha=0.1, t_max=300.0)
    killed: list[int] = []

    def progress(t, _counters):
        if t > 40.0 and not killed:
            kids = sorted(mp.active_children(), key=lambda p: p.name)
            if kids:
                os.kill(kids[0].pid, signal.SIGKILL)
                killed.append(kids[0].pid)

    out = await asyncio.wait_for(run_mission(spec, 3, progress=progress), 150)
    r = assemble_result(out, 3)
    assert killed, "the mission ended before a worker could be killed"
    # Each worker hosts two robots (i and i + 3): exactly one pair is lost, the others went on.
    assert r.lost_robots in ([0, 3], [1, 4], [2, 5])
    assert r.reason in ("found", "timeout")
    survivors = [i for i in range(6) if i not in r.lost_robots]
    assert all(r.decisions[i] >= 3 for i in survivors)
    assert r.t_end_s > 40.0


async def test_two_missions_at_once_do_not_interfere():
    solo = assemble_result(await run_mission(make_spec("case2", seed=5))).comparable()
    a, b = await asyncio.gather(
        run_mission(make_spec("case2", seed=5)), run_mission(make_spec("case2", seed=5))
    )
    assert assemble_result(a).comparable() == solo
    assert assemble_result(b).comparable() == solo


def test_wall_clock_mission_completes():
    spec = make_spec("smoke")
    spec = type(spec)(scenario=spec.scenario, run=spec.run, clock="wall", speed=40.0)
    r = _result(spec)
    assert r.clock == "wall"
    assert r.reason in ("found", "timeout")
    assert sum(r.decisions) >= 3


def _trace(outcome) -> list[tuple]:
    """The ordered (t_start, robot, leg, start, end) trace of every leg the referee received."""
    rows = [
        (t0, robot, k, t1, tuple(a), tuple(b))
        for robot, track in outcome.simulator.tracks.items()
        for k, (t0, t1, a, b) in enumerate(track.legs)
    ]
    return sorted(rows)


@pytest.mark.slow
def test_whole_leg_trace_is_identical_across_placements():
    ref = _trace(run_mission_sync(make_spec("case2", seed=1)))
    assert len(ref) > 20
    for processes in (1, 3):
        assert _trace(run_mission_sync(make_spec("case2", seed=1), processes)) == ref


@pytest.mark.parametrize("policy", ["random-walk", "levy-walk", "exhaustive", "pso"])
def test_baselines_run_through_the_same_runtime_and_referee(policy):
    r = _result(make_spec("smoke", policy=policy, seed=2))
    assert r.policy == policy
    assert min(r.decisions) >= 2 and r.distance_m > 0
    assert r.messages_delivered > 0
    # Every robot answers the knowledge query with a GP of its data, even without a model of
    # its own, so the mapping error exists for every policy.
    assert r.mapping_rmse is not None and all(v is not None for v in r.mapping_rmse_per_robot)
    assert r.knowledge_gain_mean is None  # no acquisition, no g


@pytest.mark.timeout(60)
@pytest.mark.parametrize("name", ["smoke", "case2"])
def test_pure_exploration_never_stands_still(name):
    # alpha = 0 once produced zero-length legs decided again and again at one virtual instant.
    out = run_mission_sync(make_spec(name, alpha=0.0, seed=0))
    r = assemble_result(out)
    assert r.reason in ("found", "timeout")
    for track in out.simulator.tracks.values():
        assert all(t1 > t0 for t0, t1, _a, _b in track.legs)


def test_survivors_drop_a_dead_peers_plan_as_soon_as_the_clock_knows():
    # Robot 1 crashes at 8 s. Its last plan would only expire 30 s after its planned arrival
    # (~18 s), after this mission ends (~36 s): only the clock's death notice removes it.
    out = run_mission_sync(make_spec("case2", faults=["crash=1@8"]))
    survivors = [i for i in range(5) if i != 1]
    assert all(i in out.reports for i in survivors)
    for i in survivors:
        plans = out.reports[i].peer_segments()
        assert 1 not in plans, f"robot {i} still plans around the dead robot 1"
        assert set(plans) == {j for j in survivors if j != i}


def _with_snapshots(spec, times):
    import dataclasses

    return dataclasses.replace(spec, snapshot_times=tuple(times))


def test_knowledge_snapshots_change_nothing_and_repeat_across_processes():
    import numpy as np

    times = (0.0, 4.0, 14.0, 20.5, 90.0)  # 90 s is after the source is found: not taken
    plain_result = _result(make_spec("case2", seed=1))
    plain = plain_result.comparable()
    out = run_mission_sync(_with_snapshots(make_spec("case2", seed=1), times))
    got_result = assemble_result(out)
    got = got_result.comparable()
    t_end = out.end.t_end
    assert t_end < 90.0
    assert sorted(out.snapshots) == [t for t in times if t < t_end]
    # asking for knowledge changes nothing but the referee's own wake-ups, one per snapshot
    assert got_result.clock_events - plain_result.clock_events == len(out.snapshots)
    assert got == plain
    for replies in out.snapshots.values():
        assert sorted(replies) == list(range(5))
    # what a robot knows only grows: observations and decisions never go down over time
    for i in range(5):
        n_obs = [out.snapshots[t][i].n_obs for t in sorted(out.snapshots)]
        decisions = [out.snapshots[t][i].decisions for t in sorted(out.snapshots)]
        assert n_obs == sorted(n_obs) and decisions == sorted(decisions)
        assert n_obs[-1] > 0 and decisions[0] == 0 and decisions[-1] >= 2
    # the snapshot at t is the robots' state at t exactly, wherever the robots run
    other = run_mission_sync(_with_snapshots(make_spec("case2", seed=1), times), 2)
    for t, replies in out.snapshots.items():
        for i, k in replies.items():
            np.testing.assert_array_equal(other.snapshots[t][i].mean, k.mean)
            np.testing.assert_array_equal(other.snapshots[t][i].std, k.std)


def test_figures_draw_a_crashed_robot_only_as_far_as_it_went():
    import numpy as np

    out = run_mission_sync(make_spec("case2", faults=["crash=1@8"]))
    sim = out.simulator
    assert sim.stop_time(1) == 8.0 and sim.stop_time(0) == float("inf")
    legs = sim.legs_travelled(1)
    assert legs and legs[-1][1] <= 8.0 + 1e-12
    assert len(sim.tracks[1].legs) >= len(legs)
    path = sum(float(np.linalg.norm(b - a)) for _t0, _t1, a, b in legs)
    assert path == pytest.approx(assemble_result(out).distance_per_robot_m[1], abs=1e-9)
    assert sim.legs_travelled(0) == sim.tracks[0].legs.legs  # the living: every leg, untouched


def test_snapshots_skip_a_crashed_robot():
    out = run_mission_sync(_with_snapshots(make_spec("case2", faults=["crash=1@8"]), (5.0, 12.0)))
    assert sorted(out.snapshots[5.0]) == [0, 1, 2, 3, 4]
    assert sorted(out.snapshots[12.0]) == [0, 2, 3, 4]


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_every_robot_of_a_large_swarm_in_one_process_reports_its_knowledge():
    # 60 robots on one event loop: each answers the end-of-mission knowledge query with a GP fit
    # and a 100x100 prediction (~0.1-0.3 s); asked all at once, the last ones used to miss the
    # query timeout and vanished from the mapping error.
    spec = make_spec("smoke", robots=60, policy="random-walk", t_max=24.0)
    out = run_mission_sync(spec)
    assert sorted(out.knowledge) == list(range(60))
    r = assemble_result(out)
    assert len(r.mapping_rmse_per_robot) == 60 and None not in r.mapping_rmse_per_robot


@pytest.mark.slow
def test_a_snapshot_in_the_last_leg_leaves_a_baselines_final_map_alone():
    # a baseline has no GP of its own: the robot fits one on request, thinned around where it
    # is; a snapshot during the last leg must not leave a stale model for the final query
    # (few robots for long: each robot's final map is a GP fit; every robot's last leg began
    # before 119.5 s)
    spec = make_spec("case1", robots=4, policy="random-walk", t_max=120.0)
    plain = _result(spec).comparable()
    out = run_mission_sync(_with_snapshots(spec, (119.5,)))
    got = assemble_result(out).comparable()
    assert max(k.n_obs for k in out.snapshots[119.5].values()) > 400  # thinning is in play
    assert got == plain


def test_host_groups_follow_the_placement():
    from swarm.mission.placement import InProcess, SpawnedWorkers

    assert InProcess().groups([0, 1, 2, 4, 5], 6) == [[0, 1, 2, 4, 5]]
    assert SpawnedWorkers(3).groups([0, 1, 2, 4, 5], 6) == [[0], [1, 4], [2, 5]]
    assert SpawnedWorkers(2).groups([], 6) == []


@pytest.mark.timeout(180)
@pytest.mark.parametrize("faults", [["latency=0.5"], ["latency=1.5", "loss=0.2", "range=1.5"]])
def test_parallel_virtual_time_gives_the_sequential_result(faults):
    # With a radio latency the clock runs robots that cannot owe each other a frame at once;
    # in one process and across two the result is the one-at-a-time schedule's, made of the
    # same number of releases (the referee's were once fewer, and varied with placement).
    spec = make_spec("case2", seed=2, faults=faults)
    seq = assemble_result(run_mission_sync(spec, 0, parallel=False))
    one = _result(make_spec("case2", seed=2, faults=faults))
    two = _result(make_spec("case2", seed=2, faults=faults), 2)
    assert one.comparable() == seq.comparable() and two.comparable() == seq.comparable()
    assert one.clock_events == two.clock_events == seq.clock_events


def test_the_large_scenario_builds_with_lookahead_for_its_radio():
    from swarm.mission import build_mission_spec

    spec = build_mission_spec("large", robots=20)
    assert spec.faults.lookahead() == {"radio": 0.1} and spec.faults.range_m == 15.0


def test_message_log_heard_leaves_out_range_drops_and_off_leaves_out_all():
    # Same mission, same counters; the log keeps every row, every row but the range drops, none.
    faults = ["range=0.6", "loss=0.2"]

    def run(level):
        spec = make_spec("case2", seed=1, faults=faults, t_max=40.0,
                         updates={"mission.message_log": level})  # fmt: skip
        out = run_mission_sync(spec, 0)
        rows = sorted(row for rep in out.reports.values() for row in rep.message_events())
        return assemble_result(out).comparable(), rows

    ref, rows_all = run("all")
    heard, rows_heard = run("heard")
    off, rows_off = run("off")
    assert ref == heard == off
    assert {r.cause for r in rows_all} == {"range", "loss", ""}  # "": delivered
    assert rows_heard == [r for r in rows_all if r.cause != "range"]
    assert rows_off == []
