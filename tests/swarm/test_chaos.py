"""Chaos: parts of a mission across processes are killed, restarted, started late or out of
order, and the mission either goes on unchanged or ends cleanly with a non-zero status.

Real processes (``swarm hub``, ``swarm sim``, ``swarm agents``, ``swarm run``) on loopback,
bounded in time. Each probe is one of issue 10's: the behaviour before the fix is in the test's
docstring, the one asserted is the fix.
"""

from __future__ import annotations

import asyncio
import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from swarm.cli import main
from swarm.errors import PartLost
from swarm.mission import External, run_mission
from tests.swarm.conftest import make_spec
from transport.bus import BusConfig

pytestmark = pytest.mark.timeout(120)

COMPARED_AWAY = {"processes", "placement", "endpoints", "run_id"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _swarm(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "swarm.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _stop(*procs: subprocess.Popen) -> None:
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.communicate()


def _wait_exit(p: subprocess.Popen, timeout: float) -> tuple[int, str, str, float]:
    """``(exit status or -999 if it had to be killed, stdout, stderr, seconds waited)``."""
    t0 = time.monotonic()
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        out, err = p.communicate()
        return -999, out, err, time.monotonic() - t0
    return p.returncode, out, err, time.monotonic() - t0


def _hub(endpoint: str) -> subprocess.Popen:
    hub = _swarm("hub", "--listen", endpoint)
    deadline = time.monotonic() + 10
    port = int(endpoint.rsplit(":", 1)[1])
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return hub
        time.sleep(0.05)
    raise AssertionError("the hub did not start listening")


def _reference(tmp_path: Path, case: str, seed: int, *extra: str) -> tuple[dict, Path]:
    out = tmp_path / "reference"
    argv = ["run", case, "--seed", str(seed), "--quiet", "--json", "--out", str(out), *extra]
    assert main(argv) == 0
    return json.loads((out / "result.json").read_text()), out


async def _wait_for_mission_time(endpoint: str, run: str, t: float) -> None:
    """Follow the run as an observer until a leg starts at or after mission time ``t``."""
    from transport.bus import Bus
    from transport.messages import Leg
    from transport.observe import MissionObserver

    async with await Bus.open(BusConfig.client([endpoint])) as bus:
        observer = MissionObserver(bus, run, streams=("sim/leg",))

        async def follow() -> None:
            async for item in observer:
                if isinstance(item.message, Leg) and item.message.t_start >= t:
                    return

        await asyncio.wait_for(follow(), 60)
        observer.close()


def test_hub_sigkill_and_restart_mid_mission_gives_the_undisturbed_result(tmp_path: Path):
    """Before: ``reason aborted``, ``t_end_s`` = t_max, the simulator in ``lost_robots``,
    agents hung. After: the mission rides out the outage and its result, leg trace and message
    log are the undisturbed ones, bit for bit."""
    want, ref_dir = _reference(tmp_path, "case1", 1)
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    hub = _hub(endpoint)
    out = tmp_path / "across"
    # A run id as long as the generated ones: every message carries it (bytes_sent).
    common = ["case1", "--seed", "1", "--connect", endpoint, "--run", "case1-1-chaos0hub0"]
    sim = _swarm("sim", *common, "--json", "--out", str(out))
    agents = _swarm("agents", *common, "--robots", "0-4")
    try:
        # Kill the hub once the mission is well under way (a robot's leg starts after 100 s of
        # mission time, of ~235), wherever the machine's load puts that in wall time.
        asyncio.run(_wait_for_mission_time(endpoint, "case1-1-chaos0hub0", 100.0))
        hub.send_signal(signal.SIGKILL)
        hub.wait()
        time.sleep(1.0)
        hub = _hub(endpoint)
        status, _out, err, _ = _wait_exit(sim, 90)
        assert status == 0, err
        assert _wait_exit(agents, 30)[0] == 0
    finally:
        _stop(hub, sim, agents)
    assert "the hub is unreachable" in err  # the outage happened while the mission ran
    got = json.loads((out / "result.json").read_text())
    drop = COMPARED_AWAY | {"wall_time_s", "startup_s", "decision_ms_p50", "decision_ms_p95"}
    drop |= {"events_per_s", "outages", "provenance"}
    assert {k: v for k, v in got.items() if k not in drop} == {
        k: v for k, v in want.items() if k not in drop
    }
    for table in ("legs.csv", "messages.csv"):
        assert (out / table).read_text() == (ref_dir / table).read_text(), table


@pytest.mark.parametrize("clock", ["virtual", "wall"])
def test_a_killed_simulator_makes_the_agents_exit_non_zero(clock: str):
    """Before: agents logged nothing and exited 0 after 611 s (virtual), or kept moving blind
    past t_max (wall). After: they exit non-zero within the grace period plus a few seconds."""
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    hub = _hub(endpoint)
    common = ["case1", "--connect", endpoint, "--run", f"chaos-sim-{clock}", "--clock", clock]
    if clock == "wall":
        common += ["--speed", "2"]
    sim = _swarm("sim", *common)
    agents = _swarm("agents", *common, "--robots", "0-4")
    try:
        # Once the mission runs (a leg after 20 s of mission time), whatever the load.
        asyncio.run(_wait_for_mission_time(endpoint, f"chaos-sim-{clock}", 20.0))
        assert sim.poll() is None and agents.poll() is None
        sim.send_signal(signal.SIGKILL)
        status, _out, err, waited = _wait_exit(agents, 40)
    finally:
        _stop(hub, sim, agents)
    assert status not in (0, -999), err
    assert waited < 10.0 + 8.0  # DEFAULT_GRACE_S for parts across machines, plus margin
    assert "error:" in err and "went away" in err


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


def test_workers_do_not_outlive_a_killed_runner():
    """Before: ``swarm run``'s workers were alive 60 s after its main process was SIGKILLed.
    After: they exit within a few seconds."""
    run = _swarm("run", "case4", "--processes", "2", "--quiet")
    try:
        deadline = time.monotonic() + 20
        workers: list[int] = []
        while time.monotonic() < deadline and len(workers) < 2:
            workers = [c for c in _children(run.pid) if c != run.pid]
            time.sleep(0.1)
        assert len(workers) >= 2, "the workers did not start"
        time.sleep(1.0)
        run.send_signal(signal.SIGKILL)
        run.wait()
        deadline = time.monotonic() + 10
        alive = workers
        while alive and time.monotonic() < deadline:
            alive = [w for w in workers if Path(f"/proc/{w}").exists() and not _zombie(w)]
            time.sleep(0.2)
        assert alive == [], f"workers {alive} outlived the runner"
    finally:
        _stop(run)


def _zombie(pid: int) -> bool:
    try:
        return (Path(f"/proc/{pid}") / "stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True


async def test_robots_that_never_join_fail_the_start_naming_them():
    """Before: a robot that never joined stalled the runner until its 3600 s timeout. After:
    the start fails within the join timeout, naming the missing robots."""
    spec = make_spec("case2")
    endpoint = [f"tcp/127.0.0.1:{_free_port()}"]
    from transport.bus import Bus

    async with await Bus.open(BusConfig.hub(endpoint)) as hub:
        t0 = time.monotonic()
        with pytest.raises(PartLost, match=r"participant\(s\) 0, 1, 2, 3, 4 did not join"):
            await run_mission(spec, External(BusConfig.client(hub.locators)), join_timeout_s=2)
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


def test_wall_clock_parts_started_apart_share_one_time_origin():
    """Before: agent groups started 3 s apart travelled 1.4 m against 4.1 m and agents started
    before the simulator reported success with 2 m travelled. After: a start barrier and one
    epoch: every robot travels the same distance until the end."""
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    hub = _hub(endpoint)
    common = ["case2", "--connect", endpoint, "--run", "chaos-wall", "--clock", "wall"]
    common += ["--speed", "10"]
    first = _swarm("agents", *common, "--robots", "0-2")
    procs = [hub, first]
    try:
        time.sleep(3.0)  # the first group waits at the barrier: no simulator yet
        sim = _swarm("sim", *common, "--json")
        procs.append(sim)
        time.sleep(3.0)
        second = _swarm("agents", *common, "--robots", "3-4")
        procs.append(second)
        status, out, err, _ = _wait_exit(sim, 60)
        assert status == 0, err
    finally:
        for p in procs[1:]:
            if p is not sim:
                _wait_exit(p, 20)
        _stop(*procs)
    result = json.loads(out) if out else None
    assert result is not None and result["success"], err
    dist = result["distance_per_robot_m"]
    assert max(dist) - min(dist) < 0.5, dist  # all robots moved for the same mission time


def test_a_late_joiner_is_refused_with_a_clear_error():
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    hub = _hub(endpoint)
    common = ["case1", "--connect", endpoint, "--run", "chaos-late", "--clock", "wall"]
    sim = _swarm("sim", *common)
    agents = _swarm("agents", *common, "--robots", "0-4")
    try:
        time.sleep(4.0)  # the barrier has opened and the mission runs
        late = _swarm("agents", *common, "--robots", "4")
        status, _out, err, _ = _wait_exit(late, 30)
    finally:
        _stop(hub, sim, agents)
    assert status == 1, err
    assert "joined too late" in err and err.strip().splitlines()[-1].startswith("error: ")


def test_hub_restart_on_the_wall_clock_is_an_outage_not_a_loss():
    """Before: every robot was listed lost, decisions and messages 0, messages.csv empty, a
    hole in legs.csv. After: the mission goes on, the outage is in the result, nobody is lost."""
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    hub = _hub(endpoint)
    run = "chaos-wall-hub"
    common = ["case1", "--connect", endpoint, "--run", run, "--clock", "wall", "--speed", "20"]
    common += ["--t-max", "120"]
    sim = _swarm("sim", *common, "--json")
    agents = _swarm("agents", *common, "--robots", "0-4")
    try:
        asyncio.run(_wait_for_mission_time(endpoint, run, 40.0))
        hub.send_signal(signal.SIGKILL)
        hub.wait()
        time.sleep(1.0)
        hub = _hub(endpoint)
        status, out, err, _ = _wait_exit(sim, 90)
        assert status == 0, err
    finally:
        _stop(hub, sim, agents)
    result = json.loads(out)
    assert result["status"] == "complete" and result["lost_robots"] == []
    assert result["outages"] and 30.0 < result["outages"][0]["t_s"] < result["t_end_s"]
    assert min(result["decisions"]) > 5 and result["messages_delivered"] > 50
