"""The observer API: a read-only follower of a mission across machines sees every counted
message, and attaching it changes nothing."""

from __future__ import annotations

import asyncio

from swarm.mission import External, assemble_result, run_mission
from swarm.mission.hosting import host_robots
from swarm.testing import assert_same_result
from tests.swarm.conftest import make_spec
from transport import keys
from transport.bus import Bus, BusConfig
from transport.framing import Counted, read_counted
from transport.messages import Leg, MissionEnd, Plan
from transport.observe import MissionObserver


async def test_an_observer_sees_every_counted_message_and_changes_nothing(swarm_hub):
    spec = make_spec("case2", seed=2)
    plain = assemble_result(await run_mission(make_spec("case2", seed=2)))
    endpoint = [swarm_hub]
    async with await Bus.open(BusConfig.client(endpoint)) as watcher:
        observer = MissionObserver(watcher, spec.run)
        seen: list[Counted] = []

        async def follow() -> None:
            async for item in observer:
                seen.append(item)

        follower = asyncio.ensure_future(follow())
        async with await Bus.open(BusConfig.client(endpoint)) as agents_bus:
            agents = asyncio.ensure_future(host_robots(agents_bus, spec, list(range(5))))
            out = await asyncio.wait_for(
                run_mission(spec, External(BusConfig.client(endpoint))), 120
            )
            await asyncio.wait_for(agents, 30)
        await asyncio.wait_for(follower, 10)
    result = assemble_result(out)
    assert_same_result(result, plain)  # following a mission changes nothing
    plans = [c for c in seen if isinstance(c.message, Plan)]
    legs = [c for c in seen if isinstance(c.message, Leg)]
    ends = [c for c in seen if isinstance(c.message, MissionEnd)]
    assert len(plans) == result.messages_sent
    assert len(legs) == sum(len(t.legs) for t in out.simulator.tracks.values())
    assert len(ends) == 1 and ends[0].message == out.end and ends[-1] is seen[-1]
    assert observer.malformed == 0 and observer.dropped == 0
    # Each sender's stream arrives in order, numbered from 0.
    for stream in (keys.RADIO_STREAM, keys.LEG_STREAM):
        for robot in range(5):
            seqs = [c.seq for c in seen if c.stream == stream and c.sender == robot]
            assert seqs == list(range(len(seqs))) and seqs


def test_read_counted_refuses_what_is_not_a_counted_message():
    from transport.codec import encode
    from transport.errors import DecodeError
    from transport.framing import frame

    leg = Leg(run="r1", sender=2, seq=0, t=1.0, start=(0, 0), end=(1, 0), t_start=1, t_end=2)
    good = frame(2, 0, 1.0, encode(leg))
    ok = read_counted("swarm/r1/sim/leg/2", good)
    assert (
        isinstance(ok, Counted) and ok.message == leg and (ok.run, ok.stream) == ("r1", "sim/leg")
    )
    for key, payload, why in [
        ("swarm/r1/clock/rep/x", good, "not a counted stream"),
        ("swarm/r1/sim/leg/3", good, "frame sender 2 on the key of sender 3"),
        ("swarm/r1/sim/leg/2", b"junk", "not a counted-message frame"),
        ("swarm/r1/radio/2", good, "expected Plan"),
        ("swarm/r1/sim/leg/2", frame(2, 0, 1.0, b"\x01\x02zz"), "Leg"),
    ]:
        out = read_counted(key, payload)
        assert isinstance(out, DecodeError) and why in str(out), (key, out)
