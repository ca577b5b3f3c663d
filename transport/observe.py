"""Follow a mission from outside, read-only: the observer API.

A viewer, a logger or a test opens its own bus (a client of the mission's hub, or the mission's
own bus in one process) and iterates a :class:`MissionObserver`: every counted message of the
run (``Plan`` broadcasts, ``Leg`` telemetry, the ``MissionEnd``) as a
:class:`~transport.framing.Counted`, in arrival order. It never publishes, so attaching one
cannot change a mission; what it cannot decode it counts and drops.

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
from transport.errors import DecodeError
from transport.framing import Counted, read_counted
from transport.messages import MissionEnd

__all__ = ["MissionObserver"]


class MissionObserver:
    """An async iterator of a run's counted messages; ends after the ``MissionEnd``.

    Args:
        bus: the observer's bus (a client of the mission's hub, or the mission's own bus).
        run: the run id (printed by ``swarm run`` / ``swarm sim`` at start).
        streams: the counted streams to follow (default: all of ``keys.COUNTED_STREAMS``).
        maxlen: messages buffered while the consumer is slow; the oldest beyond it are dropped
            and counted in :attr:`dropped`.
        stop_at_end: finish iterating once the mission's end has been seen.

    Attributes:
        malformed: samples refused by :func:`~transport.framing.read_counted`.
        dropped: samples discarded because the buffer was full.
        end: the ``MissionEnd``, once seen.
    """

    def __init__(
        self,
        bus: Bus,
        run: str,
        streams: Iterable[str] = keys.COUNTED_STREAMS,
        *,
        maxlen: int = 100_000,
        stop_at_end: bool = True,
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
        self.end: MissionEnd | None = None
        self._stop_at_end = stop_at_end
        self._items: deque[Counted] = deque()
        self._maxlen = int(maxlen)
        self._wake = asyncio.Event()
        self._closed = False
        self._subs = [
            bus.subscribe_callback(keys.stream_all(self.run, s), self._on_sample)
            for s in self.streams
        ]

    def _on_sample(self, key: str, payload: bytes) -> None:  # on the loop
        item = read_counted(key, payload)
        if isinstance(item, DecodeError) or item.run != self.run:
            self.malformed += 1
            return
        if len(self._items) >= self._maxlen:
            self._items.popleft()
            self.dropped += 1
        self._items.append(item)
        self._wake.set()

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
                raise StopAsyncIteration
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
        self._wake.set()
