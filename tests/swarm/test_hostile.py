"""Hostile traffic during a real mission: garbage on every key of the run is counted and dropped,
nothing crashes, and the seeded result is unchanged."""

from __future__ import annotations

import asyncio
import random
import struct

import msgpack

from swarm.mission.result import assemble_result
from swarm.mission.runner import run_mission
from swarm.testing import free_port
from tests.swarm.conftest import make_spec
from transport import keys
from transport.bus import Bus, BusConfig
from transport.errors import TransportError


def _garbage(rng: random.Random) -> bytes:
    kind = rng.randrange(6)
    if kind == 0:
        return rng.randbytes(rng.randrange(0, 64))
    if kind == 1:  # a well-formed frame header with a junk payload, from a sender not rostered
        return struct.pack("<4siQd", b"SWF1", 99, rng.randrange(5), 1.0) + rng.randbytes(20)
    if kind == 2:  # truncated msgpack
        return msgpack.packb({"pid": 0, "t": 1.0, "step": 1, "cut": {}})[:-3]
    if kind == 3:  # wrong types
        return msgpack.packb({"pid": "zero", "t": "later", "step": None, "cut": [1, 2]})
    if kind == 4:  # NaNs and a huge array claim
        return b"\x01\x11" + msgpack.packb([float("nan")] * 8)
    return b"\xff" * rng.randrange(1, 5000)


async def test_garbage_on_every_key_changes_nothing():
    clean = assemble_result(await run_mission(make_spec("case2", seed=4))).comparable()

    port = free_port()
    spec = make_spec("case2", seed=4)
    run = spec.run
    targets = [
        keys.stream(run, "radio", 0),
        keys.stream(run, "radio", 3),
        keys.stream(run, "radio", 42),
        keys.stream(run, "sim/leg", 1),
        keys.stream(run, "sim/end", keys.SIM_ID),
        keys.clock(run, "rep", "intruder"),
        keys.clock(run, "ctl", "all"),
        keys.clock(run, "end") + "x",
        keys.control(run, "shutdownx"),
    ]
    queries = [keys.field(run), keys.knowledge(run, 0), keys.report(run, 2) + "x"]
    sent = {"puts": 0, "queries": 0}
    stop = asyncio.Event()

    async def attacker() -> None:
        rng = random.Random(7)
        for _ in range(100):  # the hub may not be listening yet
            try:
                bus = await Bus.open(BusConfig.client([f"tcp/127.0.0.1:{port}"]))
                break
            except TransportError:
                await asyncio.sleep(0.02)
        else:
            raise AssertionError("could not reach the mission's hub")
        async with bus:
            while not stop.is_set():
                for key in targets:
                    bus.put(key, _garbage(rng))
                    sent["puts"] += 1
                if rng.random() < 0.3:
                    await bus.query(rng.choice(queries), _garbage(rng), timeout_s=0.5)
                    sent["queries"] += 1
                await asyncio.sleep(0.002)

    task = asyncio.ensure_future(attacker())
    try:
        out = await run_mission(spec, bus_config=BusConfig.hub([f"tcp/127.0.0.1:{port}"]))
    finally:
        stop.set()
        await asyncio.wait_for(task, 10)
    assert sent["puts"] > 100 and sent["queries"] > 0
    result = assemble_result(out).comparable()
    assert result == clean


async def test_floods_of_forged_frames_cost_bounded_memory_and_change_nothing():
    """Before: 50,000 well-formed frames with far-future seqs added +50 MB per robot process,
    kept to the end; frames from senders not in the mission were merged. After: refused at the
    door (outside the sender's window, or not in the roster), counted, and the result is the
    undisturbed one."""
    from transport.framing import frame

    clean = assemble_result(await run_mission(make_spec("case2", seed=4))).comparable()
    port = free_port()
    spec = make_spec("case2", seed=4)
    stop = asyncio.Event()
    sent = {"future": 0, "foreign": 0, "big": 0}

    async def attacker() -> None:
        for _ in range(100):
            try:
                bus = await Bus.open(BusConfig.client([f"tcp/127.0.0.1:{port}"]))
                break
            except TransportError:
                await asyncio.sleep(0.02)
        async with bus:
            seq = 10_000
            junk = b"\x00" * (64 << 10)
            while not stop.is_set():
                for _ in range(200):
                    bus.put(keys.stream(spec.run, "radio", 0), frame(0, seq, 1.0, b"x" * 40))
                    seq += 1
                sent["future"] += 200
                bus.put(keys.stream(spec.run, "radio", 99), frame(99, 0, 1.0, b"y" * 40))
                sent["foreign"] += 1
                bus.put(keys.stream(spec.run, "radio", 1), frame(1, 50_000 + seq, 1.0, junk))
                sent["big"] += 1
                await asyncio.sleep(0.005)

    task = asyncio.ensure_future(attacker())
    try:
        out = await run_mission(spec, bus_config=BusConfig.hub([f"tcp/127.0.0.1:{port}"]))
    finally:
        stop.set()
        await asyncio.wait_for(task, 10)
    assert sent["future"] > 1000
    assert assemble_result(out).comparable() == clean
    t = out.transport
    assert t["out_of_window"] > 0 and t["foreign"] > 0
    assert t["held_bytes"] < 8 << 20  # nothing forged is kept
