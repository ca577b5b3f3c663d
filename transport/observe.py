"""Follow a mission from outside, read-only: the observer API.

A viewer, a logger or a test opens its own bus (a client of the mission's hub, or the mission's
own bus in one process) and iterates a :class:`MissionObserver`: every counted message of the
run (``Plan`` broadcasts, ``Leg`` telemetry, the ``MissionEnd``) as a
:class:`~transport.framing.Counted`, in arrival order, each once. It never publishes, so
attaching one cannot change a mission; what it cannot decode it counts and drops.

Zenoh orders messages per key, not across keys, so the ``MissionEnd`` can arrive before the
last Plans and Legs sent ahead of it (seen in CI: a Plan sent 0.24 s of mission time before the
end came after it), and a hub restart loses what was in flight. So the end is held back until
the observer has *settled*: it asks every sender it knows (and ``senders``) for the frames it
has not seen from their replay stores (``replay/<stream>/<sender>``, the read-only queryable
the clock's refetch uses; a viewer role under access control may not query, and then it only
waits ``SETTLE_WAIT_S`` for stragglers), hands those out, and then the end.

::

    async with await Bus.open(BusConfig.client(["tcp/hub:7447"])) as bus:
        async for item in MissionObserver(bus, run_id):
            print(item.stream, item.sender, item.t_send, type(item.message).__name__)
"""

from __future__ import annotations

import asyncio
from collections import deque
from collections.abc import Iterable

from transport import keys
from transport.bus import Bus
from transport.errors import BusError, DecodeError
from transport.framing import Counted, read_counted
from transport.messages import MissionEnd
from transport.store import MAX_REPLAY_FRAMES, ask_replay

__all__ = ["SETTLE_WAIT_S", "MissionObserver"]

SETTLE_WAIT_S = 0.3
"""After the end arrives, how long the observer waits for frames still in flight (besides
asking the senders for what it has not seen)."""
SETTLE_QUERY_S = 1.0
"""Timeout of one replay query while settling."""
SETTLE_PARALLEL = 32
"""Replay queries in flight at once while settling."""


class MissionObserver:
    """An async iterator of a run's counted messages; ends after the ``MissionEnd``.

    Args:
        bus: the observer's bus (a client of the mission's hub, or the mission's own bus).
        run: the run id (printed by ``swarm run`` / ``swarm sim`` at start).
        streams: the counted streams to follow (default: all of ``keys.COUNTED_STREAMS``).
        maxlen: messages buffered while the consumer is slow; the oldest beyond it are dropped
            and counted in :attr:`dropped`.
        stop_at_end: finish iterating once the mission's end has been seen (and, before it
            is handed out, fetch what was missed: see the module docstring).
        senders: participant ids to ask for missed frames besides those heard from (the
            robots: a robot none of whose frames arrived is otherwise unknown).

    Attributes:
        malformed: samples refused by :func:`~transport.framing.read_counted`.
        dropped: samples discarded because the buffer was full.
        duplicates: frames seen before (a replayed frame that also arrived live).
        replayed: frames fetched from the senders' replay stores while settling.
        end: the ``MissionEnd``, once handed out.
    """

    def __init__(
        self,
        bus: Bus,
        run: str,
        streams: Iterable[str] = keys.COUNTED_STREAMS,
        *,
        maxlen: int = 100_000,
        stop_at_end: bool = True,
        senders: Iterable[int] = (),
    ) -> None:
        self.run = keys.validate_run_id(run)
        self.streams = tuple(streams)
        unknown = [s for s in self.streams if s not in keys.COUNTED_STREAMS]
        if unknown:
            raise ValueError(
                f"not counted streams: {unknown} (expected some of {list(keys.COUNTED_STREAMS)})"
            )
        self.malformed = 0
        self.dropped = 0
        self.duplicates = 0
        self.replayed = 0
        self.end: MissionEnd | None = None
        self._bus = bus
        self._stop_at_end = stop_at_end
        self._senders = {int(q) for q in senders}
        self._seen: dict[tuple[str, int], set[int]] = {}
        self._held_end: Counted | None = None
        self._settling: asyncio.Task | None = None
        self._items: deque[Counted] = deque()
        self._maxlen = int(maxlen)
        self._wake = asyncio.Event()
        self._closed = False
        self._subs = [
            bus.subscribe_callback(keys.stream_all(self.run, s), self._on_sample)
            for s in self.streams
        ]

    def _on_sample(self, key: str, payload: bytes) -> bool:  # on the loop
        """Take one frame heard on ``key``; True if it was new (buffered, or the held end)."""
        item = read_counted(key, payload)
        if isinstance(item, DecodeError) or item.run != self.run:
            self.malformed += 1
            return False
        seen = self._seen.setdefault((item.stream, item.sender), set())
        if item.seq in seen:
            self.duplicates += 1
            return False
        seen.add(item.seq)
        if isinstance(item.message, MissionEnd) and self._stop_at_end:
            if self._held_end is None:
                self._held_end = item
                self._settling = asyncio.ensure_future(self._settle())
            return True
        if len(self._items) >= self._maxlen:
            self._items.popleft()
            self.dropped += 1
        self._items.append(item)
        self._wake.set()
        return True

    async def _settle(self) -> None:
        """Fetch what the senders sent and this observer missed, then release the end."""
        try:
            wanted = set(self._seen) | {
                (s, q) for s in self.streams if s != keys.END_STREAM for q in self._senders
            }
            limit = asyncio.Semaphore(SETTLE_PARALLEL)
            asked = {"queries": 0, "answered": 0}

            async def one(stream: str, sender: int) -> None:
                async with limit:
                    # Nobody answered a whole wave (replay queries denied to a viewer role, or
                    # every sender gone): asking the rest would cost a timeout a wave.
                    if asked["queries"] >= SETTLE_PARALLEL and not asked["answered"]:
                        return
                    await self._fetch_missed(stream, sender, asked)

            await asyncio.gather(
                asyncio.sleep(SETTLE_WAIT_S), *(one(s, q) for s, q in sorted(wanted))
            )
        finally:
            if self._held_end is not None:
                self._items.append(self._held_end)
            self._wake.set()

    async def _fetch_missed(self, stream: str, sender: int, asked: dict[str, int]) -> None:
        seen = self._seen.get((stream, sender), set())
        top = max(seen) + 1 if seen else 0
        lo = next((q for q in range(top) if q not in seen), top)  # the first gap, else the top
        key = keys.stream(self.run, stream, sender)
        while not self._closed:
            hi = lo + MAX_REPLAY_FRAMES
            try:
                got = await ask_replay(
                    self._bus, self.run, stream, sender, lo, hi, timeout_s=SETTLE_QUERY_S
                )
            except BusError:
                return
            asked["queries"] += 1
            asked["answered"] += got.answered
            self.malformed += got.malformed
            for data in got.frames:
                self.replayed += self._on_sample(key, data)
            if len(got.frames) < MAX_REPLAY_FRAMES:
                return
            lo = hi

    def receive_nowait(self) -> Counted | None:
        """The oldest buffered message, or None."""
        if not self._items:
            return None
        item = self._items.popleft()
        if isinstance(item.message, MissionEnd):
            self.end = item.message
        return item

    async def receive(self) -> Counted:
        """Wait for the next message.

        Raises:
            StopAsyncIteration: closed, or (with ``stop_at_end``) the end was already handed out.
        """
        while True:
            if self._stop_at_end and self.end is not None and not self._items:
                raise StopAsyncIteration  # the end is handed out last, once settled
            item = self.receive_nowait()
            if item is not None:
                return item
            if self._closed:
                raise StopAsyncIteration
            self._wake.clear()
            await self._wake.wait()

    def __aiter__(self) -> MissionObserver:
        return self

    async def __anext__(self) -> Counted:
        return await self.receive()

    def close(self) -> None:
        """Stop following (undeclares the subscriptions)."""
        self._closed = True
        for sub in self._subs:
            sub.close()
        if self._settling is not None:
            self._settling.cancel()
        self._wake.set()
