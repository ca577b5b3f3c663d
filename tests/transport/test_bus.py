"""The bus over real Zenoh sessions (embedded, and hub + spawned client on loopback)."""

from __future__ import annotations

import asyncio
import os
import signal
import time

import pytest

from tests.transport import _procs
from tests.transport._procs import SPAWN, get_msg
from transport.bus import Bus, BusClosed, BusConfig, WouldBlock
from transport.bus_config import RECONNECT


async def _until(cond, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise TimeoutError("condition not met in time")
        await asyncio.sleep(0.005)


# -- configuration --------------------------------------------------------------------------


def test_config_validation():
    with pytest.raises(ValueError, match="'mode' must be one of"):
        BusConfig(mode="router")
    with pytest.raises(ValueError, match="a 'client' bus needs 'connect' endpoints"):
        BusConfig(mode="client")
    with pytest.raises(ValueError, match="an 'embedded' bus has no endpoints"):
        BusConfig(mode="embedded", listen=["tcp/127.0.0.1:0"])
    assert BusConfig.peer(connect=["tcp/127.0.0.1:7447"]).gossip is True


def test_sessions_reconnect_quickly_unless_the_users_zenoh_file_decides(tmp_path):
    """Zenoh's default retry (1 s doubling to 4 s) turned a 1 s hub restart into a 3 s outage."""
    import json

    ours = BusConfig.client(["tcp/127.0.0.1:7447"]).to_zenoh()
    assert json.loads(ours.get_json("connect/retry")) == RECONNECT
    theirs = tmp_path / "zenoh.json5"
    theirs.write_text("{ connect: { retry: { period_init_ms: 5000 } } }")
    kept = BusConfig.client(["tcp/127.0.0.1:7447"], zenoh_config=theirs).to_zenoh()
    assert json.loads(kept.get_json("connect/retry"))["period_init_ms"] == 5000


async def test_hub_reports_its_real_port(hub):
    assert len(hub.locators) == 1
    assert hub.locators[0].startswith("tcp/127.0.0.1:")
    assert not hub.locators[0].endswith(":0")


async def test_client_without_hub_fails_loudly():
    from transport.errors import HubUnreachable

    with pytest.raises(HubUnreachable, match=r"no hub answers at tcp/127\.0\.0\.1:9"):
        await Bus.open(BusConfig.client(["tcp/127.0.0.1:9"]))


@pytest.mark.parametrize(
    ("endpoint", "match"),
    [
        ("127.0.0.1:7447", "has no protocol; write it as 'tcp/127.0.0.1:7447'"),
        ("tcpp/127.0.0.1:7447", "unknown protocol 'tcpp'"),
        ("tcp/", "has no address"),
        ("tls/127.0.0.1:7447", "TLS endpoints need certificates"),
    ],
)
def test_bad_endpoints_are_refused_before_zenoh_sees_them(endpoint, match):
    from transport.errors import ConfigError

    with pytest.raises(ConfigError, match=match):
        BusConfig.client([endpoint])


# -- one process ----------------------------------------------------------------------------


async def test_pub_sub_embedded(bus, run_id):
    sub = bus.subscribe(f"{run_id}/a/*")
    got = []
    bus.subscribe_callback(f"{run_id}/a/*", lambda k, p: got.append((k, p)))
    pub = bus.publisher(f"{run_id}/a/1")
    for i in range(100):
        pub.put(b"%d" % i)
    items = [await asyncio.wait_for(sub.receive(), 2) for _ in range(100)]
    assert items == [(f"{run_id}/a/1", b"%d" % i) for i in range(100)]
    await _until(lambda: len(got) == 100)
    assert got == items
    with pytest.raises(WouldBlock):
        sub.receive_nowait()


async def test_late_subscriber_misses_earlier_puts(bus, run_id):
    pub = bus.publisher(f"{run_id}/late")
    pub.put(b"early")
    sub = bus.subscribe(f"{run_id}/late")
    pub.put(b"later")
    assert await asyncio.wait_for(sub.receive(), 2) == (f"{run_id}/late", b"later")
    await asyncio.sleep(0.05)
    with pytest.raises(WouldBlock):
        sub.receive_nowait()


async def test_overflow_drops_oldest_and_counts(bus, run_id):
    sub = bus.subscribe(f"{run_id}/o", maxlen=10)
    pub = bus.publisher(f"{run_id}/o")
    for i in range(50):
        pub.put(b"%d" % i)  # nobody reads meanwhile: the loop is not yielded
    await _until(lambda: sub.dropped + len(sub._bridge.items) == 50)
    assert sub.dropped == 40
    assert [sub.receive_nowait()[1] for _ in range(10)] == [b"%d" % i for i in range(40, 50)]


async def test_query_reply_and_error(bus, run_id):
    async def handler(key, payload):
        if payload == b"boom":
            raise ValueError("bad request")
        return payload.upper()

    bus.serve(f"{run_id}/q", handler)
    assert [(r.ok, r.payload) for r in await bus.query(f"{run_id}/q", b"abc", 2)] == [
        (True, b"ABC")
    ]
    (err,) = await bus.query(f"{run_id}/q", b"boom", 2)
    assert not err.ok and b"bad request" in err.payload
    assert await bus.query(f"{run_id}/nobody", b"x", 0.5) == []


async def test_liveliness_embedded(bus, run_id):
    events = []
    tok = bus.declare_token(f"{run_id}/alive/1")
    bus.watch_liveliness(f"{run_id}/alive/*", lambda k, a: events.append((k, a)))
    await _until(lambda: events)  # history: already-alive tokens are reported
    assert await bus.alive_tokens(f"{run_id}/alive/*") == [f"{run_id}/alive/1"]
    tok.close()
    await _until(lambda: len(events) == 2)
    assert events == [(f"{run_id}/alive/1", True), (f"{run_id}/alive/1", False)]


async def test_close_is_idempotent_and_ends_iteration(run_id):
    b = await Bus.open()
    sub = b.subscribe(f"{run_id}/x")

    async def drain():
        return [item async for item in sub]

    task = asyncio.ensure_future(drain())
    await asyncio.sleep(0.01)
    await b.close()
    await b.close()
    assert await asyncio.wait_for(task, 2) == []
    with pytest.raises(BusClosed):
        b.publisher(f"{run_id}/x")


# -- across processes -----------------------------------------------------------------------


async def _start_child(hub, prefix):
    q = SPAWN.Queue()
    proc = SPAWN.Process(target=_procs.bus_child, args=(hub.locators[0], prefix, q))
    proc.start()
    loop = asyncio.get_running_loop()
    pid = await loop.run_in_executor(None, get_msg, q, "ready", 30)
    return q, proc, pid


@pytest.mark.timeout(60)
async def test_cross_process_pub_sub_query_liveliness_and_clean_exit(hub, run_id):
    events = []
    hub.watch_liveliness(f"{run_id}/alive/*", lambda k, a: events.append(a))
    up = hub.subscribe(f"{run_id}/up/*")
    _q, proc, _ = await _start_child(hub, run_id)
    await _until(lambda: events == [True])
    down = hub.publisher(f"{run_id}/down/hub", block=True)
    await _until(down.matching)  # a put before the remote subscription matches would be lost
    for i in range(200):
        down.put(b"m%d" % i)
    echoes = [(await asyncio.wait_for(up.receive(), 5))[1] for _ in range(200)]
    assert echoes == [b"m%d" % i for i in range(200)]  # one publisher: in order
    (reply,) = await hub.query(f"{run_id}/echo", b"abc", 5)
    assert reply.ok and reply.payload == b"cba"
    t0 = time.monotonic()
    down.put(b"stop")
    loop = asyncio.get_running_loop()
    await loop.run_in_executor(None, proc.join, 15)
    elapsed = time.monotonic() - t0
    assert proc.exitcode == 0
    assert elapsed < 5.0, f"child with active subscribers took {elapsed:.1f} s to exit"
    await _until(lambda: events == [True, False])


@pytest.mark.timeout(60)
async def test_liveliness_delete_after_sigkill(hub, run_id):
    events = []
    hub.watch_liveliness(f"{run_id}/alive/*", lambda k, a: events.append((k, a)))
    _q, proc, pid = await _start_child(hub, run_id)
    await _until(lambda: len(events) == 1)
    t0 = time.monotonic()
    os.kill(pid, signal.SIGKILL)
    await _until(lambda: len(events) == 2, timeout_s=5)
    assert events[1] == (f"{run_id}/alive/child", False)
    assert time.monotonic() - t0 < 3.0
    await asyncio.get_running_loop().run_in_executor(None, proc.join, 10)
    assert proc.exitcode == -signal.SIGKILL


@pytest.mark.timeout(60)
async def test_child_that_forgets_to_close_still_exits(hub, run_id):
    # Without the bus's pre-shutdown hook such a child hangs forever in interpreter shutdown.
    proc = SPAWN.Process(target=_procs.bus_child_no_close, args=(hub.locators[0], run_id))
    t0 = time.monotonic()
    proc.start()
    await asyncio.get_running_loop().run_in_executor(None, proc.join, 20)
    assert proc.exitcode == 0
    assert time.monotonic() - t0 < 10.0


async def test_peer_mesh_through_a_seed(run_id):
    # Gossip mesh: every peer listens on a free port and connects to one seed.
    seed = await Bus.open(BusConfig.peer())
    async with (
        seed,
        await Bus.open(BusConfig.peer(connect=seed.locators)) as a,
        await Bus.open(BusConfig.peer(connect=seed.locators)) as b,
    ):
        sub = b.subscribe(f"{run_id}/mesh")
        pub = a.publisher(f"{run_id}/mesh", block=True)
        await _until(pub.matching, timeout_s=10)
        pub.put(b"hello")
        assert await asyncio.wait_for(sub.receive(), 5) == (f"{run_id}/mesh", b"hello")
