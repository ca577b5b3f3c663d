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
from transport.framing import Counted, read_counted, unframe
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


async def test_what_the_observer_missed_is_fetched_before_the_end(swarm_hub):
    """Zenoh orders nothing across keys: the end can overtake the last Legs (a CI failure of
    the live viewer), and a hub restart loses frames in flight. Here the observer hears only
    some of a robot's Legs live (the others are only in its sender's replay store, as a lost
    put leaves them) and none of a second robot's, which it knows only from ``senders``: it
    hands out every Leg, once each, and the end last."""
    from transport.codec import encode
    from transport.framing import frame
    from transport.store import StreamStore

    run = "observe-settle"
    end = MissionEnd(
        run=run,
        sender=keys.SIM_ID,
        seq=0,
        t=9.0,
        reason="timeout",
        t_end=9.0,
        robot=None,
        source=(5.0, 5.0),
    )

    def leg(robot: int, seq: int) -> bytes:
        msg = Leg(run=run, sender=robot, seq=seq, t=seq, start=(0, 0), end=(1, 0), t_start=seq,
                  t_end=seq + 1)  # fmt: skip
        return frame(robot, seq, float(seq), encode(msg))

    async with (
        await Bus.open(BusConfig.client([swarm_hub])) as robots_bus,
        await Bus.open(BusConfig.client([swarm_hub])) as watcher,
    ):
        store = StreamStore(robots_bus, run)
        for robot, n in ((0, 6), (1, 3)):
            for seq in range(n):
                store.sent(keys.LEG_STREAM, unframe(leg(robot, seq)))
        observer = MissionObserver(watcher, run, senders=[0, 1])
        await asyncio.sleep(0.3)  # the subscriptions reach the hub
        for seq in (0, 2, 5):  # robot 0's frames 1, 3 and 4 are lost on the way
            robots_bus.put(keys.stream(run, keys.LEG_STREAM, 0), leg(0, seq))
        end_key = keys.stream(run, keys.END_STREAM, keys.SIM_ID)
        robots_bus.put(end_key, frame(keys.SIM_ID, 0, 9.0, encode(end)))

        async def follow() -> list[Counted]:
            return [item async for item in observer]

        seen = await asyncio.wait_for(follow(), 10)
    legs = sorted((c.sender, c.seq) for c in seen if isinstance(c.message, Leg))
    assert legs == [(0, q) for q in range(6)] + [(1, q) for q in range(3)]
    assert isinstance(seen[-1].message, MissionEnd) and observer.end == end
    assert observer.replayed == 6 and observer.malformed == 0


async def test_settling_gives_up_when_no_sender_answers(swarm_hub):
    """A viewer role under access control may not query (and a sender whose replay queryable
    hangs never answers): after one wave of unanswered replay queries the observer stops asking,
    instead of spending a query timeout on every further wave of senders."""
    from transport.codec import encode
    from transport.framing import frame
    from transport.observe import SETTLE_PARALLEL, SETTLE_QUERY_S

    run = "observe-mute"
    end = MissionEnd(
        run=run, sender=keys.SIM_ID, seq=0, t=1.0, reason="timeout", t_end=1.0, robot=None,
        source=(0.0, 0.0),
    )  # fmt: skip
    async with (
        await Bus.open(BusConfig.client([swarm_hub])) as mute,
        await Bus.open(BusConfig.client([swarm_hub])) as watcher,
    ):

        async def never(_key: str, _payload: bytes) -> bytes:
            await asyncio.sleep(60)
            return b""

        mute.serve(keys.root(run) + "/replay/**", never)
        senders = range(8 * SETTLE_PARALLEL)
        observer = MissionObserver(watcher, run, senders=senders)
        await asyncio.sleep(0.3)
        end_key = keys.stream(run, keys.END_STREAM, keys.SIM_ID)
        mute.put(end_key, frame(keys.SIM_ID, 0, 1.0, encode(end)))
        t0 = asyncio.get_running_loop().time()
        seen = [item async for item in observer]
        took = asyncio.get_running_loop().time() - t0
    assert [type(c.message) for c in seen] == [MissionEnd]
    assert took < 4 * SETTLE_QUERY_S, took  # one wave (not sixteen: 2 streams x 8 waves)
