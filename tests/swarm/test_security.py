"""Identity and access, for real: certificates from ``swarm certs init``, a hub with mutual TLS and
access control, clients holding each role's certificate, and a mission across processes.

Every session is a real Zenoh session on loopback; the hub, the simulator and the agents of the
mission test are spawned ``swarm`` processes.
"""

from __future__ import annotations

import asyncio
import json
import multiprocessing
import os
import time
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.x509.oid import NameOID

from swarm.certs import init_certs, load_roles, role_files
from swarm.mission.result import assemble_result
from swarm.mission.runner import run_mission_sync
from swarm.testing import assert_same_result, run_swarm, start_hub
from tests.swarm.conftest import make_spec
from transport import keys
from transport.access import access_control
from transport.bus import Bus, BusConfig
from transport.bus_config import TlsFiles, is_loopback
from transport.codec import encode
from transport.errors import BusError, ConfigError
from transport.framing import frame
from transport.messages import Leg, Plan

SPAWN = multiprocessing.get_context("spawn")
RUN = "case2-2-5ec0e1ab1e"  # the length of a generated run id: byte counts depend on it


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("certs") / "mission"
    init_certs(d, [range(0, 3), range(3, 5)], hosts=["10.9.8.7", "hub.example"], viewers=1)
    return d


# -- the certificates -----------------------------------------------------------------------


def test_certs_init_makes_a_ca_and_one_certificate_per_role(tmp_path: Path):
    d = tmp_path / "c"
    p = run_swarm(
        "certs", "init", str(d), "--agents", "0-4", "--agents", "5-9", "--host", "10.1.2.3"
    )
    assert p.returncode == 0, p.stderr
    roles = json.loads((d / "roles.json").read_text())["roles"]
    assert roles["agents-0"] == {"kind": "agents", "robots": [0, 1, 2, 3, 4]}
    assert roles["agents-1"]["robots"] == [5, 6, 7, 8, 9]
    assert sorted(roles) == ["agents-0", "agents-1", "hub", "sim", "viewer-0"]
    assert (d / "ca.key").stat().st_mode & 0o777 == 0o600
    ca = x509.load_pem_x509_certificate((d / "ca.pem").read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for role in roles:
        assert (d / f"{role}.key").stat().st_mode & 0o777 == 0o600
        cert = x509.load_pem_x509_certificate((d / f"{role}.pem").read_bytes())
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == role
        assert cert.issuer == ca.subject
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert "localhost" in san.get_values_for_type(x509.DNSName)
        assert {str(ip) for ip in san.get_values_for_type(x509.IPAddress)} >= {
            "127.0.0.1",
            "10.1.2.3",
        }
        assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    again = run_swarm("certs", "init", str(d), "--agents", "0-4")
    assert again.returncode == 2 and "already holds a CA" in again.stderr
    overlap = run_swarm("certs", "init", str(tmp_path / "o"), "--agents", "0-4", "--agents", "4-6")
    assert overlap.returncode == 2 and "robot 4 is in two --agents groups" in overlap.stderr


def test_a_key_readable_by_others_is_refused(certs: Path, tmp_path: Path):
    key = tmp_path / "sim.key"
    key.write_bytes((certs / "sim.key").read_bytes())
    key.chmod(0o644)
    with pytest.raises(ConfigError, match="readable by others"):
        TlsFiles(ca=certs / "ca.pem", cert=certs / "sim.pem", key=key)


# -- who may connect ----------------------------------------------------------------------


async def _hub(certs: Path) -> Bus:
    acl = load_roles(certs).access_control()
    return await Bus.open(
        BusConfig.hub(["tls/127.0.0.1:0"], tls=role_files(certs, "hub"), access_control=acl)
    )


async def test_uninvited_clients_are_refused_at_connect(certs: Path, tmp_path: Path):
    other = tmp_path / "other"
    init_certs(other, [range(0, 5)])
    ca_only = tmp_path / "ca-only.json5"
    ca_only.write_text(
        json.dumps({"transport": {"link": {"tls": {"root_ca_certificate": str(certs / "ca.pem")}}}})
    )
    async with await _hub(certs) as hub:
        (ep,) = hub.locators
        port = ep.rsplit(":", 1)[1]
        refused = {
            "no certificate": BusConfig.client([ep], zenoh_config=ca_only),
            "another CA's certificate": BusConfig.client(
                [ep], tls=TlsFiles(certs / "ca.pem", other / "agents-0.pem", other / "agents-0.key")
            ),
            "trusts another CA": BusConfig.client([ep], tls=role_files(other, "agents-0")),
            "plain tcp": BusConfig.client([f"tcp/127.0.0.1:{port}"]),
        }
        for what, config in refused.items():
            t0 = time.monotonic()
            with pytest.raises(BusError):
                await Bus.open(config)
            assert time.monotonic() - t0 < 5.0, what
        async with await Bus.open(BusConfig.client([ep], tls=role_files(certs, "sim"))):
            pass  # the invited one gets in


async def _deliveries(publisher: Bus, key: str, watchers: dict[str, Bus], sub_key: str) -> dict:
    """Put on ``key`` (declared publisher and one-off put) and return what each watcher got."""
    got: dict[str, list[str]] = {name: [] for name in watchers}
    for name, bus in watchers.items():
        bus.subscribe_callback(sub_key, lambda k, _d, name=name: got[name].append(k))
    await asyncio.sleep(0.4)
    pub = publisher.publisher(key, reliable=True, block=True)
    await asyncio.sleep(0.3)
    pub.put(b"declared")
    publisher.put(key, b"one-off")
    await asyncio.sleep(0.5)
    return got


async def test_viewer_follows_the_mission_but_cannot_speak(certs: Path):
    async with await _hub(certs) as hub:
        ep = hub.locators
        sim = await Bus.open(BusConfig.client(ep, tls=role_files(certs, "sim"), identity="sim"))
        agents = await Bus.open(BusConfig.client(ep, tls=role_files(certs, "agents-0")))
        viewer = await Bus.open(BusConfig.client(ep, tls=role_files(certs, "viewer-0")))
        try:
            legit = await _deliveries(
                agents,
                keys.stream(RUN, keys.LEG_STREAM, 0),
                {"viewer": viewer, "sim": sim},
                keys.stream_all(RUN, keys.LEG_STREAM),
            )
            assert len(legit["viewer"]) == 2 and len(legit["sim"]) == 2
            forged = await _deliveries(
                viewer,
                keys.stream(RUN, keys.LEG_STREAM, 0),
                {"sim": sim},
                keys.stream_all(RUN, keys.LEG_STREAM),
            )
            assert forged["sim"] == []
            radio = await _deliveries(
                viewer,
                keys.stream(RUN, keys.RADIO_STREAM, 0),
                {"agents": agents},
                keys.stream_all(RUN, keys.RADIO_STREAM),
            )
            assert radio["agents"] == []
        finally:
            for b in (sim, agents, viewer):
                await b.close()


async def test_an_agents_host_cannot_speak_for_another_hosts_robots(certs: Path):
    async with await _hub(certs) as hub:
        ep = hub.locators
        a0 = await Bus.open(BusConfig.client(ep, tls=role_files(certs, "agents-0")))
        a1 = await Bus.open(BusConfig.client(ep, tls=role_files(certs, "agents-1")))
        viewer = await Bus.open(BusConfig.client(ep, tls=role_files(certs, "viewer-0")))
        sim = await Bus.open(BusConfig.client(ep, tls=role_files(certs, "sim")))
        try:
            watchers = {"agents-0": a0, "viewer": viewer}
            sub = keys.stream_all(RUN, keys.RADIO_STREAM)
            forged = await _deliveries(a1, keys.stream(RUN, keys.RADIO_STREAM, 0), watchers, sub)
            assert forged == {"agents-0": [], "viewer": []}  # robot 0 belongs to agents-0
            own = await _deliveries(a1, keys.stream(RUN, keys.RADIO_STREAM, 3), {"a0": a0}, sub)
            assert len(own["a0"]) == 2  # its own robot 3 it may speak for
            seen: list[tuple[str, bool]] = []
            sim.watch_liveliness(keys.alive_all(RUN), lambda k, alive: seen.append((k, alive)))
            a1.declare_token(keys.alive(RUN, 0))  # pretending robot 0 is alive
            a1.declare_token(keys.alive(RUN, 4))
            await asyncio.sleep(0.5)
            assert seen == [(keys.alive(RUN, 4), True)]
        finally:
            for b in (a0, a1, viewer, sim):
                await b.close()


# -- a mission across processes, with a forger attached ----------------------------------


def _forger(endpoint: str, certs: str, run: str, stop, out) -> None:
    """A viewer that follows the radio and keeps forging robot 0's legs and plans."""

    async def main() -> None:
        tls = role_files(Path(certs), "viewer-0")
        async with await Bus.open(BusConfig.client([endpoint], tls=tls)) as bus:
            heard = []
            bus.subscribe_callback(
                keys.stream_all(run, keys.RADIO_STREAM),
                lambda k, _d: heard.append(k),
                remote_only=True,
            )
            head = {"run": run, "sender": 0, "t": 0.0}
            legs = bus.publisher(keys.stream(run, keys.LEG_STREAM, 0))
            sent = 0
            while not stop.is_set():
                for seq in range(3):  # robot 0 "reaches" case 2's source at once
                    leg = Leg(
                        **head,
                        seq=seq,
                        start=(0.0, 0.0),
                        end=(1.8986, 2.2937),
                        t_start=0.0,
                        t_end=0.5,
                    )
                    legs.put(frame(0, seq, 0.0, encode(leg)))
                    plan = Plan(
                        **head,
                        seq=seq,
                        position=(0.0, 0.0),
                        waypoint=(2.0, 2.0),
                        previous_waypoint=(0.0, 0.0),
                        obs_X=[[1.9, 2.3]],
                        obs_y=[99.0],
                        decision_index=seq,
                    )
                    bus.put(
                        keys.stream(run, keys.RADIO_STREAM, 0), frame(0, seq, 0.0, encode(plan))
                    )
                    sent += 2
                await asyncio.sleep(0.02)
            out.put({"heard": len(heard), "sent": sent})

    asyncio.run(main())


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_mission_over_tls_and_access_control_matches_one_process(
    certs: Path, spawn_hub, spawn_simulator, spawn_agents
):
    hub = spawn_hub("--tls", str(certs), "--listen", "tls/127.0.0.1:0")
    stop, out = SPAWN.Event(), SPAWN.Queue()
    forger = SPAWN.Process(target=_forger, args=(hub.endpoint, str(certs), RUN, stop, out))
    try:
        forger.start()
        tls = ["--tls", str(certs)]
        sim = spawn_simulator(hub.endpoint, "case2", RUN, seed=2, args=tls)
        agents = [
            spawn_agents(hub.endpoint, "case2", RUN, robots="0-2", seed=2, args=tls),
            spawn_agents(hub.endpoint, "case2", RUN, robots="3-4", seed=2, args=tls),
        ]
        assert sim.wait(90) == 0, sim.tail()
        for p in agents:
            assert p.wait(30) == 0, p.tail()
        stop.set()
        forged = out.get(timeout=30)
        forger.join(timeout=30)
    finally:
        stop.set()
        if forger.is_alive():
            forger.kill()
    assert forged["sent"] > 0 and forged["heard"] > 0  # it followed the radio, and tried
    remote = sim.result()
    assert_same_result(remote, assemble_result(run_mission_sync(make_spec("case2", seed=2))))
    assert remote.messages_malformed == 0


@pytest.mark.slow
def test_run_processes_over_tls_matches_one_process(certs: Path):
    p = run_swarm(
        "run",
        "case2",
        "--seed",
        "2",
        "--processes",
        "2",
        "--tls",
        str(certs),
        "--json",
        "--quiet",
        timeout=90,
    )
    assert p.returncode == 0, p.stderr
    assert "tls/127.0.0.1:" in p.stderr
    remote = json.loads(p.stdout)
    assert remote["processes"] == 2
    assert_same_result(remote, assemble_result(run_mission_sync(make_spec("case2", seed=2))))


@pytest.mark.slow
def test_run_with_tls_checks_the_roles_fit_the_mission(certs: Path):
    p = run_swarm("run", "case2", "--processes", "3", "--tls", str(certs), "--dry-run")
    assert p.returncode == 2 and "give --processes 2" in p.stderr
    p = run_swarm(
        "run", "case2", "--robots", "6", "--processes", "2", "--tls", str(certs), "--dry-run"
    )
    assert p.returncode == 2 and "must host robots 0-5" in p.stderr
    p = run_swarm("run", "case2", "--tls", str(certs), "--dry-run")
    assert p.returncode == 2 and "give --processes P" in p.stderr
    agents = ["agents", "case2", "--connect", "tls/127.0.0.1:9", "--run", "r", "--robots", "0-3"]
    p = run_swarm(*agents, "--tls", str(certs))
    assert p.returncode == 2 and "hosts exactly robots 0-3" in p.stderr
    p = run_swarm(*agents, "--tls", str(certs), "--role", "agents-0")
    assert p.returncode == 2 and "may not speak for robots 3" in p.stderr


# -- listening safely, and users' own Zenoh configuration ----------------------------------


@pytest.mark.parametrize(
    ("endpoint", "loopback"),
    [
        ("tcp/127.0.0.1:7447", True),
        ("tcp/127.3.4.5:0", True),
        ("tcp/localhost:7447", True),
        ("tcp/[::1]:7447", True),
        ("unixsock-stream//tmp/zenoh.sock", True),
        ("tcp/0.0.0.0:7447", False),
        ("tcp/[::]:7447", False),
        ("tcp/192.168.1.4:7447", False),
        ("tcp/hub.example:7447", False),
    ],
)
def test_loopback_endpoints(endpoint: str, loopback: bool):
    assert is_loopback(endpoint) is loopback


def test_listening_beyond_loopback_without_tls_needs_insecure():
    p = run_swarm("hub", "--listen", "tcp/0.0.0.0:7447")
    assert p.returncode == 2
    assert p.stderr.startswith("error: listening on 'tcp/0.0.0.0:7447' without TLS")
    assert len(p.stderr.strip().splitlines()) == 1
    hub = start_hub("--listen", "tcp/0.0.0.0:0", "--insecure")
    hub.stop()
    assert hub.endpoint.startswith("tcp/")


def test_tls_options_are_checked_before_zenoh(certs: Path, tmp_path: Path):
    with pytest.raises(ConfigError, match=r"write 'tls/127\.0\.0\.1:7447'"):
        BusConfig.hub(["tcp/127.0.0.1:7447"], tls=role_files(certs, "hub"))
    with pytest.raises(ConfigError, match="TLS endpoints need certificates"):
        BusConfig.client(["tls/127.0.0.1:7447"])
    bad = tmp_path / "bad.json5"
    bad.write_text("{listen: {endpoints: [}")
    with pytest.raises(ConfigError, match=r"Zenoh config file .*bad\.json5.*1:23"):
        BusConfig.hub(zenoh_config=bad)
    with pytest.raises(ConfigError, match="does not exist"):
        BusConfig.hub(zenoh_config=tmp_path / "nope.json5")
    wide = tmp_path / "wide.json5"
    wide.write_text('{listen: {endpoints: ["tcp/0.0.0.0:0"]}}')
    with pytest.raises(ConfigError, match="without TLS"):
        BusConfig.hub([], zenoh_config=wide)  # a file's endpoints are checked like ours
    p = run_swarm("hub", "--zenoh-config", str(bad))
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "bad.json5" in p.stderr


async def test_zenoh_config_file_with_user_password_and_listen_endpoint(tmp_path: Path):
    users = tmp_path / "users.txt"
    users.write_text("sim:s3cret\n")
    router = tmp_path / "router.json5"
    router.write_text(
        json.dumps(
            {
                "listen": {"endpoints": ["tcp/127.0.0.1:0"]},
                "transport": {"auth": {"usrpwd": {"dictionary_file": str(users)}}},
            }
        )
    )
    client = tmp_path / "client.json5"
    client.write_text(
        json.dumps({"transport": {"auth": {"usrpwd": {"user": "sim", "password": "s3cret"}}}})
    )
    wrong = tmp_path / "wrong.json5"
    wrong.write_text(
        json.dumps({"transport": {"auth": {"usrpwd": {"user": "sim", "password": "guess"}}}})
    )
    # The file's endpoint and ours: the hub listens on both.
    async with await Bus.open(BusConfig.hub(["tcp/127.0.0.2:0"], zenoh_config=router)) as hub:
        hosts = sorted(loc.rsplit(":", 1)[0] for loc in hub.locators)
        assert hosts == ["tcp/127.0.0.1", "tcp/127.0.0.2"]
        ep = hub.locators[:1]
        async with await Bus.open(BusConfig.client(ep, zenoh_config=client)) as good:
            got = []
            hub.subscribe_callback("swarm/r/x", lambda k, _d: got.append(k))
            await asyncio.sleep(0.3)
            good.put("swarm/r/x", b"1")
            await asyncio.sleep(0.3)
            assert got == ["swarm/r/x"]
        for config in (BusConfig.client(ep), BusConfig.client(ep, zenoh_config=wrong)):
            with pytest.raises(BusError):
                await Bus.open(config)
    # `swarm hub --zenoh-config FILE` listens where the file says (no default endpoint added).
    proc = start_hub("--zenoh-config", str(router))
    proc.stop()
    assert proc.endpoint.startswith("tcp/127.0.0.1:") and not proc.endpoint.endswith(":7447")


def test_access_control_names_every_role_once():
    acl = access_control({"agents-0": [0, 1], "agents-1": [2]}, viewers=["viewer-0"])
    assert acl["default_permission"] == "deny"
    assert [s["cert_common_names"] for s in acl["subjects"]] == [
        ["sim"],
        ["agents-0"],
        ["agents-1"],
        ["viewer-0"],
    ]
    rule_ids = {r["id"] for r in acl["rules"]}
    assert all(set(p["rules"]) <= rule_ids for p in acl["policies"])
    viewer_rules = [r for r in acl["rules"] if r["id"].startswith("viewer-0")]
    assert not any("put" in r["messages"] and "ingress" in r["flows"] for r in viewer_rules)
    with pytest.raises(ValueError, match="robot 1 belongs to both"):
        access_control({"agents-0": [0, 1], "agents-1": [1]})


def test_certificates_dir_is_private(certs: Path):
    assert os.stat(certs).st_mode & 0o777 == 0o700


@pytest.mark.slow
async def test_only_the_simulator_side_controls_the_clock(certs: Path):
    """Forged clock/end, clock/ctl/all, ctl/shutdown or another host's reports ended, froze or
    hollowed a mission before; with access control only the sim role reaches them."""
    async with await _hub(certs) as hub:
        ep = hub.locators
        sim = await Bus.open(BusConfig.client(ep, tls=role_files(certs, "sim"), identity="sim"))
        a0 = await Bus.open(BusConfig.client(ep, tls=role_files(certs, "agents-0")))
        a1 = await Bus.open(BusConfig.client(ep, tls=role_files(certs, "agents-1")))
        try:
            for key in (keys.clock(RUN, "end"), keys.control(RUN, "shutdown")):
                forged = await _deliveries(a1, key, {"agents-0": a0}, key)
                assert forged["agents-0"] == [], key
                legit = await _deliveries(sim, key, {"agents-0": a0}, key)
                assert len(legit["agents-0"]) == 2, key
            rep = keys.clock(RUN, "rep", "agents-0", "x")
            forged = await _deliveries(a1, rep, {"sim": sim}, keys.clock(RUN, "rep", "**"))
            assert forged["sim"] == []  # agents-1 cannot report as agents-0
        finally:
            for b in (sim, a0, a1):
                await b.close()
