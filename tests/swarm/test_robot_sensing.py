"""A robot's field readings around an outage: how long it waits on each clock."""

from __future__ import annotations

import asyncio
import dataclasses
import time

import numpy as np
import pytest

from agents.robot import FIELD_WALL_FLOOR_S, Robot
from swarm.mission.hosting import robot_policy
from swarm.mission.spec import robot_config
from tests.swarm.conftest import make_spec
from transport import keys
from transport.bus import Bus, BusConfig
from transport.clock_host import ClockHost


def _robot(bus: Bus, mode: str, speed: float) -> tuple[Robot, ClockHost]:
    spec = make_spec("case1")
    host = ClockHost(bus, spec.run, mode=mode, speed=speed)
    cfg = robot_config(spec, 0)
    return Robot(cfg, robot_policy(spec, 0), host.participant(0), bus), host


@pytest.mark.parametrize(
    ("mode", "speed", "want"),
    [
        ("virtual", 1.0, 10.0),  # per try; it asks again until answered
        ("wall", 1.0, 10.0),  # 10 s of mission time
        ("wall", 4.0, 2.5),
        ("wall", 20.0, FIELD_WALL_FLOOR_S),  # 0.5 s would be too short for a busy hub
        ("wall", 0.25, 10.0),  # never longer than field_timeout_s of real time
    ],
)
async def test_the_wait_for_a_reading_is_mission_time_on_the_wall_clock(mode, speed, want):
    async with await Bus.open(BusConfig.embedded()) as bus:
        robot, host = _robot(bus, mode, speed)
        assert robot.cfg.field_timeout_s == 10.0
        assert robot._field_timeout_s() == pytest.approx(want)
        await host.close()


async def test_an_unanswered_reading_on_the_wall_clock_holds_the_robot_briefly():
    """A query caught in a hub restart can stay unanswered until Zenoh's own timeout (seen in
    CI: one robot stood still for the rest of a 20x mission). At 20x it now gives up after
    the floor and carries on without the samples, counting the error."""
    async with await Bus.open(BusConfig.embedded()) as bus:
        robot, host = _robot(bus, "wall", 20.0)
        robot.cfg = dataclasses.replace(robot.cfg, field_timeout_s=30.0)  # 1.5 s at 20x

        async def never(_key: str, _payload: bytes) -> bytes:
            await asyncio.sleep(60)
            return b""

        bus.serve(keys.field(robot.cfg.run), never)
        await robot.p.start()
        t0 = time.monotonic()
        X, y = await robot._sense(np.array([1.0, 1.0]), np.array([3.0, 1.0]), 0.0, 2.0)
        waited = time.monotonic() - t0
        assert len(X) == len(y) == 0 and robot.stats.field_errors == 1
        assert 1.4 < waited < 4.0, waited  # ~1.5 s, not Zenoh's 30 s
        await host.close()


async def test_a_reading_missed_in_an_outage_is_asked_for_again_within_the_wait():
    """On the wall clock at real-time speed a hub restart (~1.7 s) fits in the robot's 10 s wait:
    nobody answers the first tries, the simulator is back, the reading comes."""
    async with await Bus.open(BusConfig.embedded()) as bus:
        robot, host = _robot(bus, "wall", 1.0)
        await robot.p.start()
        a, b = np.array([1.0, 1.0]), np.array([3.0, 1.0])

        async def back_later() -> None:
            from transport.codec import Codec
            from transport.messages import FieldQuery, FieldReading

            await asyncio.sleep(1.2)  # the outage: no simulator to answer
            codec = Codec(robot.cfg.arena.bounds, compact=True)

            async def answer(_key: str, payload: bytes) -> bytes:
                q = codec.decode(payload, FieldQuery)
                values = [float(x) for x, _ in q.points]
                reply = FieldReading(
                    run=q.run, sender=keys.SIM_ID, seq=q.seq, t=q.t, values=values,
                    query_seq=q.seq,
                )  # fmt: skip
                return codec.encode(reply)

            bus.serve(keys.field(robot.cfg.run), answer)

        sim = asyncio.ensure_future(back_later())
        X, y = await robot._sense(a, b, 0.0, 2.0)
        await sim
        assert len(X) > 0 and np.array_equal(y, X[:, 0]) and robot.stats.field_errors == 0
        await host.close()
