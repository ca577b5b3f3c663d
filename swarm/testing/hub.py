"""A Zenoh hub inside the test process: a router session on a thread of its own, with its own
event loop, so it serves sync and async tests alike and outlives any one test's loop.

Multicast scouting is off (``BusConfig``'s default), so concurrent test runs on one machine
never discover each other.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections.abc import Sequence
from typing import Any

__all__ = ["InProcessHub", "open_hub"]

START_TIMEOUT_S = 30.0


class InProcessHub:
    """A router listening on loopback (port 0 by default: the OS picks a free port, read back).

    Use as a context manager, or :meth:`start` / :meth:`close`.

    Args:
        listen: the endpoints to listen on.

    Raises:
        ConfigError: a malformed or non-loopback endpoint (see ``BusConfig``).
    """

    def __init__(self, listen: Sequence[str] = ("tcp/127.0.0.1:0",)) -> None:
        from transport.bus_config import BusConfig

        self._config = BusConfig.hub(list(listen))
        self.endpoints: list[str] = []
        self._ready = threading.Event()
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._error: BaseException | None = None

    @property
    def endpoint(self) -> str:
        """The first endpoint it listens on, e.g. ``tcp/127.0.0.1:40123``."""
        if not self.endpoints:
            raise RuntimeError("the hub is not running")
        return self.endpoints[0]

    def start(self, timeout_s: float = START_TIMEOUT_S) -> InProcessHub:
        """Open the router and wait until it listens.

        Raises:
            BusError: Zenoh could not open it (e.g. the port is taken).
            TimeoutError: it did not open within ``timeout_s``.
        """
        self._thread = threading.Thread(target=self._serve, name="swarm-test-hub", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise TimeoutError(f"the test hub did not open within {timeout_s:g} s")
        if self._error is not None:
            raise self._error
        return self

    def _serve(self) -> None:
        from transport.bus import Bus

        async def main() -> None:
            try:
                async with await Bus.open(self._config) as bus:
                    self.endpoints = list(bus.locators)
                    self._loop = asyncio.get_running_loop()
                    self._stop = asyncio.Event()
                    self._ready.set()
                    await self._stop.wait()
            except BaseException as exc:
                self._error = exc
                self._ready.set()

        asyncio.run(main())

    def close(self) -> None:
        """Close the router (its clients lose their hub). Idempotent."""
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):  # the loop has just finished
                loop.call_soon_threadsafe(stop.set)
        if self._thread is not None:
            self._thread.join(START_TIMEOUT_S)
            self._thread = None
        self.endpoints = []

    def __enter__(self) -> InProcessHub:
        return self.start() if self._thread is None else self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def open_hub(listen: Sequence[str] = ("tcp/127.0.0.1:0",)) -> InProcessHub:
    """Start an :class:`InProcessHub` and return it (close it, or use it in a ``with``)."""
    return InProcessHub(listen).start()
