"""An asyncio wrapper around one Zenoh session per process.

Every agent of a process shares one :class:`Bus`. Zenoh has no asyncio API; this module bridges
its callback threads to the event loop (see ``notes/zenoh.md``):

- subscriptions append ``(key, payload)`` to a bounded deque from Zenoh's thread and, when no
  wake-up is pending, schedule one with ``loop.call_soon_threadsafe`` (coalesced: one loop
  callback per burst, not per message). Zenoh's thread never blocks; on overflow the oldest
  item is dropped and counted;
- queries resolve an asyncio future from the reply handler's drop callback;
- queryables hand each query to the loop, reply, and finish the query in a ``finally``.

Rules the bridge relies on:

- Open at most one session per process and close it (``async with`` or ``await bus.close()``)
  before the process exits: a session left open with callback subscribers can hang the
  interpreter at exit. :func:`Bus.open` also registers a last-resort close that runs before
  Python joins its threads.
- Never ``fork`` a process that has a session open: start workers with
  ``multiprocessing.get_context("spawn")``.
- Never call :meth:`Bus.close` from a Zenoh callback (it would never return); callbacks given to
  this module run on the event loop, where closing is safe.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import threading
import weakref
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

import zenoh

from transport.bus_config import BusConfig, check_endpoint
from transport.errors import BusClosed, BusError, HubUnreachable, WouldBlock

__all__ = [
    "Bus",
    "BusClosed",
    "BusConfig",
    "LivelinessWatch",
    "Publisher",
    "Queryable",
    "Reply",
    "Subscription",
    "Token",
    "WouldBlock",
    "check_endpoint",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class Reply:
    """One reply to :meth:`Bus.query`: ``ok`` with a payload, or an error with its payload."""

    key: str
    payload: bytes
    ok: bool = True


class _Bridge:
    """Zenoh thread -> event loop hand-off with a bounded deque and coalesced wake-ups."""

    __slots__ = ("_loop", "_on_wake", "_pending", "closed", "dropped", "items", "maxlen")

    def __init__(self, loop: asyncio.AbstractEventLoop, maxlen: int | None, on_wake) -> None:
        self._loop = loop
        self.items: deque = deque(maxlen=maxlen)
        self.maxlen = maxlen
        self.dropped = 0
        self._pending = False
        self._on_wake = on_wake
        self.closed = False

    def push(self, item) -> None:  # Zenoh thread
        if self.closed:
            return
        if self.maxlen is not None and len(self.items) >= self.maxlen:
            self.dropped += 1  # deque(maxlen) evicts the oldest on append
        self.items.append(item)
        if not self._pending:
            self._pending = True
            try:
                self._loop.call_soon_threadsafe(self._wake)
            except RuntimeError:  # loop closed: nobody will read any more
                self.closed = True

    def _wake(self) -> None:  # loop thread
        # Clear the flag before consuming, so a push racing with us schedules a new wake-up.
        self._pending = False
        if not self.closed:
            self._on_wake()


class Publisher:
    """A declared publisher on one key. ``put`` may be called from the loop directly."""

    def __init__(self, bus: Bus, pub: zenoh.Publisher, key: str) -> None:
        self._bus = bus
        self._pub = pub
        self.key = key

    def put(self, payload: bytes) -> None:
        """Send ``payload``. Raises BusClosed once the bus is closed."""
        if self._pub is None:
            raise BusClosed(f"publisher on {self.key!r} is closed")
        self._pub.put(payload)

    def matching(self) -> bool:
        """Whether some subscriber currently matches this publisher."""
        return self._pub is not None and self._pub.matching_status.matching

    def close(self) -> None:
        pub, self._pub = self._pub, None
        if pub is not None:
            with contextlib.suppress(Exception):
                pub.undeclare()


class Subscription:
    """An async iterator of ``(key, payload)`` with a bounded buffer.

    Attributes:
        dropped: how many items were discarded (oldest first) because the buffer was full.
    """

    def __init__(self, bus: Bus, key_expr: str, maxlen: int | None) -> None:
        self._bus = bus
        self.key_expr = key_expr
        self._waiter: asyncio.Future | None = None
        self._bridge = _Bridge(bus._loop, maxlen, self._wake)
        self._sub = None

    @property
    def dropped(self) -> int:
        return self._bridge.dropped

    def _wake(self) -> None:
        w, self._waiter = self._waiter, None
        if w is not None and not w.done():
            w.set_result(None)

    def receive_nowait(self) -> tuple[str, bytes]:
        """The oldest buffered item. Raises WouldBlock if none, BusClosed if closed and empty."""
        try:
            return self._bridge.items.popleft()
        except IndexError:
            if self._bridge.closed:
                raise BusClosed(f"subscription {self.key_expr!r} is closed") from None
            raise WouldBlock(self.key_expr) from None

    async def receive(self) -> tuple[str, bytes]:
        """Wait for the next item. Raises BusClosed once closed and drained."""
        while True:
            try:
                return self.receive_nowait()
            except WouldBlock:
                pass
            self._waiter = self._bus._loop.create_future()
            try:
                await self._waiter
            finally:
                self._waiter = None

    def __aiter__(self):
        return self

    async def __anext__(self) -> tuple[str, bytes]:
        try:
            return await self.receive()
        except BusClosed:
            raise StopAsyncIteration from None

    def close(self) -> None:
        self._bridge.closed = True
        self._wake()
        sub, self._sub = self._sub, None
        if sub is not None:
            with contextlib.suppress(Exception):
                sub.undeclare()


class _CallbackSubscription:
    """Runs ``fn(key, payload)`` on the loop for each item, in batches."""

    def __init__(self, bus: Bus, key_expr: str, fn, maxlen: int | None) -> None:
        self.key_expr = key_expr
        self._fn = fn
        self._bridge = _Bridge(bus._loop, maxlen, self._drain)
        self._sub = None

    @property
    def dropped(self) -> int:
        return self._bridge.dropped

    def _drain(self) -> None:
        items = self._bridge.items
        while items and not self._bridge.closed:
            key, payload = items.popleft()
            try:
                self._fn(key, payload)
            except Exception:
                log.exception("subscriber callback for %r failed on %r", self.key_expr, key)

    def close(self) -> None:
        self._bridge.closed = True
        sub, self._sub = self._sub, None
        if sub is not None:
            with contextlib.suppress(Exception):
                sub.undeclare()


class Token:
    """A liveliness token; alive until ``close()`` or the bus closes (the bus holds it)."""

    def __init__(self, tok, key: str) -> None:
        self._tok = tok
        self.key = key

    def close(self) -> None:
        tok, self._tok = self._tok, None
        if tok is not None:
            with contextlib.suppress(Exception):
                tok.undeclare()


class LivelinessWatch(_CallbackSubscription):
    """Calls ``fn(key, alive)`` on the loop when tokens matching a key expression come and go."""


class Queryable:
    def __init__(self, key_expr: str) -> None:
        self.key_expr = key_expr
        self._q = None

    def close(self) -> None:
        q, self._q = self._q, None
        if q is not None:
            with contextlib.suppress(Exception):
                q.undeclare()


_OPEN_BUSES: weakref.WeakSet[Bus] = weakref.WeakSet()
_EXIT_HOOK = False


def _close_all_at_exit() -> None:
    # threading._register_atexit hooks run before the interpreter joins non-daemon threads,
    # which is where an open session with callback subscribers would hang.
    for bus in list(_OPEN_BUSES):
        bus._close_sync()


class Bus:
    """One Zenoh session, shared by every agent of this process.

    Create with ``await Bus.open(config)`` (or ``async with await Bus.open(...) as bus``) from
    inside a running event loop; all callbacks this class accepts run on that loop.
    """

    def __init__(self, session: zenoh.Session, config: BusConfig, loop) -> None:
        self._session = session
        self.config = config
        self._loop = loop
        self._closed = False
        self._owned: list = []  # everything declared, undeclared at close
        # Process-local registry: protocols built on the bus (the virtual clock) find their
        # peers of the same process here and hand them messages directly instead of via Zenoh.
        self.local: dict = {}
        self.locators: list[str] = self._read_locators()

    # -- life cycle -------------------------------------------------------------------------

    @classmethod
    async def open(cls, config: BusConfig | None = None) -> Bus:
        """Open the session for ``config`` (default: embedded) on the running loop.

        Raises:
            HubUnreachable: a client found nothing to connect to at its endpoints.
            BusError: Zenoh refused to open for another reason (e.g. a port already taken).
        """
        global _EXIT_HOOK
        config = config or BusConfig()
        loop = asyncio.get_running_loop()
        try:
            session = zenoh.open(config.to_zenoh())
        except Exception as exc:  # zenoh.ZError
            reason = " ".join(str(exc).split())
            if config.mode == "client" and "connect" in reason.lower():
                raise HubUnreachable(
                    f"no hub answers at {', '.join(config.connect)} (is 'swarm hub' running "
                    f"there, and reachable from here?)"
                ) from exc
            raise BusError(
                f"cannot open a Zenoh session in mode {config.mode!r} "
                f"(listen={list(config.listen)}, connect={list(config.connect)}): {reason}"
            ) from exc
        bus = cls(session, config, loop)
        _OPEN_BUSES.add(bus)
        if not _EXIT_HOOK:
            _EXIT_HOOK = True
            register = getattr(threading, "_register_atexit", None)
            if register is not None:
                with contextlib.suppress(RuntimeError):
                    register(_close_all_at_exit)
        return bus

    def _read_locators(self) -> list[str]:
        if not self.config.listen:
            return []
        zid = str(self._session.info.zid())
        try:
            for reply in self._session.get(f"@/{zid}/*", timeout=2.0):
                if reply.ok is None:
                    continue
                with contextlib.suppress(ValueError, TypeError):
                    info = json.loads(reply.ok.payload.to_bytes())
                    if isinstance(info, dict) and info.get("locators"):
                        return [str(x) for x in info["locators"]]
        except Exception:  # admin space unavailable: fall back to the configured endpoints
            log.debug("could not read locators from the admin space", exc_info=True)
        return list(self.config.listen)

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def zid(self) -> str:
        return str(self._session.info.zid())

    def connected(self) -> bool:
        """Whether this session reaches the network it was configured for: a client is
        connected to a hub; an embedded, hub or peer session always counts as connected."""
        if self._closed:
            return False
        if self.config.mode != "client":
            return True
        try:
            return bool(self._session.info.routers_zid())
        except Exception:  # a session in the middle of closing
            return False

    def _check(self) -> None:
        if self._closed:
            raise BusClosed("the bus is closed")

    def _close_sync(self) -> None:
        if self._closed:
            return
        self._closed = True
        for obj in reversed(self._owned):
            with contextlib.suppress(Exception):
                obj.close()
        self._owned.clear()
        with contextlib.suppress(Exception):
            self._session.close()
        _OPEN_BUSES.discard(self)

    async def close(self) -> None:
        """Undeclare everything and close the session. Idempotent; never call from Zenoh."""
        self._close_sync()

    async def __aenter__(self) -> Bus:
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()

    # -- pub/sub ----------------------------------------------------------------------------

    def publisher(
        self, key: str, *, reliable: bool = True, block: bool = False, express: bool = False
    ) -> Publisher:
        """Declare a publisher on ``key``.

        Args:
            reliable: reliable transport (otherwise best effort).
            block: ``CongestionControl.BLOCK`` (a ``put`` may wait for a slow subscriber)
                instead of ``DROP`` (never blocks; may drop under congestion).
            express: send at once instead of batching (lower latency, lower throughput).
        """
        self._check()
        pub = self._session.declare_publisher(
            key,
            reliability=zenoh.Reliability.RELIABLE if reliable else zenoh.Reliability.BEST_EFFORT,
            congestion_control=(
                zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
            ),
            express=express,
        )
        p = Publisher(self, pub, key)
        self._owned.append(p)
        return p

    def put(self, key: str, payload: bytes) -> None:
        """One-off put without a declared publisher."""
        self._check()
        self._session.put(key, payload)

    def subscribe(
        self, key_expr: str, maxlen: int | None = 10_000, *, remote_only: bool = False
    ) -> Subscription:
        """Subscribe to ``key_expr``; iterate the result for ``(key, payload)`` items.

        Args:
            maxlen: buffer bound; on overflow the oldest item is dropped and counted in
                ``Subscription.dropped`` (Zenoh's thread is never blocked). None: unbounded.
            remote_only: ignore puts made by this same session.
        """
        self._check()
        sub = Subscription(self, key_expr, maxlen)
        sub._sub = self._declare_sub(key_expr, sub._bridge, remote_only)
        self._owned.append(sub)
        return sub

    def subscribe_callback(
        self,
        key_expr: str,
        fn: Callable[[str, bytes], None],
        *,
        maxlen: int | None = None,
        remote_only: bool = False,
    ) -> _CallbackSubscription:
        """Call ``fn(key, payload)`` on the event loop thread for every sample.

        Samples arriving together are handled in one loop callback, in arrival order.
        Exceptions raised by ``fn`` are logged and do not stop the subscription.
        """
        self._check()
        sub = _CallbackSubscription(self, key_expr, fn, maxlen)
        sub._sub = self._declare_sub(key_expr, sub._bridge, remote_only)
        self._owned.append(sub)
        return sub

    def _declare_sub(self, key_expr: str, bridge: _Bridge, remote_only: bool):
        push = bridge.push

        def on_sample(sample: zenoh.Sample) -> None:
            push((str(sample.key_expr), sample.payload.to_bytes()))

        kw = {"allowed_origin": zenoh.Locality.REMOTE} if remote_only else {}
        return self._session.declare_subscriber(key_expr, on_sample, **kw)

    # -- query / reply ----------------------------------------------------------------------

    async def query(
        self,
        selector: str,
        payload: bytes | None = None,
        timeout_s: float = 5.0,
        *,
        attempts: int = 1,
        retry_s: float = 0.5,
        within_s: float | None = None,
    ) -> list[Reply]:
        """Send a query and gather every reply until all repliers finish or ``timeout_s``.

        Args:
            attempts: ask again, ``retry_s`` apart, while no reply is ``ok`` (nobody answered,
                e.g. during a hub outage), at most this many times in all.
            within_s: give up once this long has passed since the first try (each try's
                timeout is cut to what is left); None: no limit but ``attempts``.
        """
        loop = asyncio.get_running_loop()
        end = None if within_s is None else loop.time() + float(within_s)
        for attempt in range(max(1, attempts)):
            wait = timeout_s if end is None else max(0.0, min(timeout_s, end - loop.time()))
            replies = await self._query_once(selector, payload, wait)
            last = attempt + 1 >= attempts or (end is not None and loop.time() + retry_s >= end)
            if any(r.ok for r in replies) or last:
                return replies
            await asyncio.sleep(retry_s)
        return replies

    async def _query_once(
        self, selector: str, payload: bytes | None, timeout_s: float
    ) -> list[Reply]:
        self._check()
        loop = self._loop
        done = loop.create_future()
        replies: list[Reply] = []

        def on_reply(reply: zenoh.Reply) -> None:  # Zenoh thread; list.append is atomic
            if reply.ok is not None:
                s = reply.ok
                replies.append(Reply(str(s.key_expr), s.payload.to_bytes(), True))
            else:
                replies.append(Reply(selector, reply.err.payload.to_bytes(), False))

        def on_done() -> None:
            def resolve() -> None:
                if not done.done():
                    done.set_result(None)

            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(resolve)

        kw = {"timeout": float(timeout_s)}
        if payload is not None:
            kw["payload"] = payload
        # indirect=False: the callbacks only append and hand over to the loop, so they run on
        # Zenoh's own thread; the default (indirect) starts a Python thread per query, which
        # cost ~0.2 ms of a ~0.3 ms local round trip (measured, 2,000 gets).
        handler = zenoh.handlers.Callback(on_reply, on_done, indirect=False)
        self._session.get(selector, handler, **kw)
        try:
            await asyncio.wait_for(done, timeout_s + 1.0)
        except TimeoutError:
            log.warning("query %r: no completion from Zenoh after %.1f s", selector, timeout_s)
        return list(replies)

    def serve(
        self,
        key_expr: str,
        handler: Callable[[str, bytes], Awaitable[bytes]],
    ) -> Queryable:
        """Answer queries on ``key_expr`` with ``await handler(key, payload) -> bytes``.

        The handler runs on the event loop. If it raises, the querier gets an error reply
        with the exception's text.
        """
        self._check()
        loop = self._loop
        qa = Queryable(key_expr)

        async def answer(query: zenoh.Query) -> None:
            try:
                key = str(query.key_expr)
                payload = query.payload.to_bytes() if query.payload is not None else b""
                try:
                    out = await handler(key, payload)
                except Exception as exc:
                    log.exception("queryable %r failed", key_expr)
                    query.reply_err(f"{type(exc).__name__}: {exc}".encode())
                else:
                    query.reply(query.key_expr, out)
            finally:
                query.drop()

        def on_query(query: zenoh.Query) -> None:  # Zenoh thread
            try:
                asyncio.run_coroutine_threadsafe(answer(query), loop)
            except RuntimeError:  # loop gone
                query.drop()

        qa._q = self._session.declare_queryable(key_expr, on_query)
        self._owned.append(qa)
        return qa

    # -- liveliness -------------------------------------------------------------------------

    def declare_token(self, key: str) -> Token:
        """Declare a liveliness token on ``key`` (the bus keeps it until you close it)."""
        self._check()
        tok = Token(self._session.liveliness().declare_token(key), key)
        self._owned.append(tok)
        return tok

    def watch_liveliness(
        self, key_expr: str, fn: Callable[[str, bool], None], *, history: bool = True
    ) -> LivelinessWatch:
        """Call ``fn(key, alive)`` on the loop when a token appears (True) or goes (False).

        With ``history`` the tokens already alive are reported first.
        """
        self._check()
        watch = LivelinessWatch(self, key_expr, lambda k, alive: fn(k, alive), None)
        push = watch._bridge.push

        def on_sample(sample: zenoh.Sample) -> None:
            push((str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

        watch._sub = self._session.liveliness().declare_subscriber(
            key_expr, on_sample, history=history
        )
        self._owned.append(watch)
        return watch

    async def alive_tokens(self, key_expr: str, timeout_s: float = 2.0) -> list[str]:
        """Keys of the liveliness tokens currently alive under ``key_expr``."""
        self._check()
        loop = self._loop
        done = loop.create_future()
        keys: list[str] = []

        def on_reply(reply) -> None:
            if reply.ok is not None:
                keys.append(str(reply.ok.key_expr))

        def on_done() -> None:
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(lambda: done.done() or done.set_result(None))

        self._session.liveliness().get(
            key_expr, zenoh.handlers.Callback(on_reply, on_done), timeout=timeout_s
        )
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(done, timeout_s + 1.0)
        return sorted(keys)
