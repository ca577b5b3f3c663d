"""Counted messages on the wire: the frame every counted stream carries, and reading one back.

Participants of the clock publish on *counted streams* (``radio``, ``sim/leg``, ``sim/end``;
see :mod:`transport.keys`). Every payload there is framed::

    <4s   magic b"SWF1"
    <i    sender (participant id; -1 is the simulator)
    <Q    seq (the sender's count on this stream, from 0)
    <d    t_send (mission time of the send, s)
    ...   the message, encoded by transport.codec

:func:`read_counted` is the one call an observer (a viewer, a logger) needs: it checks the key,
unframes, checks that the frame's sender is the key's, and decodes the message, never raising.
Pure: no I/O, no asyncio.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from transport import keys
from transport.codec import decode
from transport.errors import DecodeError, DecodeErrorKind
from transport.messages import Leg, Message, MissionEnd, Plan

__all__ = [
    "HEADER_BYTES",
    "STREAM_MESSAGES",
    "Counted",
    "Envelope",
    "frame",
    "read_counted",
    "unframe",
]

STREAM_MESSAGES: dict[str, type[Message]] = {
    keys.RADIO_STREAM: Plan,
    keys.LEG_STREAM: Leg,
    keys.END_STREAM: MissionEnd,
}
"""The message type each counted stream carries."""

_MAGIC = b"SWF1"
_HEADER = struct.Struct("<4siQd")  # magic, sender int32, seq uint64, t_send float64
HEADER_BYTES = _HEADER.size


@dataclass(frozen=True, slots=True)
class Envelope:
    """A counted message as handed to a participant by ``take``."""

    sender: int
    seq: int
    t_send: float
    payload: bytes


def frame(sender: int, seq: int, t_send: float, payload: bytes) -> bytes:
    """The framed payload of one counted message."""
    return _HEADER.pack(_MAGIC, sender, seq, t_send) + payload


def unframe(data: bytes) -> Envelope | None:
    """The envelope of a framed message, or None if it is malformed."""
    if len(data) < _HEADER.size:
        return None
    magic, sender, seq, t_send = _HEADER.unpack_from(data)
    if magic != _MAGIC or sender < keys.SIM_ID or not math.isfinite(t_send):
        return None
    return Envelope(sender, seq, t_send, bytes(data[_HEADER.size :]))


@dataclass(frozen=True, slots=True)
class Counted:
    """A counted message read back by :func:`read_counted`.

    Attributes:
        run: the run id of its key.
        stream: the stream (``radio``, ``sim/leg``, ``sim/end``).
        sender: the sender (robot id, -1 the simulator).
        seq: the sender's sequence number on the stream.
        t_send: mission time of the send, s.
        message: the decoded message (a ``Plan``, ``Leg`` or ``MissionEnd``).
    """

    run: str
    stream: str
    sender: int
    seq: int
    t_send: float
    message: Message


def read_counted(key: str, payload: bytes) -> Counted | DecodeError:
    """Unframe and decode a message heard on a counted stream's key; never raises.

    Args:
        key: the key it arrived on, ``swarm/<run>/<stream>/<sender>``.
        payload: the framed payload.

    Returns:
        The message with its header, or a :class:`~transport.errors.DecodeError` saying why it
        was refused: not a counted stream's key, a bad frame, a frame whose sender is not the
        key's, a message that does not decode, or one of another type than its stream carries.
    """
    where = keys.parse_stream_key(key)
    if where is None:
        return DecodeError(DecodeErrorKind.HEADER, f"not a counted stream's key: {key[:120]!r}")
    run, stream, sender = where
    env = unframe(payload) if isinstance(payload, bytes | bytearray) else None
    if env is None:
        return DecodeError(DecodeErrorKind.HEADER, f"{stream}: not a counted-message frame")
    if env.sender != sender:
        return DecodeError(
            DecodeErrorKind.HEADER,
            f"{stream}: frame sender {env.sender} on the key of sender {sender}",
        )
    msg = decode(env.payload, STREAM_MESSAGES[stream])
    if isinstance(msg, DecodeError):
        return msg
    if msg.sender != sender and stream != keys.END_STREAM:
        return DecodeError(
            DecodeErrorKind.SCHEMA, f"{stream}: message of sender {msg.sender} from {sender}"
        )
    return Counted(run, stream, sender, env.seq, env.t_send, msg)
