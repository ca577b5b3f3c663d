"""Who is there: liveliness tokens with a grace period, so that an outage is not a death.

A liveliness token disappears when its session dies (a crash, a SIGKILL) but also when the link
to the hub drops: a hub restart makes every remote token vanish and, about a second later, come
back (Zenoh's sessions reconnect and declare their tokens again). :class:`Presence` tells the
two apart by waiting: a token gone for longer than ``grace_s`` is a death (``on_gone``); one that
comes back in time was an outage (``on_outage`` when it goes, nothing when it returns).

Everything that decides a death from liveliness goes through it: the clock coordinator, clock
hosts (the coordinator's own token), the mission runner and robot hosts (the runner's).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable

from transport import keys
from transport.bus import Bus

__all__ = ["DEFAULT_GRACE_S", "Presence", "participant_of"]

log = logging.getLogger(__name__)

DEFAULT_GRACE_S = 10.0
"""How long a token may be gone before its owner counts as dead: above a hub restart (~1-2 s
for sessions to reconnect) with margin, and the bound within which a real death is noticed."""


class Presence:
    """Tracks the liveliness tokens under ``key_expr``, with a grace period for deaths.

    Callbacks run on the event loop. ``on_gone(key)`` fires once per death: the token has been
    gone ``grace_s`` (or :meth:`declare_gone` was called, e.g. for a participant that announced
    its own exit). A token that comes back after that is a new arrival (``on_back``).

    Args:
        bus: the bus to watch on.
        key_expr: the tokens to follow, e.g. ``keys.alive_all(run)``.
        grace_s: how long a token may be gone before it is a death (0: at once).
        on_gone: called with the token's key when its owner is dead.
        on_back: called with the key when a token appears (first time, or again).
        on_outage: called with the key when a token goes (before the grace decides).
    """

    def __init__(
        self,
        bus: Bus,
        key_expr: str,
        *,
        grace_s: float = DEFAULT_GRACE_S,
        on_gone: Callable[[str], None] | None = None,
        on_back: Callable[[str], None] | None = None,
        on_outage: Callable[[str], None] | None = None,
    ) -> None:
        if not grace_s >= 0:
            raise ValueError(f"'grace_s' must be >= 0 (got {grace_s!r})")
        self.grace_s = float(grace_s)
        self._on_gone = on_gone
        self._on_back = on_back
        self._on_outage = on_outage
        self.alive: set[str] = set()
        self.gone: set[str] = set()
        self._timers: dict[str, asyncio.TimerHandle] = {}
        self._watch = bus.watch_liveliness(key_expr, self._event)

    def _event(self, key: str, alive: bool) -> None:
        if alive:
            timer = self._timers.pop(key, None)
            if timer is not None:
                timer.cancel()
            self.gone.discard(key)
            self.alive.add(key)
            if self._on_back is not None:
                self._on_back(key)
            return
        if key not in self.alive or key in self._timers:
            return
        if self._on_outage is not None:
            self._on_outage(key)
        if self.grace_s == 0:
            self.declare_gone(key)
            return
        loop = asyncio.get_running_loop()
        self._timers[key] = loop.call_later(self.grace_s, self.declare_gone, key)

    def declare_gone(self, key: str) -> None:
        """Count ``key``'s owner as dead now (idempotent)."""
        timer = self._timers.pop(key, None)
        if timer is not None:
            timer.cancel()
        if key in self.gone:
            return
        self.alive.discard(key)
        self.gone.add(key)
        if self._on_gone is not None:
            self._on_gone(key)

    @property
    def waiting(self) -> set[str]:
        """Tokens gone but still within their grace period."""
        return set(self._timers)

    def close(self) -> None:
        for timer in self._timers.values():
            timer.cancel()
        self._timers.clear()
        with contextlib.suppress(Exception):
            self._watch.close()


def participant_of(key: str) -> int | None:
    """The participant id of an ``alive/<pid>`` token key, or None."""
    try:
        return keys.parse_participant(key.rsplit("/", 1)[-1])
    except ValueError:
        return None
