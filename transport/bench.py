"""Transport benchmarks for ``swarm bench transport`` (each runs in well under 20 s).

- :func:`bench_virtual_clock`: releases per second of the virtual clock with N participants
  spread over P processes (P = 1: one embedded session; P > 1: a hub here with the coordinator,
  P spawned workers as clients), each waking at seeded times and broadcasting on ``radio``;
  with grants (hosts releasing their own participants in batches) or without.
- :func:`bench_bus`: a spawned client and a hub here: radio msgs/s across processes, one-way
  latency p50/p99 (paced messages, both ends stamp ``time.monotonic_ns``, which is system-wide on
  Linux), and query round trip p50.

Both are synchronous (they run their own event loop); call them from a script, not a loop.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import statistics
import struct
import time
import uuid

from transport.bus import Bus, BusConfig
from transport.clock_host import ClockHost
from transport.rng import keyed_rng
from transport.vclock import VirtualCoordinator

__all__ = ["bench_bus", "bench_virtual_clock"]

_SPAWN = multiprocessing.get_context("spawn")
_STEPS = (0.5, 1.0, 1.0, 2.0)


async def _sleeper(host: ClockHost, pid: int, wakes: int, seed: int) -> None:
    rng = keyed_rng(seed, "bench", pid)
    async with host.participant(pid, priority=0, streams=("radio",)) as p:
        t = 0.0
        for i in range(wakes):
            t += _STEPS[int(rng.integers(len(_STEPS)))]
            await p.sleep_until(t)
            p.take("radio")
            p.publish("radio", b"%d:%d" % (pid, i) + bytes(64))


def _clock_worker(locator: str, run: str, pids: list[int], wakes: int, seed: int) -> None:
    async def main() -> None:
        async with await Bus.open(BusConfig.client([locator])) as bus:
            host = ClockHost(bus, run)
            tasks = [asyncio.ensure_future(_sleeper(host, p, wakes, seed)) for p in pids]
            await host.wait_end()
            await asyncio.gather(*tasks, return_exceptions=True)
            await host.close()

    asyncio.run(main())


def bench_virtual_clock(
    n_participants: int = 10,
    processes: int = 1,
    events: int = 5000,
    seed: int = 0,
    batch: str = "remote",
) -> dict:
    """Measure the virtual clock. Returns ``{events, events_per_s, ms_per_event, batched, ...}``.

    ``events`` is rounded up to a multiple of ``n_participants``; participants are placed on
    processes in consecutive blocks. ``batch``: the coordinator's (``"off"``: one release per
    round trip); ``batched`` counts the releases hosts made within grants.
    """
    if n_participants < 1 or processes < 1 or events < 1:
        raise ValueError(
            "n_participants, processes and events must be >= 1 "
            f"(got {n_participants}, {processes}, {events})"
        )
    wakes = -(-events // n_participants)
    run = "bench" + uuid.uuid4().hex[:8]
    pids = list(range(n_participants))

    async def main() -> dict:
        config = BusConfig.embedded() if processes == 1 else BusConfig.hub()
        async with await Bus.open(config) as bus:
            coord = VirtualCoordinator(bus, run, set(pids), batch=batch)
            procs, tasks, host = [], [], None
            if processes == 1:
                host = ClockHost(bus, run)
                tasks = [asyncio.ensure_future(_sleeper(host, p, wakes, seed)) for p in pids]
            else:
                size = -(-n_participants // processes)
                for i in range(processes):
                    share = pids[i * size : (i + 1) * size]
                    if share:
                        pr = _SPAWN.Process(
                            target=_clock_worker,
                            args=(bus.locators[0], run, share, wakes, seed),
                        )
                        pr.start()
                        procs.append(pr)
            try:
                stats = await asyncio.wait_for(coord.run(), 60)
            finally:
                await asyncio.gather(*tasks, return_exceptions=True)
                if host is not None:
                    await host.close()
                await coord.close()
                loop = asyncio.get_running_loop()
                for pr in procs:
                    await loop.run_in_executor(None, pr.join, 15)
        ev = stats["events"]
        return {
            "n_participants": n_participants,
            "processes": processes,
            "events": ev,
            "events_per_s": stats["events_per_s"],
            "ms_per_event": 1000.0 * stats["run_wall_s"] / ev if ev else float("nan"),
            "run_wall_s": stats["run_wall_s"],
            "wall_s": stats["wall_s"],
            "reason": stats["reason"],
            "batches": stats["batches"],
            "batched": stats["batched"],
        }

    return asyncio.run(main())


# -- bus ------------------------------------------------------------------------------------

_STAMP = struct.Struct("<q")


def _bus_worker(locator: str, prefix: str, messages: int, latency_msgs: int, size: int) -> None:
    async def main() -> None:
        async with await Bus.open(BusConfig.client([locator])) as bus:
            go, done = asyncio.Event(), asyncio.Event()
            bus.subscribe_callback(f"{prefix}/go", lambda k, p: go.set())
            bus.subscribe_callback(f"{prefix}/bye", lambda k, p: done.set())

            async def echo(key: str, payload: bytes) -> bytes:
                return payload

            bus.serve(f"{prefix}/rtt", echo)
            token = bus.declare_token(f"{prefix}/alive")
            out = bus.publisher(f"{prefix}/radio/0", block=True)
            await go.wait()
            pad = bytes(max(0, size - _STAMP.size))
            for _ in range(latency_msgs):  # paced: latency without queueing
                out.put(_STAMP.pack(time.monotonic_ns()) + pad)
                await asyncio.sleep(0.001)
            out.put(b"burst")
            for _ in range(messages):
                out.put(_STAMP.pack(time.monotonic_ns()) + pad)
            out.put(b"end")
            await asyncio.wait_for(done.wait(), 30)
            del token

    asyncio.run(main())


def bench_bus(
    messages: int = 20_000, payload_bytes: int = 400, latency_msgs: int = 500, queries: int = 500
) -> dict:
    """Measure the bus across two processes on loopback (hub here, spawned client).

    Returns ``{msgs_per_s, latency_ms_p50, latency_ms_p99, query_rtt_ms_p50, ...}``.
    """
    prefix = "bench/" + uuid.uuid4().hex[:8]

    async def main() -> dict:
        async with await Bus.open(BusConfig.hub()) as bus:
            loop = asyncio.get_running_loop()
            alive = asyncio.Event()
            bus.watch_liveliness(f"{prefix}/alive", lambda k, a: a and alive.set())
            lat: list[float] = []
            state = {"phase": "latency", "n": 0, "t0": 0.0, "t1": 0.0}
            finished = asyncio.Event()

            def on_radio(key: str, payload: bytes) -> None:
                if payload == b"burst":
                    state["phase"], state["t0"] = "burst", time.perf_counter()
                elif payload == b"end":
                    state["t1"] = time.perf_counter()
                    finished.set()
                elif state["phase"] == "latency":
                    lat.append((time.monotonic_ns() - _STAMP.unpack_from(payload)[0]) / 1e6)
                else:
                    state["n"] += 1

            bus.subscribe_callback(f"{prefix}/radio/*", on_radio)
            proc = _SPAWN.Process(
                target=_bus_worker,
                args=(bus.locators[0], prefix, messages, latency_msgs, payload_bytes),
            )
            proc.start()
            try:
                await asyncio.wait_for(alive.wait(), 20)
                rtt = []
                body = bytes(payload_bytes)
                for _ in range(queries):
                    t = time.perf_counter()
                    await bus.query(f"{prefix}/rtt", body, 2.0)
                    rtt.append((time.perf_counter() - t) * 1000)
                go = bus.publisher(f"{prefix}/go", block=True)
                deadline = time.monotonic() + 5
                while not go.matching() and time.monotonic() < deadline:
                    await asyncio.sleep(0.001)
                go.put(b"go")
                await asyncio.wait_for(finished.wait(), 30)
                go.close()
                bus.publisher(f"{prefix}/bye", block=True).put(b"")
            finally:
                await loop.run_in_executor(None, proc.join, 15)
            span = state["t1"] - state["t0"]
            q = statistics.quantiles(lat, n=100) if len(lat) >= 2 else [float("nan")] * 99
            return {
                "messages": messages,
                "received": state["n"],
                "payload_bytes": payload_bytes,
                "msgs_per_s": state["n"] / span if span > 0 else float("nan"),
                "latency_ms_p50": statistics.median(lat) if lat else float("nan"),
                "latency_ms_p99": q[98],
                "query_rtt_ms_p50": statistics.median(rtt),
                "query_rtt_ms_p99": statistics.quantiles(rtt, n=100)[98],
            }

    return asyncio.run(main())
