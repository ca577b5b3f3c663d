"""One time origin for a wall-clock mission: a start barrier and clock offsets.

On the virtual clock the coordinator decides every instant, so parts need no common clock. On
the wall clock each part counts mission time from an epoch, and parts started seconds apart, or
on machines whose clocks disagree, would otherwise live in different missions. So:

- :class:`StartBarrier` (the coordinator's side, next to the simulator) answers ``clock/time``
  with its clock and ``clock/join`` with the state of the start. Hosts join by asking
  ``clock/join`` with their id and participants; once the joined hosts cover the simulator and
  every expected robot, it fixes the mission epoch (its ``time.time()`` plus a margin) and says
  so on ``clock/epoch``. A host that asks to join after that is refused.
- :func:`join_start` (every host, the simulator's too) measures its clock's offset to the
  coordinator's (``clock/time``, best of a few round trips), refuses to start when it exceeds the
  tolerance, joins, waits for the start and returns the epoch in its own clock.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Iterable

import msgpack

from transport import keys
from transport.bus import Bus
from transport.errors import ClockError

__all__ = [
    "MAX_OFFSET_S",
    "START_MARGIN_S",
    "ClockOffset",
    "StartBarrier",
    "join_start",
    "measure_offset",
]

log = logging.getLogger(__name__)

START_MARGIN_S = 0.5
"""The epoch lies this far after the barrier opens, so every part hears it before time 0."""
MAX_OFFSET_S = 0.25
"""A part whose clock is further than this from the coordinator's refuses to start (at
V = 0.1 m/s that is 2.5 cm, half the success radius)."""
OFFSET_SAMPLES = 5


class StartBarrier:
    """The coordinator's side of the wall-clock start (see the module docstring).

    Hosts join by asking ``clock/join`` with their host id and participants; the barrier opens
    once the joined hosts cover the roster. A host that asks after it opened, and was not among
    those that joined, is refused.

    Args:
        bus: the coordinator's bus.
        run: the run id.
        roster: the participant ids that must join before the mission starts.
        speed: the wall clock's speed-up (announced with the epoch).
    """

    def __init__(self, bus: Bus, run: str, roster: Iterable[int], speed: float = 1.0) -> None:
        self.bus = bus
        self.run = keys.validate_run_id(run)
        self.roster = frozenset(roster)
        self.speed = float(speed)
        self.epoch: float | None = None
        self.hosts: dict[str, frozenset[int]] = {}
        self.refused: list[str] = []
        self._present: set[int] = set()
        self._ready = asyncio.Event()
        self._pub = bus.publisher(keys.clock(self.run, "epoch"), reliable=True, block=True)
        self._owned = [
            self._pub,
            bus.serve(keys.clock(self.run, "time"), self._on_time),
            bus.serve(keys.clock(self.run, "join"), self._on_join),
        ]

    def missing(self) -> list[int]:
        """Rostered participants not joined yet."""
        return sorted(self.roster - self._present)

    async def _on_time(self, _key: str, _payload: bytes) -> bytes:
        return msgpack.packb({"t": time.time()})

    async def _on_join(self, _key: str, payload: bytes) -> bytes:
        try:
            msg = msgpack.unpackb(payload)
            host, pids = str(msg["h"])[:200], frozenset(int(p) for p in msg["p"])
        except Exception:
            raise ValueError("a join is {h: host id, p: [participant ids]}") from None
        if self.epoch is None:
            self.hosts[host] = pids
            self._present |= pids & self.roster
            if self.roster <= self._present:
                self._ready.set()
            return msgpack.packb({"state": "waiting"})
        if host not in self.hosts:
            if host not in self.refused:
                self.refused.append(host)
                log.warning("host %s asked to join after the start; refused", host)
            return msgpack.packb({"state": "refused", "epoch": self.epoch})
        return msgpack.packb(self._announcement())

    def _announcement(self) -> dict:
        return {"state": "started", "epoch": self.epoch, "speed": self.speed}

    async def open(self, timeout_s: float) -> float:
        """Wait for every rostered participant, then announce the epoch; returns it.

        Raises:
            TimeoutError: not everyone joined in time; the message names who is missing.
        """
        try:
            await asyncio.wait_for(self._ready.wait(), timeout_s)
        except TimeoutError:
            who = ", ".join(keys.participant_name(p) for p in self.missing())
            raise TimeoutError(
                f"participant(s) {who} did not join within {timeout_s:g} s"
            ) from None
        self.epoch = time.time() + START_MARGIN_S
        self._pub.put(msgpack.packb(self._announcement()))
        return self.epoch

    def close(self) -> None:
        for obj in self._owned:
            obj.close()


class ClockOffset:
    """``coordinator clock - local clock`` (s), with the round trip it was measured over."""

    def __init__(self, offset_s: float, rtt_s: float) -> None:
        self.offset_s = offset_s
        self.rtt_s = rtt_s

    def __repr__(self) -> str:
        return f"ClockOffset(offset_s={self.offset_s:.6f}, rtt_s={self.rtt_s:.6f})"


async def measure_offset(bus: Bus, run: str, samples: int = OFFSET_SAMPLES) -> ClockOffset:
    """The offset of the coordinator's clock from this one (NTP-style, best round trip).

    Raises:
        ClockError: the coordinator does not answer ``clock/time``.
    """
    best: ClockOffset | None = None
    for _ in range(samples):
        t0 = time.time()
        replies = await bus.query(keys.clock(run, "time"), b"", timeout_s=2.0)
        t1 = time.time()
        for r in replies:
            try:
                tc = float(msgpack.unpackb(r.payload)["t"]) if r.ok else None
            except Exception:
                tc = None
            if tc is not None and (best is None or t1 - t0 < best.rtt_s):
                best = ClockOffset(tc - (t0 + t1) / 2, t1 - t0)
    if best is None:
        raise ClockError(f"run {run}: the coordinator does not answer clock/time")
    return best


async def join_start(
    bus: Bus,
    run: str,
    host: str,
    pids: Iterable[int],
    *,
    max_offset_s: float = MAX_OFFSET_S,
    timeout_s: float = 3600.0,
) -> tuple[float, float]:
    """Join a wall-clock mission's start: ``(epoch in this host's clock, speed)``.

    Args:
        bus: this host's bus.
        run: the run id.
        host: this host's id (``ClockHost.id``).
        pids: the participants it hosts.

    Raises:
        ClockError: this clock is too far from the coordinator's, this host asked to join
            after the mission started, or no start came within ``timeout_s``.
    """
    pids = sorted(pids)
    join = msgpack.packb({"h": host, "p": pids})
    announced = asyncio.Event()
    sub = bus.subscribe_callback(keys.clock(run, "epoch"), lambda _k, _d: announced.set())
    deadline = time.monotonic() + timeout_s
    try:
        offset = None
        while offset is None:
            try:
                offset = await measure_offset(bus, run)
            except ClockError:
                if time.monotonic() > deadline:
                    raise
                await asyncio.sleep(0.2)  # the coordinator may not be there yet
        if abs(offset.offset_s) > max_offset_s:
            raise ClockError(
                f"run {run}: this clock is {offset.offset_s:+.3f} s off the coordinator's "
                f"(tolerance {max_offset_s:g} s); synchronise the clocks (NTP/PTP) first"
            )
        while True:
            answer = None
            for r in await bus.query(keys.clock(run, "join"), join, timeout_s=2.0):
                with contextlib.suppress(Exception):
                    answer = msgpack.unpackb(r.payload) if r.ok else answer
            state = answer.get("state") if isinstance(answer, dict) else None
            if state == "started":
                return float(answer["epoch"]) - offset.offset_s, float(answer["speed"])
            if state == "refused":
                who = ", ".join(keys.participant_name(p) for p in pids)
                raise ClockError(
                    f"run {run} had already started when participant(s) {who} joined too late "
                    "(start every part before the simulator's start barrier opens)"
                )
            if time.monotonic() > deadline:
                raise ClockError(f"run {run}: no start announced within {timeout_s:g} s")
            announced.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(announced.wait(), 0.5)
    finally:
        sub.close()
