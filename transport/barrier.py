"""One time origin for a wall-clock mission: a start barrier and clock offsets.

On the virtual clock the coordinator decides every instant, so parts need no common clock. On
the wall clock each part counts mission time from an epoch, and parts started seconds apart, or
on machines whose clocks disagree, would otherwise live in different missions. So:

- :class:`StartBarrier` (the coordinator's side, next to the simulator) waits until the
  simulator and every expected robot have joined (their liveliness tokens), then announces the
  mission epoch: ``clock/epoch`` ``{epoch, speed, joined}``, published and also served as a
  queryable, in the coordinator's ``time.time()``. It answers ``clock/time`` with its clock.
- :func:`join_start` (every other host) measures its clock's offset to the coordinator's
  (``clock/time``, best of a few round trips), refuses to start when it exceeds the tolerance,
  waits for the epoch, refuses to start if its participants are not among those that joined
  (they came too late), and returns the epoch in its own clock.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Iterable

import msgpack

from transport import keys
from transport.bus import Bus
from transport.errors import ClockError
from transport.presence import Presence, participant_of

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
        self.joined: frozenset[int] = frozenset()
        self._present: set[int] = set()
        self._ready = asyncio.Event()
        self._pub = bus.publisher(keys.clock(self.run, "epoch"), reliable=True, block=True)
        self._owned = [
            self._pub,
            bus.serve(keys.clock(self.run, "time"), self._on_time),
            bus.serve(keys.clock(self.run, "epoch"), self._on_epoch),
        ]
        self._presence = Presence(bus, keys.alive_all(self.run), grace_s=0.0, on_back=self._back)

    def _back(self, key: str) -> None:
        pid = participant_of(key)
        if pid is None or self.epoch is not None:
            if pid is not None and pid not in self.joined and self.epoch is not None:
                log.warning("participant %s joined after the start; it will be refused", pid)
            return
        self._present.add(pid)
        if self.roster <= self._present:
            self._ready.set()

    def missing(self) -> list[int]:
        """Rostered participants not joined yet."""
        return sorted(self.roster - self._present)

    async def _on_time(self, _key: str, _payload: bytes) -> bytes:
        return msgpack.packb({"t": time.time()})

    async def _on_epoch(self, _key: str, _payload: bytes) -> bytes:
        return msgpack.packb(self._announcement())

    def _announcement(self) -> dict:
        if self.epoch is None:
            return {"state": "waiting"}
        return {
            "state": "started",
            "epoch": self.epoch,
            "speed": self.speed,
            "joined": sorted(self.joined),
        }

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
        self.joined = frozenset(self._present)
        self.epoch = time.time() + START_MARGIN_S
        self._pub.put(msgpack.packb(self._announcement()))
        return self.epoch

    def close(self) -> None:
        self._presence.close()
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
    pids: Iterable[int],
    *,
    max_offset_s: float = MAX_OFFSET_S,
    timeout_s: float = 3600.0,
) -> tuple[float, float]:
    """Join a wall-clock mission's start: ``(epoch in this host's clock, speed)``.

    Raises:
        ClockError: this clock is too far from the coordinator's, the participants ``pids``
            joined after the mission started, or no start was announced within ``timeout_s``.
    """
    pids = sorted(pids)
    loop = asyncio.get_running_loop()
    heard: asyncio.Future = loop.create_future()

    def on_epoch(_key: str, data: bytes) -> None:
        try:
            msg = msgpack.unpackb(data)
        except Exception:
            return
        if isinstance(msg, dict) and msg.get("state") == "started" and not heard.done():
            heard.set_result(msg)

    sub = bus.subscribe_callback(keys.clock(run, "epoch"), on_epoch)
    try:
        deadline = time.monotonic() + timeout_s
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
        while not heard.done():
            for r in await bus.query(keys.clock(run, "epoch"), b"", timeout_s=2.0):
                if r.ok:
                    on_epoch("", r.payload)
            if heard.done() or time.monotonic() > deadline:
                break
            await asyncio.wait([heard], timeout=0.5)
        if not heard.done():
            raise ClockError(f"run {run}: no start announced within {timeout_s:g} s")
        msg = heard.result()
    finally:
        sub.close()
    late = [p for p in pids if p not in set(msg.get("joined", ()))]
    if late:
        who = ", ".join(keys.participant_name(p) for p in late)
        raise ClockError(
            f"run {run} started without participant(s) {who}: they joined too late (start "
            "every part before the simulator's start barrier opens)"
        )
    return float(msg["epoch"]) - offset.offset_s, float(msg.get("speed", 1.0))
