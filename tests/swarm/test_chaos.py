"""Chaos: parts of a mission across processes are killed, restarted, started late or out of
order, and the mission either goes on unchanged or ends cleanly with a non-zero status.

Real processes (``swarm hub``, ``swarm sim``, ``swarm agents``, ``swarm run``) on loopback,
bounded in time. Each probe is one of issue 10's: the behaviour before the fix is in the test's
docstring, the one asserted is the fix.
"""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from swarm.cli import main
from swarm.errors import PartLost
from swarm.mission import External, run_mission
from swarm.testing import assert_same_result, assert_same_run, new_run_id
from tests.swarm.conftest import make_spec
from transport.bus import BusConfig

pytestmark = pytest.mark.timeout(120)


def _reference(tmp_path: Path, case: str, seed: int, *extra: str) -> tuple[dict, Path]:
    out = tmp_path / "reference"
    argv = ["run", case, "--seed", str(seed), "--quiet", "--json", "--out", str(out), *extra]
    assert main(argv) == 0
    return json.loads((out / "result.json").read_text()), out


async def _wait_for_mission_time(endpoint: str, run: str, t: float) -> float:
    """Follow the run as an observer until a leg starts at or after mission time ``t``; returns
    that leg's start."""
    from transport.bus import Bus
    from transport.messages import Leg
    from transport.observe import MissionObserver

    async with await Bus.open(BusConfig.client([endpoint])) as bus:
        observer = MissionObserver(bus, run, streams=("sim/leg",))

        async def follow() -> float:
            async for item in observer:
                if isinstance(item.message, Leg) and item.message.t_start >= t:
                    return float(item.message.t_start)
            raise AssertionError("the mission ended first")

        seen = await asyncio.wait_for(follow(), 60)
        observer.close()
        return seen


@pytest.mark.slow
def test_hub_sigkill_and_restart_mid_mission_gives_the_undisturbed_result(
    tmp_path: Path, spawn_hub, spawn_simulator, spawn_agents
):
    """Before: ``reason aborted``, ``t_end_s`` = t_max, the simulator in ``lost_robots``,
    agents hung. After: the mission rides out the outage and its result, leg trace and message
    log are the undisturbed ones, bit for bit."""
    want, ref_dir = _reference(tmp_path, "case1", 1)
    hub = spawn_hub()
    out = tmp_path / "across"
    # A run id as long as the generated ones: every message carries it (bytes_sent).
    run = new_run_id("case1", 1)
    sim = spawn_simulator(hub.endpoint, "case1", run, seed=1, out=out)
    agents = spawn_agents(hub.endpoint, "case1", run, robots="0-4", seed=1)
    # Kill the hub once the mission is well under way (a robot's leg starts after 100 s of
    # mission time, of ~235), wherever the machine's load puts that in wall time.
    asyncio.run(_wait_for_mission_time(hub.endpoint, run, 100.0))
    hub.restart(delay_s=1.0)  # SIGKILL, then the same endpoint again
    assert sim.wait(90) == 0, sim.tail()
    assert agents.wait(30) == 0, agents.tail()
    assert "the hub is unreachable" in sim.stderr  # the outage happened while the mission ran
    assert_same_result(json.loads((out / "result.json").read_text()), want)
    assert_same_run(out, ref_dir)  # and the traces, decisions and maps, line for line


@pytest.mark.slow
@pytest.mark.parametrize("clock", ["virtual", "wall"])
def test_a_killed_simulator_makes_the_agents_exit_non_zero(
    clock: str, swarm_hub, spawn_simulator, spawn_agents
):
    """Before: agents logged nothing and exited 0 after 611 s (virtual), or kept moving blind
    past t_max (wall). After: they exit non-zero within the grace period plus a few seconds."""
    options = {"clock": clock, "speed": 2.0 if clock == "wall" else None}
    run = f"chaos-sim-{clock}"
    sim = spawn_simulator(swarm_hub, "case1", run, **options)
    agents = spawn_agents(swarm_hub, "case1", run, robots="0-4", **options)
    # Once the mission runs (a leg after 20 s of mission time, or 6 s on the wall clock, which
    # runs at twice real time: 3 s), whatever the load.
    asyncio.run(_wait_for_mission_time(swarm_hub, run, 6.0 if clock == "wall" else 20.0))
    assert sim.running() and agents.running()
    sim.kill()
    t0 = time.monotonic()
    status = agents.wait(40)
    waited = time.monotonic() - t0
    assert status != 0, agents.tail()
    assert waited < 10.0 + 8.0  # DEFAULT_GRACE_S for parts across machines, plus margin
    assert "error:" in agents.stderr and "went away" in agents.stderr


def _children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry.name))
    return out


def test_workers_do_not_outlive_a_killed_runner(swarm_processes):
    """Before: ``swarm run``'s workers were alive 60 s after its main process was SIGKILLed.
    After: they exit within a few seconds."""
    run = swarm_processes.start("run", "case4", "--processes", "2", "--quiet")
    deadline = time.monotonic() + 20
    workers: list[int] = []
    while time.monotonic() < deadline and len(workers) < 2:
        workers = [c for c in _children(run.pid) if c != run.pid]
        time.sleep(0.1)
    assert len(workers) >= 2, "the workers did not start"
    time.sleep(1.0)
    run.kill()
    deadline = time.monotonic() + 10
    alive = workers
    while alive and time.monotonic() < deadline:
        alive = [w for w in workers if Path(f"/proc/{w}").exists() and not _zombie(w)]
        time.sleep(0.2)
    assert alive == [], f"workers {alive} outlived the runner"


def _zombie(pid: int) -> bool:
    try:
        return (Path(f"/proc/{pid}") / "stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True


async def test_robots_that_never_join_fail_the_start_naming_them(swarm_hub):
    """Before: a robot that never joined stalled the runner until its 3600 s timeout. After:
    the start fails within the join timeout, naming the missing robots."""
    spec = make_spec("case2")
    t0 = time.monotonic()
    with pytest.raises(PartLost, match=r"participant\(s\) 0, 1, 2, 3, 4 did not join"):
        await run_mission(spec, External(BusConfig.client([swarm_hub])), join_timeout_s=2)
    assert time.monotonic() - t0 < 10


def test_a_worker_that_dies_before_joining_fails_the_start_at_once(tmp_path: Path):
    """A worker that cannot build its robots (here: a policy registered only in the runner's
    process) exits; the runner notices before the join timeout and names the missing robots."""
    script = tmp_path / "only_here.py"
    script.write_text(
        "import sys\n"
        "from agents.brain.baselines import RandomWalkPolicy\n"
        "from agents.policies import PolicyInfo, register_policy\n"
        "class Here(RandomWalkPolicy):\n"
        "    name = 'only-here'\n"
        "register_policy(PolicyInfo('only-here', Here, 'only here'))\n"
        "from swarm.cli import main\n"
        "sys.exit(main(['run', 'case2', '--policy', 'only-here', '--processes', '2', "
        "'--quiet']))\n"
    )
    t0 = time.monotonic()
    p = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=60, cwd=tmp_path
    )
    assert p.returncode == 1, p.stderr
    assert "exited with status" in p.stderr and "before its robots joined" in p.stderr
    assert time.monotonic() - t0 < 30


@pytest.mark.slow
def test_wall_clock_parts_started_apart_share_one_time_origin(
    swarm_hub, spawn_simulator, spawn_agents
):
    """Before: agent groups started 3 s apart travelled 1.4 m against 4.1 m and agents started
    before the simulator reported success with 2 m travelled. After: a start barrier and one
    epoch: every robot travels the same distance until the end."""
    options = {"clock": "wall", "speed": 10.0}
    spawn_agents(swarm_hub, "case2", "chaos-wall", robots="0-2", **options)
    time.sleep(3.0)  # the first group waits at the barrier: no simulator yet
    sim = spawn_simulator(swarm_hub, "case2", "chaos-wall", **options)
    time.sleep(3.0)
    spawn_agents(swarm_hub, "case2", "chaos-wall", robots="3-4", **options)
    assert sim.wait(60) == 0, sim.tail()
    result = sim.result()
    assert result.success, sim.tail()
    dist = result.distance_per_robot_m
    assert max(dist) - min(dist) < 0.5, dist  # all robots moved for the same mission time


@pytest.mark.slow
def test_a_late_joiner_is_refused_with_a_clear_error(swarm_hub, spawn_simulator, spawn_agents):
    options = {"clock": "wall"}
    spawn_simulator(swarm_hub, "case1", "chaos-late", **options)
    spawn_agents(swarm_hub, "case1", "chaos-late", robots="0-4", **options)
    asyncio.run(_wait_for_mission_time(swarm_hub, "chaos-late", 1.0))  # the mission runs
    late = spawn_agents(swarm_hub, "case1", "chaos-late", robots="4", **options)
    assert late.wait(30) == 1, late.tail()
    err = late.stderr
    assert "joined too late" in err and err.strip().splitlines()[-1].startswith("error: ")


@pytest.mark.slow
def test_hub_restart_on_the_wall_clock_is_an_outage_not_a_loss(
    spawn_hub, spawn_simulator, spawn_agents
):
    """Before: every robot was listed lost, decisions and messages 0, messages.csv empty, a
    hole in legs.csv. After: the mission goes on, the outage is in the result, nobody is lost."""
    hub = spawn_hub()
    run = "chaos-wall-hub"
    options = {"clock": "wall", "speed": 20.0, "t_max": 120.0}
    sim = spawn_simulator(hub.endpoint, "case1", run, **options)
    spawn_agents(hub.endpoint, "case1", run, robots="0-4", **options)
    asyncio.run(_wait_for_mission_time(hub.endpoint, run, 40.0))
    hub.restart(delay_s=1.0)  # SIGKILL, then the same endpoint again
    result = sim.json(90)
    assert sim.returncode == 0, sim.tail()
    assert result["status"] == "complete" and result["lost_robots"] == []
    assert result["outages"] and 30.0 < result["outages"][0]["t_s"] < result["t_end_s"]
    assert min(result["decisions"]) > 5 and result["messages_delivered"] > 50, (
        result["decisions"],
        result["outages"],
        sim.tail(),
    )


@pytest.mark.slow
def test_hub_restart_as_a_wall_clock_mission_ends_loses_no_robot(
    spawn_hub, spawn_simulator, spawn_agents
):
    """Before: the end was one put, lost while the hub was down, so the robots drove on and
    their process exited 1 when the simulator left; the end-of-mission collection gave up on a
    silent robot after four tries a second apart. After: the end is announced again until the
    runner closes and the collection waits out the outage: every robot reports, agents exit 0."""
    hub = spawn_hub()
    run = "chaos-wall-hub-end"
    speed, t_max = 20.0, 60.0
    options = {"clock": "wall", "speed": speed, "t_max": t_max}
    sim = spawn_simulator(hub.endpoint, "case1", run, **options)
    agents = spawn_agents(hub.endpoint, "case1", run, robots="0-4", **options)
    seen = asyncio.run(_wait_for_mission_time(hub.endpoint, run, 30.0))
    time.sleep(max(0.0, (t_max - 2.0 - seen) / speed))  # the outage spans the end
    hub.restart(delay_s=1.0)
    result = sim.json(90)
    assert sim.returncode == 0, sim.tail()
    assert result["status"] == "complete" and result["lost_robots"] == []
    assert None not in result["decisions"], result["decisions"]
    assert agents.wait(30) == 0, agents.tail()
