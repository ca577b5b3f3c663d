"""Clocks: every wait of an agent or of the simulator goes through one.

``Clock`` is the small interface (``now()``, ``await sleep_until(t)``). Two implementations:

- :class:`WallClock`: real time, optionally scaled, counted from a mission epoch (so its values
  never look like ``time.time()`` and cannot be mixed with raw wall time by accident).
- the virtual clock: :class:`~transport.clock_host.ClockHost` (one per process) hands out
  :class:`Participant`
  objects that are clocks too; a :class:`~transport.vclock.VirtualCoordinator` advances time.
  In wall mode the same host and participants run on a :class:`WallClock` without coordinator.

Participants exchange *counted streams*: every message of ``publish(stream, payload)`` is framed
with ``(sender, seq, t_send)`` so the virtual clock can promise that a participant released at
time t has received exactly the messages sent before its release (see ``docs/transport.md``).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from typing import TYPE_CHECKING, Literal, Protocol, runtime_checkable

from transport import keys
from transport.errors import ClockError, MissionOver
from transport.framing import Envelope, frame, unframe

if TYPE_CHECKING:
    from transport.clock_host import ClockHost

__all__ = [
    "Clock",
    "Envelope",
    "MissionOver",
    "Participant",
    "WallClock",
    "frame",
    "unframe",
]

log = logging.getLogger(__name__)


@runtime_checkable
class Clock(Protocol):
    def now(self) -> float:
        """Current mission time in seconds."""
        ...

    async def sleep_until(self, t: float) -> None:
        """Wait until mission time ``t``. Raises ClockError if ``t < now()``."""
        ...


def _check_forward(t: float, now: float) -> float:
    t = float(t)
    if math.isnan(t):
        raise ClockError(f"sleep_until needs a time, got {t!r}")
    if t < now:
        raise ClockError(f"time can't go backwards (sleep_until({t!r}) at now={now!r})")
    return t


class WallClock:
    """Real time scaled by ``speed``, counted from ``epoch``.

    Args:
        speed: mission seconds per wall second (> 0).
        epoch: a ``time.time()`` value at which mission time is 0 (share it between processes
            of one mission); default: now.
    """

    def __init__(self, speed: float = 1.0, epoch: float | None = None) -> None:
        if not (isinstance(speed, int | float) and math.isfinite(speed) and speed > 0):
            raise ValueError(f"'speed' must be a finite number > 0 (got {speed!r})")
        self.speed = float(speed)
        # Monotonic inside the process; the epoch makes processes agree.
        offset = time.time() - time.monotonic()
        self._base = (epoch if epoch is not None else time.time()) - offset

    def now(self) -> float:
        return (time.monotonic() - self._base) * self.speed

    async def sleep_until(self, t: float) -> None:
        t = _check_forward(t, self.now())
        while (left := t - self.now()) > 0:
            await asyncio.sleep(left / self.speed)


# -- participants ---------------------------------------------------------------------------


class Participant:
    """One robot's (or the simulator's) view of the clock; create with ``host.participant``.

    Also a :class:`Clock`. Use as ``async with host.participant(...) as p:`` so that it is
    started, and finished even when the body raises (a participant that neither sleeps nor
    finishes would hold the virtual clock forever).
    """

    def __init__(
        self,
        host: ClockHost,
        pid: int,
        priority: int,
        streams: tuple[str, ...],
        publishes: tuple[str, ...] | None = None,
    ):
        self.host = host
        self.pid = pid
        self.priority = priority
        self.streams = streams
        # What it may send on (None: anything): with lookahead, the coordinator runs at once
        # participants that cannot send each other anything in time.
        self.publishes = publishes
        # It promises to send nothing before this mission time (None: its wake time). The
        # referee reports the earliest time the mission could end.
        self.horizon: float | None = None
        self._now = 0.0
        self.state: Literal["new", "started", "running", "blocked", "done"] = "new"
        self.step = 0  # releases consumed
        self.wake = 0.0
        self.wake_on: tuple[str, ...] = ()
        self.sent: dict[str, int] = {}
        self.delivered: dict[tuple[str, int], int] = {}
        self.inbox: dict[str, list[Envelope]] = {s: [] for s in streams}
        self._resume: asyncio.Future | None = None
        # Participants known dead: in virtual mode as of this participant's latest release (the
        # coordinator's view, deterministic); in wall mode from liveliness as it arrives.
        self.lost: frozenset[int] = frozenset()
        self._pubs: dict = {}
        self._token = None
        # wall mode: arrivals per stream, and the counts at the last wake
        self._arrived = asyncio.Event()
        self._arrivals: dict[str, int] = dict.fromkeys(streams, 0)
        self._seen: dict[str, int] = dict.fromkeys(streams, 0)

    def now(self) -> float:
        if self.host.mode == "wall":
            wall = self.host.wall
            return wall.now() if wall is not None else 0.0  # before the start barrier: time 0
        return self._now

    async def start(self) -> None:
        """Declare this participant's liveliness token. Call once, before ``sleep_until``."""
        if self.state != "new":
            raise ClockError(f"participant {self.pid} already started")
        self._token = self.host.bus.declare_token(keys.alive(self.host.run, self.pid))
        self.state = "started"

    async def sleep_until(self, t: float, wake_on: tuple[str, ...] | list[str] = ()) -> None:
        """Block until time ``t``, or until new messages arrive on a ``wake_on`` stream.

        In virtual mode, returns when the coordinator releases this participant: then ``now()``
        is the release time (``< t`` if woken by a message) and ``take`` holds every message
        sent before the release. Check ``now() >= t`` to tell why it woke.

        In wall mode a time already past returns at once (real time moves while the caller
        computes); virtual time never moves on its own, so there a past time is a bug.

        Raises:
            ClockError: ``t < now()`` in virtual mode ("time can't go backwards"), or not
                started / finished.
            MissionOver: the mission ended.
            GateTimeout: announced messages did not arrive (a transport bug; loud).
        """
        now = self.now()
        if self.host.mode == "wall" and isinstance(t, int | float) and t < now:
            t = now
        t = _check_forward(t, now)
        if self.host.ended.done():
            raise MissionOver(f"the mission is over ({self.host.end_reason})")
        if self.state in ("new", "done"):
            what = "not started" if self.state == "new" else "finished"
            raise ClockError(f"participant {self.pid} is {what}; it cannot sleep")
        wake_on = tuple(wake_on)
        for s in wake_on:
            if s not in self.streams:
                raise ClockError(
                    f"wake_on stream {s!r} is not subscribed by participant {self.pid} "
                    f"(streams={list(self.streams)})"
                )
        if self.host.mode == "wall":
            if self.host.wall is None:
                await self.host.join_start()
            await self._wall_sleep(t, wake_on)
            return
        self.wake, self.wake_on = t, wake_on
        self.state = "blocked"
        self._resume = asyncio.get_running_loop().create_future()
        self.host._report(self)
        try:
            await self._resume
        finally:
            self._resume = None
        self.state = "running"

    async def _wall_sleep(self, t: float, wake_on: tuple[str, ...]) -> None:
        clock = self.host.wall
        self.state = "blocked"
        try:
            while True:
                if self.host.ended.done():
                    raise MissionOver(f"the mission is over ({self.host.end_reason})")
                if any(self._arrivals[s] > self._seen[s] for s in wake_on):
                    break
                left = t - clock.now()
                if left <= 0:
                    break
                self._arrived.clear()
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._arrived.wait(), left / clock.speed)
        finally:
            self.state = "running"
        self._seen.update(self._arrivals)

    def publish(self, stream: str, payload: bytes) -> int:
        """Send ``payload`` on the counted stream ``stream``; returns its sequence number.

        Allowed while running (between a release and the next sleep), or after ``start`` before
        the first sleep. Local participants receive it through the host directly.
        """
        if self.state in ("new", "blocked", "done") and not self.host.ended.done():
            raise ClockError(
                f"participant {self.pid} cannot publish while {self.state} "
                "(publish between start/wake-up and the next sleep_until)"
            )
        pub = self._pubs.get(stream)
        if pub is None:
            pub = self.host.bus.publisher(
                keys.stream(self.host.run, stream, self.pid), reliable=True, block=True
            )
            self._pubs[stream] = pub
        seq = self.sent.get(stream, 0)
        self.sent[stream] = seq + 1
        t_send = self.now()
        pub.put(frame(self.pid, seq, t_send, payload))
        env = Envelope(self.pid, seq, t_send, bytes(payload))
        self.host.store.sent(stream, env)  # kept for replay, should the put be lost
        # Every host of this run on this bus (their subscribers ignore this session's puts).
        for host in list(self.host.bus.local.get(("vclock-hosts", self.host.run), {}).values()):
            host._ingest(stream, env)
        return seq

    def take(self, stream: str) -> list[Envelope]:
        """Messages received on ``stream`` since the last take (own messages excluded).

        Virtual mode: in release order, then by (sender, seq) within a release.
        Wall mode: in arrival order.
        """
        box = self.inbox.get(stream)
        if box is None:
            raise ClockError(
                f"participant {self.pid} does not subscribe to {stream!r} "
                f"(streams={list(self.streams)})"
            )
        self.inbox[stream] = []
        return box

    async def finish(self) -> None:
        """No more wake-ups for this participant. Keeps its token until the host closes."""
        if self.state in ("done", "new"):
            self.state = "done"
            return
        self.state = "done"
        if self.host.mode == "virtual":
            self.host._report(self)

    async def leave(self) -> None:
        """Vanish as a crashed robot would: a last report flagged ``gone``, then the token goes.

        The coordinator treats it as a death (its sent counts stay frozen at its last report),
        as it would the liveliness DELETE of a killed process. The ``gone`` report is there so
        that the coordinator need not wait out the grace period a vanished token gets (an
        outage is not a death): the crash is noticed at once, while the crashing participant
        is the one released, and deterministically.
        """
        if self.host.mode == "virtual" and self.state != "done":
            self.host._publish_report([self], gone=True)
            # A coordinator in this process takes the report on the loop's next turn; let it
            # run before the token goes. Without a grace period (one process) the token's
            # DELETE is a death at once, dated by when it is noticed: handled first (another
            # participant's DELETE drained in the same batch of Zenoh callbacks), it gave the
            # death a time that varied between runs of one mission.
            await asyncio.sleep(0)
        self.state = "done"
        for pub in self._pubs.values():
            pub.close()
        self._pubs.clear()
        if self._token is not None:
            self._token.close()
            self._token = None

    async def __aenter__(self) -> Participant:
        await self.start()
        return self

    async def __aexit__(self, exc_type, exc, tb) -> bool:
        await self.finish()
        return exc_type is not None and issubclass(exc_type, MissionOver)
