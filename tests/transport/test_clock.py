"""The clocks: WallClock, and the virtual clock against a single-threaded reference heap."""

from __future__ import annotations

import asyncio
import itertools
import math
import os
import signal
import time

import pytest

from tests.transport import _procs
from tests.transport._procs import SPAWN, get_msg, priority_of, reference, sleeper
from transport import keys
from transport.bus import Bus, BusConfig
from transport.clock import Envelope, MissionOver, WallClock, frame, unframe
from transport.clock_host import ClockHost
from transport.errors import ClockError
from transport.rng import keyed_rng
from transport.vclock import RESEND_MAX, Schedule, VirtualCoordinator

SEED, N_WAKES = 7, 25


def _start_local(
    bus, run_id, pids, seed=SEED, n=N_WAKES, hosts=1, lookahead=None, par=True, resend_s=0.5,
    batch="remote", blocks=False,
):  # fmt: skip
    """A recording coordinator and ``hosts`` hosts in this process, a :func:`sleeper` for each
    of ``pids`` (round robin over the hosts, or in consecutive ``blocks``)."""
    coord = VirtualCoordinator(
        bus, run_id, set(pids), record=True, lookahead=lookahead, parallel=par,
        resend_s=resend_s, batch=batch,
    )  # fmt: skip
    hs = [ClockHost(bus, run_id) for _ in range(hosts)]
    takes: dict = {}
    where = [i * hosts // len(pids) if blocks else i % hosts for i in range(len(pids))]
    tasks = [
        asyncio.ensure_future(sleeper(hs[where[i]], p, seed, n, takes)) for i, p in enumerate(pids)
    ]
    return coord, hs, tasks, takes


async def _wind_down(coord, hosts, tasks) -> None:
    await asyncio.gather(*tasks)
    for host in hosts:
        await host.close()
    await coord.close()


async def _run_local(bus, run_id, pids, **kw):
    coord, hosts, tasks, takes = _start_local(bus, run_id, pids, **kw)
    stats = await asyncio.wait_for(coord.run(), 30)
    await _wind_down(coord, hosts, tasks)
    return stats, coord.log, takes


# -- WallClock ------------------------------------------------------------------------------


def test_wallclock_starts_near_zero_and_is_scaled():
    c = WallClock(speed=100.0)
    assert 0.0 <= c.now() < 1.0  # not time.time(): mixing in raw wall time breaks loudly
    with pytest.raises(ValueError, match="'speed' must be a finite number > 0"):
        WallClock(speed=0)


async def test_wallclock_sleep_until():
    c = WallClock(speed=50.0)
    t = c.now() + 1.0  # 1 mission second = 20 ms
    await asyncio.wait_for(c.sleep_until(t), 2)
    assert c.now() >= t
    with pytest.raises(ClockError, match="time can't go backwards"):
        await c.sleep_until(c.now() - 1.0)


# -- framing --------------------------------------------------------------------------------


def test_frame_round_trip_and_malformed():
    assert unframe(frame(3, 9, 1.5, b"abc")) == Envelope(3, 9, 1.5, b"abc")
    assert unframe(frame(-1, 0, 0.0, b"")) == Envelope(-1, 0, 0.0, b"")
    assert unframe(b"short") is None
    assert unframe(b"XXXX" + frame(1, 1, 1.0, b"")[4:]) is None
    assert unframe(frame(1, 1, math.nan, b"")) is None


# -- the pure schedule ----------------------------------------------------------------------


def test_schedule_waits_for_roster_then_orders_ties_by_priority_then_pid():
    s = Schedule({1, 2, 3})
    s.on_report("h", 1, 0, 5.0, (), {}, False, 1)
    s.on_report("h", 2, 0, 5.0, (), {}, False, 0)
    for p in (1, 2):
        s.on_alive(p, True)
    assert s.next() is None  # 3 has not reported
    s.on_alive(3, True)
    s.on_report("h", 3, 0, 5.0, (), {}, False, 1)
    rel = s.next()
    assert (rel.pid, rel.t, rel.step) == (2, 5.0, 1)
    assert s.next() is None  # one outstanding at a time
    s.on_report("h", 2, 0, 5.0, (), {}, False, 0)  # stale: still step 0
    assert s.next() is None
    s.on_report("h", 2, 1, 6.0, (), {"radio": 1}, False, 0)
    rel = s.next()
    assert (rel.pid, rel.t, rel.cut) == (1, 5.0, {"radio": {2: 1}})


def test_schedule_death_frees_the_clock_and_freezes_counts():
    s = Schedule({1, 2})
    for p in (1, 2):
        s.on_alive(p, True)
        s.on_report("h", p, 0, 1.0, (), {}, False, 0)
    rel = s.next()
    assert rel.pid == 1
    s.on_alive(1, False)  # died while running
    rel = s.next()
    assert (rel.pid, rel.cut) == (2, {})
    s.on_report("h", 1, 1, 2.0, (), {"radio": 3}, False, 0)  # a dead sender's late report
    s.on_report("h", 2, 1, 2.0, (), {}, True, 0)
    assert s.next() == "finished"


def test_schedule_wake_on_is_due_now():
    s = Schedule({-1, 0})
    s.on_alive(-1, True)
    s.on_alive(0, True)
    s.on_report("h", -1, 0, 1e9, ("leg",), {}, False, 0)
    s.on_report("h", 0, 0, 3.0, (), {}, False, 1)
    assert s.next().pid == 0
    s.on_report("h", 0, 1, 4.0, (), {"leg": 1}, False, 1)
    rel = s.next()
    assert (rel.pid, rel.t) == (-1, 3.0)
    s.on_report("h", -1, 1, 1e9, ("leg",), {}, False, 0)
    assert (s.next().pid, s.t) == (0, 4.0)


# -- one process ----------------------------------------------------------------------------


@pytest.mark.parametrize("n", [1, 4, 10])
async def test_virtual_trace_equals_reference_heap(bus, run_id, n):
    pids = list(range(n))
    stats, log, takes = await _run_local(bus, run_id, pids)
    ref_releases, ref_takes = reference(pids, SEED, N_WAKES)
    assert log == ref_releases
    assert takes == ref_takes  # (2): each take holds exactly the messages sent before it
    assert stats["reason"] == "finished" and stats["events"] == n * N_WAKES


async def test_a_release_delivered_twice_in_a_row_changes_nothing(bus, run_id, monkeypatch):
    # The coordinator repeats a release that takes long (resend_s), and a host drains frames in
    # bursts, so a repeat can arrive right after the gate opened, before the participant's
    # coroutine resumed. The host used to repeat the participant's last report then, which the
    # coordinator took as the new step's answer (with the old wake): the schedule diverged.
    original = ClockHost._on_ctl_msg

    def twice(self, msg):
        original(self, msg)
        original(self, msg)

    monkeypatch.setattr(ClockHost, "_on_ctl_msg", twice)
    pids = list(range(6))
    _, log, takes = await _run_local(bus, run_id, pids, hosts=2)
    assert (log, takes) == reference(pids, SEED, N_WAKES)


LONG_STEP_LOG = [(1.0, 0), (2.0, 1), (5.0, 0), (5.0, 1)]
"""The releases of :func:`_a_long_step`'s two participants."""


def _a_long_step(host: ClockHost, seconds: float, steps: list[tuple[int, int]]) -> list:
    """Participants 0 and 1 on ``host``, due at 1 and 2 s, each then sending a frame and sleeping
    until 5 s; participant 0's step at 1 s takes ``seconds`` of wall time (the clock waits for
    it), and its ``(pid, step)`` is put in ``steps`` when it starts. Returns their tasks."""

    async def run(pid: int) -> None:
        async with host.participant(pid, 0, streams=("radio",), publishes=("radio",)) as p:
            await p.sleep_until(1.0 + pid)
            if pid == 0:
                steps.append((pid, p.step))
                await asyncio.sleep(seconds)
            p.publish("radio", b"x")
            await p.sleep_until(5.0)

    return [asyncio.ensure_future(run(p)) for p in (0, 1)]


async def test_a_long_step_is_repeated_ever_less_often(bus, run_id, monkeypatch):
    """A release that stays unanswered is repeated after resend_s, then after twice as long
    each time up to RESEND_MAX × resend_s: the gaps between the sends of a 2 s step's release
    (resend_s 0.05) are at least 0.05, 0.1, 0.2, 0.4, 0.4, ... and never the uncapped 0.8 (a
    fixed period would send it ~40 times), and the trace is the reference heap's. Checked on
    the gaps, not on a count, so that a loaded box (late timers, slow steps) cannot break it."""
    resend_s = 0.05
    assert RESEND_MAX * resend_s == 0.4  # the waits: 0.05, 0.1, 0.2, 0.4, 0.4, ...
    coord = VirtualCoordinator(bus, run_id, {0, 1}, record=True, resend_s=resend_s)
    host = ClockHost(bus, run_id)
    sends: dict[tuple[int, int], list[float]] = {}
    put = VirtualCoordinator._put

    def timed_put(self, host_id, msg, sent=None):
        if "pid" in msg:
            sends.setdefault((msg["pid"], msg["step"]), []).append(time.perf_counter())
        put(self, host_id, msg, sent)

    monkeypatch.setattr(VirtualCoordinator, "_put", timed_put)
    long_step: list[tuple[int, int]] = []
    tasks = _a_long_step(host, 2.0, long_step)
    stats = await asyncio.wait_for(coord.run(), 30)
    await asyncio.gather(*tasks)
    await host.close()
    await coord.close()
    assert stats["reason"] == "finished" and coord.log == LONG_STEP_LOG
    times = sends[long_step[0]]
    gaps = [b - a for a, b in itertools.pairwise(times)]
    waits = [min(resend_s * 2**i, RESEND_MAX * resend_s) for i in range(len(gaps))]
    assert len(gaps) >= 4, gaps  # 0.05 + 0.1 + 0.2 + 0.4 < 2 s even with late timers
    assert all(g >= w - 1e-3 for g, w in zip(gaps, waits, strict=True)), (gaps, waits)
    assert max(gaps) < 0.7, gaps  # capped at 0.4 (+ a late timer): never the 0.8 after 0.4
    assert stats["resent"] >= len(gaps)


async def test_a_repeated_release_from_another_process_is_not_unpacked_again(
    hub, run_id, monkeypatch
):
    """A host recognises a repeat of a release by its bytes (the coordinator sends the same
    bytes each time) and handles it without unpacking it: while a long step runs, and after it,
    when the step's answer was lost and the repeat is what makes the host repeat its report.
    The trace is the one-at-a-time schedule's."""
    unpacked: list[tuple[int, int]] = []
    long_step: list[tuple[int, int]] = []
    on_ctl_msg = ClockHost._on_ctl_msg

    def counted(self, msg):
        if "pid" in msg:
            unpacked.append((msg["pid"], msg["step"]))
        on_ctl_msg(self, msg)

    monkeypatch.setattr(ClockHost, "_on_ctl_msg", counted)
    dropped: list[int] = []
    publish_report = ClockHost._publish_report

    def lose_one_answer(self, ps, *, gone=False):
        if not dropped and long_step and any(p.pid == 0 and p.step > 0 for p in ps):
            dropped.append(ps[0].pid)  # the answer of participant 0's long step: lost
            return
        publish_report(self, ps, gone=gone)

    monkeypatch.setattr(ClockHost, "_publish_report", lose_one_answer)
    coord = VirtualCoordinator(hub, run_id, {0, 1}, record=True, resend_s=0.05, batch="off")
    async with await Bus.open(BusConfig.client(hub.locators)) as other:
        host = ClockHost(other, run_id)  # not on the coordinator's bus: releases come as bytes
        tasks = _a_long_step(host, 1.0, long_step)  # its release is repeated meanwhile
        stats = await asyncio.wait_for(coord.run(), 30)
        await asyncio.gather(*tasks)
        skipped = host.repeats_skipped
        await host.close()
    await coord.close()
    assert stats["reason"] == "finished" and coord.log == LONG_STEP_LOG
    assert dropped == [0]  # the long step's answer was lost, and the run still finished
    assert stats["resent"] >= 3 and skipped >= 3  # 0.05 + 0.1 + 0.2 < 1 s, with late timers
    assert len(unpacked) == len(set(unpacked)) == 4  # each release unpacked once, repeats never


async def test_a_lost_release_is_repeated_until_it_arrives(bus, run_id, monkeypatch):
    # The first two releases a host receives are lost (a hub outage): the coordinator repeats
    # them, and the run is the reference heap's.
    original = ClockHost._on_ctl_msg
    lost: list[int] = []

    def lossy(self, msg):
        if "pid" in msg and len(lost) < 2:
            lost.append(msg["pid"])
            return
        original(self, msg)

    monkeypatch.setattr(ClockHost, "_on_ctl_msg", lossy)
    pids = list(range(4))
    stats, log, takes = await _run_local(bus, run_id, pids, resend_s=0.05)
    assert len(lost) == 2 and stats["resent"] >= 2
    assert (log, takes) == reference(pids, SEED, N_WAKES)


async def test_two_hosts_on_one_bus(bus, run_id):
    pids = list(range(6))
    _, log, takes = await _run_local(bus, run_id, pids, hosts=2)
    assert (log, takes) == reference(pids, SEED, N_WAKES)


async def test_same_seed_same_trace_different_seed_different(bus, run_id):
    pids = list(range(5))
    _, log1, _ = await _run_local(bus, run_id + "a", pids, seed=1)
    _, log2, _ = await _run_local(bus, run_id + "b", pids, seed=1)
    _, log3, _ = await _run_local(bus, run_id + "c", pids, seed=2)
    assert log1 == log2
    assert log1 != log3


async def test_sleep_until_in_the_past_raises(bus, run_id):
    coord = VirtualCoordinator(bus, run_id, {0})
    host = ClockHost(bus, run_id)
    seen = []

    async def robot():
        async with host.participant(0) as p:
            await p.sleep_until(2.0)
            with pytest.raises(ClockError, match="time can't go backwards"):
                await p.sleep_until(1.0)
            seen.append(p.now())

    task = asyncio.ensure_future(robot())
    stats = await asyncio.wait_for(coord.run(), 10)
    await task
    assert seen == [2.0] and stats["reason"] == "finished"
    await host.close()


async def test_wake_on_sees_each_message_at_its_send_time(bus, run_id):
    robots = [0, 1, 2]
    coord = VirtualCoordinator(bus, run_id, {keys.SIM_ID, *robots}, record=True)
    host = ClockHost(bus, run_id)
    trace = []

    async def referee():
        async with host.participant(keys.SIM_ID, priority=0, streams=("leg",)) as p:
            while p.now() < 1e9:
                await p.sleep_until(1e9, wake_on=("leg",))
                for e in p.take("leg"):
                    trace.append(("ref", p.now(), e.sender, e.seq, e.t_send))

    async def robot(pid):
        async with host.participant(pid, priority=1, streams=()) as p:
            for i, t in enumerate(_procs.wake_times(SEED, pid, 10)):
                await p.sleep_until(t)
                trace.append(("robot", t, pid, i, t))
                p.publish("leg", b"leg")

    tasks = [asyncio.ensure_future(referee())] + [asyncio.ensure_future(robot(r)) for r in robots]
    stats = await asyncio.wait_for(coord.run(), 20)
    await asyncio.gather(*tasks)
    await host.close()
    robot_events = [x for x in trace if x[0] == "robot"]
    expected = []
    for ev in robot_events:  # the referee runs right after each sender, at the same instant
        expected += [ev, ("ref", ev[1], ev[2], ev[3], ev[1])]
    assert trace == expected
    assert stats["t"] == 1e9


async def test_mission_over_releases_pending_sleeps(bus, run_id):
    coord = VirtualCoordinator(bus, run_id, {0, 1})
    host = ClockHost(bus, run_id)
    out = []

    async def robot(pid):
        async with host.participant(pid) as p:
            while True:
                await p.sleep_until(p.now() + 1.0)
                if pid == 0 and p.now() >= 5.0:
                    coord.stop("enough")
                    out.append(p.now())

    tasks = [asyncio.ensure_future(robot(p)) for p in (0, 1)]
    stats = await asyncio.wait_for(coord.run(), 10)
    await asyncio.wait_for(asyncio.gather(*tasks), 5)  # MissionOver ends the `async with`
    assert stats["reason"] == "enough" and out == [5.0]
    assert host.ended.done()
    await host.close()


async def test_wall_mode_same_api(bus, run_id):
    host = ClockHost(bus, run_id, mode="wall", speed=100.0)
    got = []

    async def listener():
        async with host.participant(1, streams=("radio",)) as p:
            await p.sleep_until(1000.0, wake_on=("radio",))  # woken by the message
            got.extend((e.sender, e.seq, e.payload) for e in p.take("radio"))
            assert p.now() < 1000.0

    async def talker():
        async with host.participant(2, streams=("radio",)) as p:
            await p.sleep_until(p.now() + 1.0)  # 10 ms
            p.publish("radio", b"hi")

    await asyncio.wait_for(asyncio.gather(listener(), talker()), 5)
    assert got == [(2, 0, b"hi")]
    host.end_mission("done")
    late = host.participant(3)
    await late.start()
    with pytest.raises(MissionOver, match="the mission is over"):
        await late.sleep_until(late.now() + 1)
    await host.close()


async def test_a_wall_clock_end_reaches_a_host_that_missed_the_announcement(hub, run_id):
    """The end is a plain put, lost by a host cut off at that moment (a hub restart); the
    announcing host repeats it until it closes, so the host hears it once it is back."""
    ender = ClockHost(hub, run_id, mode="wall", speed=1.0)
    ender.end_mission("ended")
    await asyncio.sleep(0.1)  # the first announcement has come and gone
    async with await Bus.open(BusConfig.client(hub.locators)) as other:
        late = ClockHost(other, run_id, mode="wall", speed=1.0)
        p = late.participant(1)
        await p.start()
        with pytest.raises(MissionOver, match="ended"):
            await asyncio.wait_for(p.sleep_until(p.now() + 60.0), 10)
        assert late.end_reason == "ended"
        await late.close()
    await ender.close()
    assert ender._announce is not None and ender._announce.done()


async def test_malformed_and_duplicate_frames_are_counted(hub, run_id):
    host = ClockHost(hub, run_id, mode="wall", speed=1.0)
    p = host.participant(1, streams=("radio",))
    await p.start()
    # the host ignores its own session's puts (it delivers those directly): inject from another
    async with await Bus.open(BusConfig.client(hub.locators)) as other:
        pub = other.publisher(keys.stream(run_id, "radio", 2))
        for _ in range(2):
            await asyncio.sleep(0.05)
            pub.put(frame(2, 0, 0.0, b"a"))  # the second one is a duplicate
        other.put(keys.stream(run_id, "radio", 3), b"garbage")
        other.put(keys.stream(run_id, "radio", 4), frame(5, 0, 0.0, b"wrong sender"))
        await asyncio.sleep(0.05)
    for _ in range(100):
        await asyncio.sleep(0.01)
        if host.stats["malformed"] == 2 and host.stats["duplicates"] == 1:
            break
    assert (host.stats["malformed"], host.stats["duplicates"]) == (2, 1)
    assert [e.payload for e in p.take("radio")] == [b"a"]
    await host.close()


async def test_a_participant_woken_by_the_radio_among_peers_due_at_the_same_times(bus, run_id):
    # A listener woken by every radio frame, placed after its peers in the tie order, once
    # held the clock forever: the schedule put its possible reply before a peer due at the
    # same instant, and it waited for that peer. Now every frame reaches it once, at its send
    # time, and the mission ends.
    pids = list(range(5))
    listener = 9
    coord = VirtualCoordinator(bus, run_id, {*pids, listener}, record=True)
    host = ClockHost(bus, run_id)
    takes: dict = {}
    heard: list = []

    async def listen():
        async with host.participant(listener, 2, ("radio",), publishes=("radio",)) as p:
            while True:
                await p.sleep_until(1e9, wake_on=("radio",))
                if p.now() >= 1e9:
                    return
                heard.append((p.now(), sorted((e.sender, e.seq) for e in p.take("radio"))))

    tasks = [asyncio.ensure_future(sleeper(host, p, SEED, 12, takes)) for p in pids]
    tasks.append(asyncio.ensure_future(listen()))
    stats = await asyncio.wait_for(coord.run(), 30)
    await _wind_down(coord, [host], tasks)
    assert stats["reason"] == "finished"
    got = [m for _, ms in heard for m in ms]
    assert sorted(got) == sorted((p, i) for p in pids for i in range(12)) and len(set(got)) == len(
        got
    )
    send_times = {t for p in pids for t in _procs.wake_times(SEED, p, 12)}
    assert {t for t, _ in heard} <= send_times


# -- grants: a host releasing its own participants -----------------------------------------


async def _mixed(host, pid: int, seed: int, n: int, rec: dict, leave_at: int | None) -> None:
    """Random wake steps (ties), a radio message on most wake-ups, a leg to the referee on
    some, a scheduled crash (``leave``) at ``leave_at``; records takes and known deaths."""
    rng = keyed_rng(seed, "grant-mix", pid)
    streams, pubs = ("radio", keys.END_STREAM), ("radio", "leg")
    async with host.participant(pid, priority_of(pid), streams, publishes=pubs) as p:
        t = 0.0
        for i in range(n):
            t += float(_procs.STEPS[int(rng.integers(len(_procs.STEPS)))])
            await p.sleep_until(t)
            got = [(e.sender, e.seq) for e in p.take("radio")]
            rec.setdefault(pid, []).append((p.now(), got, sorted(p.lost)))
            if p.take(keys.END_STREAM):
                return
            if i == leave_at:
                await p.leave()
                return
            if rng.random() < 0.7:
                p.publish("radio", b"%d:%d" % (pid, i))
            if rng.random() < 0.2:
                p.publish("leg", b"%d@%d" % (pid, i))


async def _legs_referee(host, rec: dict, end_at: float, quiet: bool = False) -> None:
    """Woken by legs: answers each batch of legs on the radio (``quiet``: answers nothing and
    says so, a horizon at ``end_at``, as the simulator's referee); ends the mission then."""
    async with host.participant(
        keys.SIM_ID, 0, ("leg",), publishes=("radio", keys.END_STREAM)
    ) as p:
        if quiet:
            p.horizon = end_at
        while True:
            await p.sleep_until(end_at, wake_on=("leg",))
            legs = [(e.sender, e.seq) for e in p.take("leg")]
            rec.setdefault(keys.SIM_ID, []).append((p.now(), legs, sorted(p.lost)))
            if p.now() >= end_at:
                p.publish(keys.END_STREAM, b"end")
                return
            if legs and not quiet:
                p.publish("radio", b"ack%d" % len(legs))


async def _run_mixed(
    bus,
    run_id,
    seed: int,
    batch: str,
    placement: list[int],
    referee: int,
    quiet: bool = False,
    **coord_kw,
):
    """Participants ``0..len(placement)-1`` on hosts ``placement[pid]``, the referee on host
    ``referee`` (-1: none; ``quiet``: with a horizon, see :func:`_legs_referee`); every host in
    this process (``coord_kw``: lookahead, parallel)."""
    n_hosts = max([*placement, referee]) + 1
    rng = keyed_rng(seed, "grant-crashes")
    leave = {pid: int(rng.integers(3, 12)) for pid in range(len(placement)) if rng.random() < 0.2}
    roster = set(range(len(placement))) | ({keys.SIM_ID} if referee >= 0 else set())
    coord = VirtualCoordinator(bus, run_id, roster, record=True, batch=batch, **coord_kw)
    hosts = [ClockHost(bus, run_id) for _ in range(n_hosts)]
    rec: dict = {}
    tasks = [
        asyncio.ensure_future(_mixed(hosts[h], pid, seed, 18, rec, leave.get(pid)))
        for pid, h in enumerate(placement)
    ]
    if referee >= 0:
        tasks.append(asyncio.ensure_future(_legs_referee(hosts[referee], rec, 14.0, quiet)))
    stats = await asyncio.wait_for(coord.run(), 30)
    await _wind_down(coord, hosts, tasks)
    return stats, coord.log, rec


@pytest.mark.parametrize("seed", range(8))
async def test_grants_give_the_one_at_a_time_releases(bus, run_id, seed):
    # Hosts releasing their own participants within grants (batch="all", every host) give the
    # coordinator's releases one at a time exactly: the same trace, the same takes, the same
    # deaths known at each wake-up; with ties, priorities, scheduled crashes, participants
    # that finish early, and a referee woken by legs (on a host of its own, on a host shared
    # with robots, or none), robots placed in blocks or at random over 1-3 hosts.
    rng = keyed_rng(seed, "grant-placement")
    n = int(rng.integers(3, 12))
    hosts = int(rng.integers(1, 4))
    blocks = seed % 2 == 0
    placement = (
        [pid * hosts // n for pid in range(n)]
        if blocks
        else [int(rng.integers(hosts)) for _ in range(n)]
    )
    referee = [-1, hosts, 0][seed % 3]
    one = await _run_mixed(bus, run_id + "o", seed, "off", placement, referee)
    batched = await _run_mixed(bus, run_id + "b", seed, "all", placement, referee)
    assert batched[1] == one[1] and batched[2] == one[2]
    assert batched[0]["dead"] == one[0]["dead"] and batched[0]["reason"] == one[0]["reason"]
    assert one[0]["batches"] == 0 and batched[0]["batched"] > 0, batched[0]


@pytest.mark.parametrize("seed", range(4))
async def test_parallel_releases_with_a_referee_woken_by_legs_are_the_one_at_a_time_ones(
    bus, run_id, seed
):
    # With a radio latency, robots run at once over 1-3 hosts while a referee woken by their
    # legs (no latency) answers on the radio, or, quiet until a horizon, lets them run ahead of
    # it as in a mission: every participant's takes and known deaths at every wake-up, and the
    # releases, are those of the one-at-a-time schedule with the same latency (the quiet
    # referee was once released at the clock's latest time, with the legs of robots due after
    # it that had already run).
    rng = keyed_rng(seed, "parallel-placement")
    n = int(rng.integers(4, 12))
    hosts = int(rng.integers(1, 4))
    placement = [int(rng.integers(hosts)) for _ in range(n)]
    la = {"radio": [0.5, 1.0][seed % 2]}
    kw = {"lookahead": la, "batch": "off", "quiet": seed >= 2}
    seq = await _run_mixed(bus, run_id + "s", seed, placement=placement, referee=seed % hosts,
                           parallel=False, **kw)  # fmt: skip
    par = await _run_mixed(bus, run_id + "p", seed, placement=placement, referee=seed % hosts,
                           parallel=True, **kw)  # fmt: skip
    assert par[2] == seq[2] and sorted(par[1]) == sorted(seq[1])
    assert par[0]["dead"] == seq[0]["dead"] and par[0]["reason"] == seq[0]["reason"]
    assert seq[0]["max_concurrent"] == 1 and par[0]["max_concurrent"] > 1, par[0]


async def test_lost_parts_of_a_batch_answer_come_again_whole(bus, run_id, monkeypatch):
    # A part of a host's answer lost on the way (a hub restart) leaves its grant unanswered:
    # the coordinator repeats the grant, the host repeats the whole batch once it has ended,
    # and the coordinator applies what it had not: the same releases as without grants.
    original = ClockHost._send_batch
    sent: set = set()
    lost: list = []

    def lossy(self, msg):
        g, _entries, index, _last = msg["b"]
        if (g, index) not in sent:
            sent.add((g, index))
            if (g + index) % 3 == 1:
                lost.append((g, index))
                return
        original(self, msg)

    monkeypatch.setattr(ClockHost, "_send_batch", lossy)
    coord, hosts, tasks, takes = _start_local(
        bus, run_id, range(6), n=12, hosts=2, resend_s=0.05, batch="all", blocks=True
    )
    stats = await asyncio.wait_for(coord.run(), 60)
    await _wind_down(coord, hosts, tasks)
    assert (coord.log, takes) == reference(list(range(6)), SEED, 12)
    assert len(lost) > 5 and stats["batched"] > 0 and coord.malformed == 0


async def test_a_host_that_releases_past_its_bound_is_refused(bus, run_id, monkeypatch):
    # The coordinator replays a batch through the schedule: a release that the schedule would
    # not have made (here: the host ignores the grant's bound) ends the mission, loudly.
    original = ClockHost._on_grant

    def unbounded(self, msg):
        original(self, {**msg, "bound": [math.inf, math.inf, math.inf]})

    monkeypatch.setattr(ClockHost, "_on_grant", unbounded)
    coord, hosts, tasks, _takes = _start_local(
        bus, run_id, range(4), n=10, hosts=2, batch="all", blocks=True
    )
    stats = await asyncio.wait_for(coord.run(), 30)
    await _wind_down(coord, hosts, tasks)
    assert stats["reason"] == "batch refused" and coord.malformed == 1


async def test_the_remote_default_grants_no_host_of_the_coordinators_process(bus, run_id):
    stats, log, takes = await _run_local(bus, run_id, list(range(6)), hosts=2)
    assert (log, takes) == reference(list(range(6)), SEED, N_WAKES)
    assert stats["batches"] == 0  # in one process a round trip costs no Zenoh hop


# -- across processes -----------------------------------------------------------------------


def _spawn_workers(locator, run_id, groups, n, stall=None):
    # One queue per child: a child killed while holding a shared queue's lock would block others.
    queues, procs = [], []
    for i, pids in enumerate(groups):
        stall_at = stall[1] if stall is not None and stall[0] == i else None
        q = SPAWN.Queue()
        pr = SPAWN.Process(
            target=_procs.clock_child, args=(locator, run_id, pids, SEED, n, q, stall_at)
        )
        pr.start()
        queues.append(q)
        procs.append(pr)
    return queues, procs


async def _gather(queues, timeout_s=30):
    loop = asyncio.get_running_loop()
    takes = {}
    for q in queues:
        takes.update(await loop.run_in_executor(None, get_msg, q, "takes", timeout_s))
    return takes


@pytest.mark.timeout(90)
@pytest.mark.parametrize("placement", ["blocks", "round-robin"])
async def test_virtual_trace_across_three_processes(hub, run_id, placement):
    n = 9
    pids = list(range(n))
    groups = (
        [pids[i::3] for i in range(3)]
        if placement == "round-robin"
        else [pids[0:3], pids[3:6], pids[6:9]]
    )
    queues, procs = _spawn_workers(hub.locators[0], run_id, groups, N_WAKES)
    try:
        coord = VirtualCoordinator(hub, run_id, set(pids), record=True)
        stats = await asyncio.wait_for(coord.run(), 60)
        takes = await _gather(queues)
    finally:
        for pr in procs:
            pr.join(15)
    ref_releases, ref_takes = reference(pids, SEED, N_WAKES)
    assert coord.log == ref_releases
    assert takes == ref_takes
    # identical to the one-process run
    async with await Bus.open() as b:
        _, log1, takes1 = await _run_local(b, run_id + "local", pids)
    assert log1 == coord.log and takes1 == takes
    assert [pr.exitcode for pr in procs] == [0, 0, 0]
    assert stats["reason"] == "finished"
    # in blocks, the hosts released some of their participants within grants (32 of 225)
    assert placement != "blocks" or stats["batched"] > 0, stats
    await coord.close()


@pytest.mark.parametrize(("n", "latency", "hosts"), [(4, 0.5, 1), (10, 1.0, 2), (10, 2.5, 3)])
async def test_lookahead_gives_the_reference_takes_in_parallel(bus, run_id, n, latency, hosts):
    # With a radio latency L, a take at t holds every frame sent at <= t - L: the parallel
    # schedule (all safe participants at once, several hosts) gives exactly the reference's
    # takes, with ties (step lengths 0.5-2 s) and L both below and above a step.
    pids = list(range(n))
    la = {"radio": latency}
    _, log, takes = await _run_local(bus, run_id, pids, hosts=hosts, lookahead=la)
    _, seq_log, seq_takes = await _run_local(bus, run_id + "s", pids, lookahead=la, par=False)
    ref_releases, ref_takes = reference(pids, SEED, N_WAKES, latency=latency)
    assert takes == ref_takes and seq_takes == ref_takes
    assert seq_log == ref_releases  # one at a time: the heap's order
    assert sorted(log) == sorted(ref_releases)  # in parallel: the same releases


def test_schedule_releases_every_safe_participant_at_once():
    s = Schedule({0, 1, 2}, lookahead={"radio": 1.0})
    for p, wake in ((0, 1.0), (1, 1.5), (2, 2.5)):
        s.on_alive(p, True)
        s.on_report("h", p, 0, wake, (), {}, False, 0, False, ["radio"], ["radio"], None)
    first, second = s.next(), s.next()
    assert (first.pid, first.t) == (0, 1.0) and (second.pid, second.t) == (1, 1.5)
    assert s.next() is None  # 2 at 2.5: a frame 0 sends at 1.0 arrives at 2.0 <= 2.5
    s.on_report("h", 0, 1, 9.0, (), {"radio": 1}, False, 0, False, ["radio"], ["radio"], None)
    assert s.next() is None  # 1 (running at 1.5) may still send one due at 2.5
    s.on_report("h", 1, 1, 9.0, (), {"radio": 1}, False, 0, False, ["radio"], ["radio"], None)
    rel = s.next()
    assert (rel.pid, rel.cut) == (2, {"radio": {0: 1, 1: 1}})  # both sent <= 2.5 - 1.0


@pytest.mark.timeout(90)
async def test_lookahead_across_three_processes_gives_the_reference_takes(hub, run_id):
    pids = list(range(9))
    groups = [pids[i::3] for i in range(3)]  # round robin: every process owes every other
    queues, procs = _spawn_workers(hub.locators[0], run_id, groups, N_WAKES)
    try:
        coord = VirtualCoordinator(hub, run_id, set(pids), lookahead={"radio": 1.0})
        stats = await asyncio.wait_for(coord.run(), 60)
        takes = await _gather(queues)
    finally:
        for pr in procs:
            pr.join(15)
    assert takes == reference(pids, SEED, N_WAKES, latency=1.0)[1]
    assert stats["reason"] == "finished" and [pr.exitcode for pr in procs] == [0, 0, 0]
    await coord.close()


@pytest.mark.slow
@pytest.mark.timeout(90)
async def test_sigkill_of_a_worker_mid_run(hub, run_id):
    pids = list(range(6))
    groups = [[0, 1], [2, 3], [4, 5]]
    queues, procs = _spawn_workers(hub.locators[0], run_id, groups, N_WAKES, stall=(1, 5))
    t0 = time.monotonic()
    try:
        coord = VirtualCoordinator(hub, run_id, set(pids), record=True)
        run = asyncio.ensure_future(coord.run())
        loop = asyncio.get_running_loop()
        victim = await loop.run_in_executor(None, get_msg, queues[1], "stall", 30)
        os.kill(victim, signal.SIGKILL)
        stats = await asyncio.wait_for(run, 30)
        takes = await _gather([queues[0], queues[2]])
    finally:
        for pr in procs:
            pr.join(15)
    assert stats["dead"] == [2, 3] and stats["finished"] == [0, 1, 4, 5]
    assert {p: len(v) for p, v in takes.items()} == dict.fromkeys([0, 1, 4, 5], N_WAKES)
    assert procs[1].exitcode == -signal.SIGKILL and procs[0].exitcode == procs[2].exitcode == 0
    assert time.monotonic() - t0 < 45
    await coord.close()


@pytest.mark.timeout(90)
async def test_wake_on_across_processes(hub, run_id):
    # The simulator's shape: a referee next to the coordinator, robots in two other processes.
    robots, n = [0, 1, 2, 3], 15
    procs = [
        SPAWN.Process(target=_procs.leg_child, args=(hub.locators[0], run_id, g, SEED, n))
        for g in ([0, 1], [2, 3])
    ]
    for pr in procs:
        pr.start()
    coord = VirtualCoordinator(hub, run_id, {keys.SIM_ID, *robots}, record=True)
    host = ClockHost(hub, run_id)
    seen = []

    async def referee():
        async with host.participant(keys.SIM_ID, priority=0, streams=("leg",)) as p:
            while p.now() < 1e9:
                await p.sleep_until(1e9, wake_on=("leg",))
                seen.extend((p.now(), e.sender, e.t_send, e.payload) for e in p.take("leg"))

    try:
        task = asyncio.ensure_future(referee())
        stats = await asyncio.wait_for(coord.run(), 60)
        await task
    finally:
        for pr in procs:
            pr.join(15)
    ref = sorted((t, 1, r) for r in robots for t in _procs.wake_times(SEED, r, n))
    assert seen == [(t, r, t, f"{r}@{t}".encode()) for t, _, r in ref]
    expected_log = []
    for t, _, r in ref:  # each robot's release is followed by the referee's, same instant
        expected_log += [(t, r), (t, keys.SIM_ID)]
    assert coord.log == [*expected_log, (1e9, keys.SIM_ID)]
    assert stats["reason"] == "finished" and [pr.exitcode for pr in procs] == [0, 0]
    await host.close()


async def test_gate_timeout_names_the_missing_message(bus, run_id):
    import msgpack

    from transport.errors import GateTimeout

    coord = VirtualCoordinator(bus, run_id, {0, 1})
    host = ClockHost(bus, run_id, gate_timeout_s=0.3)
    # a fake participant 1 that claims one radio message it never sent
    token = bus.declare_token(keys.alive(run_id, 1))
    fake = bus.publisher(keys.clock(run_id, "rep", "fakehost"), block=True)
    errors = []

    async def robot():
        async with host.participant(0, streams=("radio",)) as p:
            with pytest.raises(GateTimeout) as exc:
                await p.sleep_until(1.0)
            errors.append(str(exc.value))

    task = asyncio.ensure_future(robot())
    run = asyncio.ensure_future(coord.run())
    await asyncio.sleep(0.05)
    fake.put(msgpack.packb({"h": "fakehost", "r": [[1, 0, 10.0, [], {"radio": 1}, False, 0]]}))
    await asyncio.wait_for(task, 5)
    assert "participant 0 at t=1" in errors[0]
    assert "(stream 'radio', sender 1, seq 0)" in errors[0]
    coord.stop("test over")
    assert (await run)["reason"] == "test over"
    token.close()
    await host.close()


async def test_simultaneous_scheduled_crashes_are_dated_by_their_release_in_one_process(
    bus, run_id
):
    """Two participants of one host leave at the same release time, with a latency (the
    parallel schedule) and no grace period (one process: a token's DELETE is a death at once).
    Each death must be keyed by its own release, whatever the order in which the tokens' DELETEs
    and the last reports are drained: a DELETE handled before its report dated the death by
    when it was noticed, and the survivors learnt of it later in some runs (a case-4 mission
    that did not repeat, docs/performance.md Round 10). Repeated, since it was a race."""
    for k in range(8):
        run = f"{run_id}-{k}"
        coord = VirtualCoordinator(
            bus, run, {0, 1, 2, 3}, grace_s=0.0, lookahead={"radio": 0.2}, parallel=True
        )
        host = ClockHost(bus, run, grace_s=0.0)
        seen: dict[int, list] = {}

        async def crasher(host: ClockHost, pid: int) -> None:
            async with host.participant(pid, 0, ("radio",), publishes=("radio",)) as p:
                await p.sleep_until(0.5)
                if pid == 1:  # blocking work, as a robot's before it stops: the first
                    time.sleep(0.02)  # DELETE's callback is queued meanwhile
                await p.leave()
                if pid == 1:
                    time.sleep(0.02)  # and this one's DELETE joins it before it runs

        async def survivor(host: ClockHost, pid: int, seen: dict) -> None:
            async with host.participant(pid, 0, ("radio",), publishes=("radio",)) as p:
                for t in (0.6, 1.0, 2.0):
                    await p.sleep_until(t)
                    seen.setdefault(pid, []).append((t, sorted(p.lost)))

        tasks = [asyncio.ensure_future(crasher(host, p)) for p in (0, 1)]
        tasks += [asyncio.ensure_future(survivor(host, p, seen)) for p in (2, 3)]
        stats = await asyncio.wait_for(coord.run(), 30)
        await _wind_down(coord, [host], tasks)
        assert stats["reason"] == "finished", (k, stats)
        assert [coord.schedule.p[p].death for p in (0, 1)] == [(0.5, 0, 0), (0.5, 0, 1)], k
        # deaths are visible one latency after them: not at 0.6, both from 0.7 on
        want = [(0.6, []), (1.0, [0, 1]), (2.0, [0, 1])]
        assert seen == {2: want, 3: want}, (k, seen)
