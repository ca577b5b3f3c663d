"""Exceptions of the transport package.

Every error the transport raises (or, for decoding, returns) is a :class:`TransportError`::

    TransportError
     ├── DecodeError        a payload could not be turned into a message (returned, not raised)
     ├── ConfigError        a fault specification (--fault flag or [faults] table) is invalid
     ├── BusError           a Zenoh session could not be opened or was used after closing
     │    ├── BusClosed     a closed bus, subscription or publisher was used
     │    └── HubUnreachable  nothing answers at the endpoints a client was told to connect to
     ├── WouldBlock         ``receive_nowait`` found nothing waiting (flow control, not a fault)
     └── ClockError         the clock was used against its invariants
          ├── GateTimeout   a clock gate waited too long for radio messages it was promised
          └── MissionOver   ``sleep_until`` after the mission ended (a normal way out)

``ConfigError`` is also a ``ValueError`` and ``ClockError`` a ``RuntimeError``, so code that catches
the builtin categories keeps working. ``GateTimeout`` is also a ``TimeoutError``.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable
from typing import Any

from pydantic_core import PydanticCustomError

__all__ = [
    "BusClosed",
    "BusError",
    "ClockError",
    "ConfigError",
    "DecodeError",
    "DecodeErrorKind",
    "GateTimeout",
    "HubUnreachable",
    "MissionOver",
    "TransportError",
    "WouldBlock",
    "field_error",
]


class TransportError(Exception):
    """Base class of every error of the transport package.

    Catch this at the top of a runner to report any transport failure in one place.
    """


class BusError(TransportError):
    """A Zenoh session could not be opened, or was used after it was closed.

    Raised by :meth:`transport.bus.Bus.open` with the mode and endpoints in the message, e.g.
    when an endpoint is malformed or a listener's port is taken.
    """


class BusClosed(BusError):
    """A closed bus (or a closed subscription or publisher) was used."""


class HubUnreachable(BusError):
    """A client session found nothing to connect to at its endpoints (no hub listening there,
    or one that refused it). The message names the endpoints."""


class WouldBlock(TransportError):
    """Raised by :meth:`transport.bus.Subscription.receive_nowait` when nothing is waiting."""


class DecodeErrorKind(enum.StrEnum):
    """Why a payload was refused by :func:`transport.codec.decode`."""

    OVERSIZE = "oversize"
    """The payload is longer than the limit of its message type (checked before parsing)."""
    HEADER = "header"
    """The payload is too short, has an unknown format version or an unknown type tag."""
    MSGPACK = "msgpack"
    """The body is not valid msgpack, is truncated, has trailing bytes or breaks a size limit."""
    SCHEMA = "schema"
    """The body parsed but does not satisfy the message schema (wrong type, bound, shape...)."""
    TYPE = "type"
    """The input is not bytes, or it is a valid message of another type than the one asked for."""


class DecodeError(TransportError):
    """A payload could not be decoded.

    :func:`transport.codec.decode` *returns* an instance instead of raising it, so that a bad
    radio message is counted and dropped without unwinding the agent that received it. Raise it
    yourself only where an exception is what you want.

    Attributes:
        kind: the category (:class:`DecodeErrorKind`), for counters.
        reason: a human-readable explanation naming the field when there is one.
    """

    def __init__(self, kind: DecodeErrorKind | str, reason: str) -> None:
        self.kind = DecodeErrorKind(kind)
        self.reason = reason
        super().__init__(f"{self.kind.value}: {reason}")

    def __repr__(self) -> str:
        return f"DecodeError(kind={self.kind.value!r}, reason={self.reason!r})"


class ConfigError(TransportError, ValueError):
    """A fault specification is invalid.

    Raised by :func:`transport.faults.parse_fault_args` and :meth:`FaultConfig.from_args` when a
    ``--fault KEY=VALUE`` string or a scenario's ``[faults]`` table names an unknown key or carries
    a bad value. The message names the key, what was expected and what came.
    """


class ClockError(TransportError, RuntimeError):
    """The clock was asked to break one of its invariants.

    Raised by the clocks of ``transport/clock.py``, for example when asked to move virtual time
    backwards ("time can't go backwards") or when a participant not registered with the
    coordinator tries to sleep.
    """


class MissionOver(ClockError):
    """Raised by ``sleep_until`` once the mission has ended (the coordinator said so).

    Leaving an ``async with participant:`` block with it is a normal exit (it is suppressed).
    """


class GateTimeout(ClockError, TimeoutError):
    """A virtual-clock gate waited too long for radio messages it was told had been sent.

    Raised by the virtual clock when a participant has been waiting more than its gate timeout
    for messages announced in a release (see ``notes/virtual-clock.md``: on loopback no message is
    really lost, so a long wait is a bug and must fail loudly). The message names every missing
    ``(sender, seq)``.

    Args:
        missing: the ``(sender, seq)`` pairs still missing, or a ready-made message string.
        waited_s: how long the gate waited (wall seconds), if known.
        t: the virtual time of the gate, if known.

    Attributes:
        missing: the missing ``(sender, seq)`` pairs as a tuple (empty if a string was given).
    """

    def __init__(
        self,
        missing: Iterable[tuple[int, int]] | str,
        *,
        waited_s: float | None = None,
        t: float | None = None,
    ) -> None:
        if isinstance(missing, str):
            self.missing: tuple[tuple[int, int], ...] = ()
            message = missing
        else:
            self.missing = tuple((int(s), int(q)) for s, q in missing)
            where = f" at t={t:g}" if t is not None else ""
            waited = f" after {waited_s:g} s" if waited_s is not None else ""
            pairs = ", ".join(f"(sender {s}, seq {q})" for s, q in self.missing) or "(none named)"
            message = f"clock gate{where} timed out{waited} waiting for {pairs}"
        self.waited_s = waited_s
        self.t = t
        super().__init__(message)


def field_error(reason: str, value: Any = None, sub: str = "") -> PydanticCustomError:
    """A validation error with our own wording, the bad value and a sub-path of the field.

    Validators raise it so that schema errors read ``arena.bounds[0]: xmin must be < xmax (got
    [1.2, 0.0])``: ``sub`` (``"[0]"``) is appended to the location pydantic reports.
    """
    ctx: dict[str, Any] = {"reason": reason, "sub": sub}
    if value is not None:
        ctx["value"] = value
    return PydanticCustomError("field", "{reason}", ctx)
