"""Helpers for the bus and clock tests: workloads, their reference model, spawned children.

Children are started with ``multiprocessing.get_context("spawn")`` (never fork a process with a
Zenoh session open) and report back through a spawn-context queue.
"""

from __future__ import annotations

import asyncio
import heapq
import multiprocessing
import os
import time

from transport.rng import keyed_rng

SPAWN = multiprocessing.get_context("spawn")
STEPS = (0.5, 1.0, 1.0, 2.0)  # few distinct step lengths: many ties


def wake_times(seed: int, pid: int, n: int) -> list[float]:
    rng = keyed_rng(seed, "test-wakes", pid)
    t, out = 0.0, []
    for _ in range(n):
        t += float(STEPS[int(rng.integers(len(STEPS)))])
        out.append(t)
    return out


def priority_of(pid: int) -> int:
    return pid % 3  # mixes priority into the tie rule


def reference(pids, seed: int, n: int, latency: float = 0.0):
    """Single-threaded model: releases by (t, priority, pid); each sees all earlier sends - or,
    with a stream latency ``L > 0``, every send at a time ``<= t - L`` it has not seen yet.

    Returns (releases [(t, pid)], takes {pid: [(t, [(sender, seq), ...]), ...]}).
    """
    if latency > 0:
        return _reference_delayed(pids, seed, n, latency)
    heap = []
    times = {p: wake_times(seed, p, n) for p in pids}
    for p in pids:
        heapq.heappush(heap, (times[p][0], priority_of(p), p, 0))
    log: list[tuple[int, int]] = []  # (sender, seq) in send order
    sent = dict.fromkeys(pids, 0)
    seen = dict.fromkeys(pids, 0)  # index into log
    releases, takes = [], {p: [] for p in pids}
    while heap:
        t, _, p, i = heapq.heappop(heap)
        releases.append((t, p))
        new = sorted(m for m in log[seen[p] :] if m[0] != p)
        seen[p] = len(log)
        takes[p].append((t, new))
        log.append((p, sent[p]))
        sent[p] += 1
        if i + 1 < n:
            heapq.heappush(heap, (times[p][i + 1], priority_of(p), p, i + 1))
    return releases, takes


def _reference_delayed(pids, seed: int, n: int, latency: float):
    heap = []
    times = {p: wake_times(seed, p, n) for p in pids}
    for p in pids:
        heapq.heappush(heap, (times[p][0], priority_of(p), p, 0))
    log: list[tuple[float, int, int]] = []  # (send time, sender, seq)
    sent = dict.fromkeys(pids, 0)
    taken: dict[int, set] = {p: set() for p in pids}
    releases, takes = [], {p: [] for p in pids}
    while heap:
        t, _, p, i = heapq.heappop(heap)
        releases.append((t, p))
        new = sorted(
            (q, k) for ts, q, k in log if q != p and ts <= t - latency and (q, k) not in taken[p]
        )
        taken[p].update(new)
        takes[p].append((t, new))
        log.append((t, p, sent[p]))
        sent[p] += 1
        if i + 1 < n:
            heapq.heappush(heap, (times[p][i + 1], priority_of(p), p, i + 1))
    return releases, takes


async def sleeper(
    host, pid: int, seed: int, n: int, takes: dict, stall_at: int | None = None, on_stall=None
) -> None:
    """Wake at the seeded times, record what take() gives, broadcast one message per wake."""
    async with host.participant(
        pid, priority_of(pid), streams=("radio",), publishes=("radio",)
    ) as p:
        rec = takes.setdefault(pid, [])
        for i, t in enumerate(wake_times(seed, pid, n)):
            await p.sleep_until(t)
            rec.append((p.now(), [(e.sender, e.seq) for e in p.take("radio")]))
            if stall_at is not None and i == stall_at:
                on_stall()
                await asyncio.sleep(3600)  # hold the clock until killed
            p.publish("radio", f"{pid}:{i}".encode())


def clock_child(locator: str, run: str, pids, seed: int, n: int, q, stall_at=None) -> None:
    """A worker process: one client bus, one host, participants ``pids``; sends back takes."""
    from transport.bus import Bus, BusConfig
    from transport.clock_host import ClockHost

    async def main() -> None:
        async with await Bus.open(BusConfig.client([locator])) as bus:
            host = ClockHost(bus, run)
            takes: dict = {}

            def on_stall() -> None:
                q.put(("stall", os.getpid()))

            tasks = [
                asyncio.ensure_future(sleeper(host, p, seed, n, takes, stall_at, on_stall))
                for p in pids
            ]
            await host.wait_end()
            await asyncio.gather(*tasks, return_exceptions=True)
            q.put(("takes", takes))
            await host.close()

    asyncio.run(main())


def bus_child(locator: str, prefix: str, q) -> None:
    """Echo child: token ``<prefix>/alive/child``, echoes ``<prefix>/down/*`` on
    ``<prefix>/up/child``, serves ``<prefix>/echo``; exits cleanly on a ``stop`` message."""
    from transport.bus import Bus, BusConfig

    async def main() -> None:
        async with await Bus.open(BusConfig.client([locator])) as bus:
            stop = asyncio.Event()
            up = bus.publisher(f"{prefix}/up/child", block=True)

            def on_down(key: str, payload: bytes) -> None:
                if payload == b"stop":
                    stop.set()
                else:
                    up.put(payload)

            async def echo(key: str, payload: bytes) -> bytes:
                return payload[::-1]

            bus.subscribe_callback(f"{prefix}/down/*", on_down)
            sub = bus.subscribe(f"{prefix}/noise/**")  # an idle subscriber left active at exit
            bus.serve(f"{prefix}/echo", echo)
            token = bus.declare_token(f"{prefix}/alive/child")
            q.put(("ready", os.getpid()))
            await stop.wait()
            q.put(("bye", time.time()))
            del sub, token

    asyncio.run(main())


def get_msg(q, kind: str, timeout_s: float = 20.0):
    """The next message of ``kind`` from a queue (others are returned with it, in order)."""
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError(f"no {kind!r} message from the child within {timeout_s} s")
        msg = q.get(timeout=left)
        if msg[0] == kind:
            return msg[1]


_LEAKED: list = []


def bus_child_no_close(locator: str, prefix: str) -> None:
    """Leaves its session open with active subscribers when the process ends."""
    from transport.bus import Bus, BusConfig

    async def main() -> Bus:
        bus = await Bus.open(BusConfig.client([locator]))
        bus.subscribe_callback(f"{prefix}/a/**", lambda k, p: None)
        bus.subscribe(f"{prefix}/b/**")
        bus.declare_token(f"{prefix}/alive/leaky")
        await asyncio.sleep(0.05)
        return bus

    _LEAKED.append(asyncio.run(main()))  # still referenced at interpreter exit


async def leg_robot(host, pid: int, seed: int, n: int) -> None:
    """Publishes one ``leg`` per wake-up (priority 1: after a priority-0 referee at ties)."""
    async with host.participant(pid, priority=1, streams=()) as p:
        for t in wake_times(seed, pid, n):
            await p.sleep_until(t)
            p.publish("leg", f"{pid}@{t}".encode())


def leg_child(locator: str, run: str, pids, seed: int, n: int) -> None:
    from transport.bus import Bus, BusConfig
    from transport.clock_host import ClockHost

    async def main() -> None:
        async with await Bus.open(BusConfig.client([locator])) as bus:
            host = ClockHost(bus, run)
            tasks = [asyncio.ensure_future(leg_robot(host, p, seed, n)) for p in pids]
            await host.wait_end()
            await asyncio.gather(*tasks, return_exceptions=True)
            await host.close()

    asyncio.run(main())
