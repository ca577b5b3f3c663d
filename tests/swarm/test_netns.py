"""Across machines for real: hub, simulator and two groups of agents in separate network
namespaces joined by veth pairs, so every message crosses a real network stack.

Needs root and ``ip netns``; skipped with the reason otherwise. The addresses are the test's own
hosts, inside namespaces this test creates and deletes.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import uuid

import pytest

from swarm.mission.result import assemble_result
from swarm.mission.runner import run_mission_sync
from tests.swarm.conftest import make_spec

PORT = 7447


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


def _netns_available() -> str | None:
    if os.geteuid() != 0:
        return "needs root to create network namespaces"
    if shutil.which("ip") is None:
        return "needs iproute2 ('ip')"
    probe = f"swprobe{uuid.uuid4().hex[:6]}"
    try:
        _ip("netns", "add", probe)
        _ip("netns", "del", probe)
    except (subprocess.CalledProcessError, subprocess.TimeoutExpired) as exc:
        return f"'ip netns add' is not permitted here ({exc})"
    return None


_SKIP = _netns_available()
pytestmark = [pytest.mark.netns, pytest.mark.skipif(_SKIP is not None, reason=_SKIP or "")]


@pytest.fixture
def hosts():
    """A hub namespace with one veth link to each of three host namespaces."""
    tag = uuid.uuid4().hex[:5]
    hub = f"sw{tag}hub"
    names = {"sim": f"sw{tag}sim", "a": f"sw{tag}a", "b": f"sw{tag}b"}
    made = []
    try:
        _ip("netns", "add", hub)
        made.append(hub)
        _ip("-n", hub, "link", "set", "lo", "up")
        addrs = {}
        for k, (role, ns) in enumerate(names.items(), start=1):
            _ip("netns", "add", ns)
            made.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
            h, c = f"v{tag}{k}h", f"v{tag}{k}c"
            _ip("link", "add", h, "type", "veth", "peer", "name", c)
            _ip("link", "set", h, "netns", hub)
            _ip("link", "set", c, "netns", ns)
            _ip("-n", hub, "addr", "add", f"10.213.{k}.1/24", "dev", h)
            _ip("-n", ns, "addr", "add", f"10.213.{k}.2/24", "dev", c)
            _ip("-n", hub, "link", "set", h, "up")
            _ip("-n", ns, "link", "set", c, "up")
            addrs[role] = f"tcp/10.213.{k}.1:{PORT}"
        yield hub, names, addrs
    finally:
        for ns in made:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)


def _spawn(ns: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        ["ip", "netns", "exec", ns, sys.executable, "-m", "swarm.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_mission_across_namespaces_matches_one_process(hosts):
    hub_ns, ns, addr = hosts
    # Same form and length as MissionSpec.new_run_id: every message carries the run id, so the
    # byte counts of the result depend on its length.
    run_id = f"case2-2-{uuid.uuid4().hex[:10]}"
    procs = []
    try:
        hub = _spawn(hub_ns, "hub", "--listen", f"tcp/0.0.0.0:{PORT}", "--insecure")
        procs.append(hub)
        time.sleep(1.5)  # a client opened before its hub listens fails at open
        assert hub.poll() is None, hub.stderr.read()
        common = ["case2", "--seed", "2", "--run", run_id]
        sim = _spawn(ns["sim"], "sim", *common, "--connect", addr["sim"], "--json")
        procs.append(sim)
        a = _spawn(ns["a"], "agents", *common, "--connect", addr["a"], "--robots", "0-2")
        b = _spawn(ns["b"], "agents", *common, "--connect", addr["b"], "--robots", "3-4")
        procs += [a, b]
        out, err = sim.communicate(timeout=150)
        assert sim.returncode == 0, err
        for p in (a, b):
            p.wait(timeout=30)
            assert p.returncode == 0, p.stderr.read()
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)
    remote = json.loads(out)
    local = assemble_result(run_mission_sync(make_spec("case2", seed=2))).comparable()
    remote = {k: v for k, v in remote.items() if k in local}
    local = json.loads(json.dumps(local))  # tuples -> lists, as in the JSON
    assert remote == local
