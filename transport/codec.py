"""Wire format: messages to bytes and back, with msgpack.

Layout of every payload::

    byte 0     FORMAT_VERSION
    byte 1     type tag (TAGS), so a decoder can dispatch and size-check before parsing
    bytes 2..  msgpack array of the model's field values, in declaration order

Arrays travel as a msgpack extension (code 1): ``ndim`` (u8), the shape (u32 each), then the
float64 values little-endian, packed (never as a list of floats).

Compact observations (``Codec(arena, compact=True)``, tag ``PLAN_COMPACT``): a ``Plan``'s
``obs_X``/``obs_y`` are replaced by one msgpack ``bin``::

    <4d  the arena bounds xmin, xmax, ymin, ymax used for positions        32 bytes
    <2f  lo, hi: the value range (float32, rounded outwards from min/max)   8 bytes
    <nH  x codes, <nH y codes, <nH value codes                              6 bytes per observation

(an empty batch is an empty ``bin``). Positions are quantised to 16 bits on the arena, values on
``[lo, hi]``, so a decoded coordinate is within ``(xmax - xmin) / 65535 / 2`` of the original and a
value within ``(hi - lo) / 65535 / 2`` (plus float64 rounding). This is what travels on the radio:
peers receive quantised observations; the sender keeps its own at full precision. Carrying the
bounds makes each payload self-describing, so :func:`decode` needs no arena.

Decoding never raises: :func:`decode` returns a :class:`~transport.errors.DecodeError` whose
``kind`` says why, so a bad radio message is counted and dropped by the receiver.
"""

from __future__ import annotations

import struct
from typing import Any, TypeVar

import msgpack
import numpy as np
import pydantic

from transport.errors import DecodeError, DecodeErrorKind
from transport.messages import (
    MAX_BATCH,
    FieldQuery,
    FieldReading,
    KnowledgeQuery,
    KnowledgeReply,
    Leg,
    Message,
    MissionEnd,
    Plan,
    RobotReport,
    as_bounds,
)
from transport.rng import keyed_rng

__all__ = [
    "FORMAT_VERSION",
    "MAX_BYTES",
    "MAX_MESSAGE_BYTES",
    "PLAN_COMPACT",
    "TAGS",
    "Codec",
    "bytes_per_observation",
    "decode",
    "encode",
]

M = TypeVar("M", bound=Message)

FORMAT_VERSION = 1
TAGS: dict[type[Message], int] = {
    Plan: 1,
    Leg: 2,
    FieldQuery: 3,
    FieldReading: 4,
    MissionEnd: 5,
    KnowledgeQuery: 6,
    KnowledgeReply: 7,
    RobotReport: 8,
}
PLAN_COMPACT = 17  # tag of a Plan whose observations use the compact codec
_BY_TAG: dict[int, type[Message]] = {tag: cls for cls, tag in TAGS.items()} | {PLAN_COMPACT: Plan}

MAX_MESSAGE_BYTES = 1 << 20
"""Default payload limit (1 MiB); the per-type limits of MAX_BYTES are tighter but for one."""
MAX_BYTES: dict[type[Message], int] = {
    Plan: 128 << 10,  # 4096 obs x 24 B (plain) ~ 96 KiB
    Leg: 1 << 10,
    FieldQuery: 128 << 10,  # 4096 points x 16 B = 64 KiB
    FieldReading: 64 << 10,  # 4096 values x 8 B = 32 KiB
    MissionEnd: 1 << 10,
    KnowledgeQuery: 1 << 10,
    KnowledgeReply: 3 << 20,  # two 256 x 256 float64 grids are 1 MiB; above the default on purpose
    RobotReport: 24 << 20,  # MAX_EVENTS x 8 float64 = 12.8 MB, plus one float per decision
}
_ABS_MAX = max(MAX_BYTES.values())

_ARRAY_EXT = 1
_HEADER = 2
_U16 = 65535
_COMPACT_HEAD = struct.Struct("<4d2f")  # arena bounds, value range


# --- arrays as a msgpack extension --------------------------------------------------------------


def _pack_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        arr = np.ascontiguousarray(obj, dtype="<f8")
        head = struct.pack(f"<B{arr.ndim}I", arr.ndim, *arr.shape)
        return msgpack.ExtType(_ARRAY_EXT, head + arr.tobytes())
    raise TypeError(f"cannot encode {type(obj).__name__} in a message")


def _ext_hook(code: int, data: bytes) -> np.ndarray:
    if code != _ARRAY_EXT:
        raise ValueError(f"unknown msgpack extension code {code}")
    if not data or data[0] > 2:
        raise ValueError("array extension must have ndim 1 or 2")
    ndim = data[0]
    head = 1 + 4 * ndim
    if len(data) < head:
        raise ValueError("array extension truncated in its shape")
    shape = struct.unpack_from(f"<{ndim}I", data, 1)
    if 8 * int(np.prod(shape, dtype=np.int64)) != len(data) - head:
        raise ValueError(f"array extension of shape {shape} has {len(data) - head} data bytes")
    # Slicing copies into a new immutable bytes object: the array may then be shared read-only.
    return np.frombuffer(data[head:], dtype="<f8").reshape(shape)


# --- compact observations -----------------------------------------------------------------------


def _quantise(v: np.ndarray, lo: float, hi: float) -> np.ndarray:
    span = hi - lo
    if span <= 0.0:
        return np.zeros(v.shape, dtype="<u2")
    return np.clip(np.rint((v - lo) * (_U16 / span)), 0, _U16).astype("<u2")


def _dequantise(q: np.ndarray, lo: float, hi: float) -> np.ndarray:
    v = lo + q.astype(np.float64) * ((hi - lo) / _U16)
    v[q == _U16] = hi  # exact at the top end too (lo + 65535 * step can miss hi by an ulp)
    return v


def _f32_outward(lo: float, hi: float) -> tuple[float, float]:
    """The float32 range containing [lo, hi], so the decoder uses exactly the encoder's range."""
    f32_max = float(np.finfo(np.float32).max)
    if not (-f32_max <= lo and hi <= f32_max):
        raise ValueError(f"observation values must lie within float32 range (got [{lo}, {hi}])")
    lo32, hi32 = np.float32(lo), np.float32(hi)
    # Compare in float64: under NEP 50 `float32 > float` would round the float to float32 first.
    if float(lo32) > lo:
        lo32 = np.nextafter(lo32, np.float32(-np.inf))
    if float(hi32) < hi:
        hi32 = np.nextafter(hi32, np.float32(np.inf))
    return float(lo32), float(hi32)


def _pack_obs(X: np.ndarray, y: np.ndarray, arena: tuple[tuple[float, float], ...]) -> bytes:
    if y.shape[0] == 0:
        return b""
    (x0, x1), (y0, y1) = arena
    # Samples are taken inside the arena; allow float noise at the walls, refuse real escapes.
    tol = 1e-9 * max(x1 - x0, y1 - y0)
    if (
        X[:, 0].min() < x0 - tol
        or X[:, 0].max() > x1 + tol
        or X[:, 1].min() < y0 - tol
        or X[:, 1].max() > y1 + tol
    ):
        raise ValueError(
            f"observation positions must lie inside the arena {arena} for the compact codec "
            "(fix the arena bounds, or use Codec(compact=False))"
        )
    lo, hi = _f32_outward(float(y.min()), float(y.max()))
    head = _COMPACT_HEAD.pack(x0, x1, y0, y1, lo, hi)
    qx = _quantise(X[:, 0], x0, x1)
    qy = _quantise(X[:, 1], y0, y1)
    qv = _quantise(y, lo, hi)
    return head + qx.tobytes() + qy.tobytes() + qv.tobytes()


def _unpack_obs(block: Any) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(block, bytes):
        raise ValueError(f"compact observations must be bytes (got {type(block).__name__})")
    if not block:
        return np.empty((0, 2)), np.empty(0)
    rest = len(block) - _COMPACT_HEAD.size
    if rest <= 0 or rest % 6:
        raise ValueError(f"compact observations of {len(block)} bytes are not 40 + 6 n")
    n = rest // 6
    if n > MAX_BATCH:
        raise ValueError(f"must hold at most {MAX_BATCH} observations (got {n})")
    x0, x1, y0, y1, lo, hi = _COMPACT_HEAD.unpack_from(block)
    as_bounds([[x0, x1], [y0, y1]])  # raises ValueError on bad bounds
    if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
        raise ValueError(f"compact value range must be finite with lo <= hi (got [{lo}, {hi}])")
    q = np.frombuffer(block, dtype="<u2", offset=_COMPACT_HEAD.size).reshape(3, n)
    X = np.column_stack((_dequantise(q[0], x0, x1), _dequantise(q[1], y0, y1)))
    return X, _dequantise(q[2], lo, hi)


# --- encode / decode ----------------------------------------------------------------------------


def _fields(cls: type[Message]) -> tuple[str, ...]:
    return tuple(cls.model_fields)


def _encode(msg: Message, arena: tuple[tuple[float, float], ...] | None) -> bytes:
    cls = type(msg)
    if cls not in TAGS:
        raise TypeError(f"encode expects one of the transport messages (got {cls.__name__})")
    values = [getattr(msg, name) for name in _fields(cls)]
    tag = TAGS[cls]
    if cls is Plan and arena is not None:
        i = _fields(Plan).index("obs_X")
        values[i : i + 2] = [_pack_obs(msg.obs_X, msg.obs_y, arena)]  # type: ignore[attr-defined]
        tag = PLAN_COMPACT
    body = msgpack.packb(values, default=_pack_default, use_bin_type=True)
    return bytes((FORMAT_VERSION, tag)) + body


def encode(msg: Message) -> bytes:
    """Encode a message in the plain format (arrays as packed float64).

    Args:
        msg: any message of ``transport.messages``.

    Returns:
        The payload: version byte, type tag, msgpack body.

    Raises:
        TypeError: ``msg`` is not a transport message.
    """
    return _encode(msg, None)


def _schema_reason(cls: type[Message], exc: pydantic.ValidationError) -> str:
    parts = []
    for err in exc.errors(include_url=False)[:3]:
        loc = ".".join(str(p) for p in err["loc"])
        parts.append(f"{cls.__name__}{'.' + loc if loc else ''}: {err['msg']}")
    more = exc.error_count() - len(parts)
    return "; ".join(parts) + (f" (and {more} more)" if more > 0 else "")


def _decode(data: Any, cls: type[M] | None) -> M | DecodeError:
    if not isinstance(data, bytes | bytearray | memoryview):
        return DecodeError(
            DecodeErrorKind.TYPE, f"payload must be bytes (got {type(data).__name__})"
        )
    size = len(data) if not isinstance(data, memoryview) else data.nbytes
    if size > _ABS_MAX:
        return DecodeError(DecodeErrorKind.OVERSIZE, f"payload of {size} bytes exceeds {_ABS_MAX}")
    if size < _HEADER + 1:
        return DecodeError(DecodeErrorKind.HEADER, f"payload of {size} bytes is too short")
    data = bytes(data)
    version, tag = data[0], data[1]
    if version != FORMAT_VERSION:
        return DecodeError(
            DecodeErrorKind.HEADER,
            f"format version must be {FORMAT_VERSION} (got {version})",
        )
    found = _BY_TAG.get(tag)
    if found is None:
        return DecodeError(DecodeErrorKind.HEADER, f"unknown type tag {tag}")
    limit = MAX_BYTES[found]
    if size > limit:
        return DecodeError(
            DecodeErrorKind.OVERSIZE, f"{found.__name__} payload of {size} bytes exceeds {limit}"
        )
    if cls is not None and found is not cls:
        return DecodeError(DecodeErrorKind.TYPE, f"expected {cls.__name__} (got {found.__name__})")
    try:
        body = msgpack.unpackb(
            memoryview(data)[_HEADER:],
            ext_hook=_ext_hook,
            raw=False,
            use_list=True,
            strict_map_key=True,
            max_str_len=256,
            max_bin_len=limit,
            max_ext_len=limit,
            max_array_len=32,
            max_map_len=16,
        )
    except (ValueError, TypeError, msgpack.UnpackException) as exc:  # ExtraData, StackError...
        return DecodeError(DecodeErrorKind.MSGPACK, f"{found.__name__} body: {exc}")
    names = list(_fields(found))
    if tag == PLAN_COMPACT:
        i = names.index("obs_X")
        names[i : i + 2] = ["obs"]
    if not isinstance(body, list) or len(body) != len(names):
        got = f"{len(body)} values" if isinstance(body, list) else type(body).__name__
        return DecodeError(
            DecodeErrorKind.SCHEMA,
            f"{found.__name__} body must be a list of {len(names)} field values (got {got})",
        )
    fields = dict(zip(names, body, strict=True))
    if tag == PLAN_COMPACT:
        try:
            fields["obs_X"], fields["obs_y"] = _unpack_obs(fields.pop("obs"))
        except ValueError as exc:
            return DecodeError(DecodeErrorKind.SCHEMA, f"Plan.obs: {exc}")
    try:
        return found.model_validate(fields)  # type: ignore[return-value]
    except pydantic.ValidationError as exc:
        return DecodeError(DecodeErrorKind.SCHEMA, _schema_reason(found, exc))


def decode(data: bytes, cls: type[M] | None = None) -> M | DecodeError:
    """Decode a payload into a message; never raises.

    The payload is size-checked against its type's limit (``MAX_BYTES``) before any parsing, then
    unpacked with msgpack's own size limits, then validated by the model.

    Args:
        data: the payload (``bytes``, ``bytearray`` or ``memoryview``).
        cls: the expected message type, or None to accept any.

    Returns:
        The message, or a :class:`~transport.errors.DecodeError` (returned, not raised) whose
        ``kind`` is oversize, header, msgpack, schema or type and whose ``reason`` names the field.
    """
    try:
        return _decode(data, cls)
    except Exception as exc:  # a decoder facing hostile bytes must not unwind its caller
        return DecodeError(DecodeErrorKind.SCHEMA, f"unexpected {type(exc).__name__}: {exc}")


class Codec:
    """Encoder/decoder bound to an arena, for the compact observation format.

    Args:
        arena_bounds: ``[[xmin, xmax], [ymin, ymax]]``; required when ``compact`` is True.
        compact: encode ``Plan`` observations with 16-bit quantisation (6 bytes each) rather
            than as packed float64 (24 bytes each). Other messages are the same in both modes.

    Raises:
        ValueError: bad bounds, or ``compact`` without bounds.
    """

    def __init__(self, arena_bounds: Any = None, *, compact: bool = True) -> None:
        if compact and arena_bounds is None:
            raise ValueError("Codec(compact=True) needs arena_bounds [[xmin, xmax], [ymin, ymax]]")
        self.arena_bounds = None if arena_bounds is None else as_bounds(arena_bounds)
        self.compact = compact

    def __repr__(self) -> str:
        return f"Codec(arena_bounds={self.arena_bounds!r}, compact={self.compact})"

    def encode(self, msg: Message) -> bytes:
        """Encode ``msg``; Plans carry compact observations if this codec is compact.

        Raises:
            TypeError: ``msg`` is not a transport message.
            ValueError: compact mode and an observation lies outside the arena.
        """
        return _encode(msg, self.arena_bounds if self.compact else None)

    def decode(self, data: bytes, cls: type[M] | None = None) -> M | DecodeError:
        """Decode any payload (compact or plain); never raises. See :func:`decode`."""
        return decode(data, cls)


def bytes_per_observation(codec: Codec | None = None, n: int = 400) -> float:
    """Marginal payload bytes per shared observation under ``codec``.

    Encodes one Plan with ``n`` and one with ``2 n`` observations (the same header) and returns
    the size difference over ``n``, so fixed overheads cancel. Used by ``swarm bench``.

    Args:
        codec: the codec to measure (default: plain).
        n: the smaller batch size, 1..MAX_BATCH // 2.

    Returns:
        Bytes per observation: 6.0 compact, 24.0 plain (msgpack length prefixes may add a
        fraction when the two sizes straddle a 256- or 65536-byte boundary).

    Raises:
        ValueError: ``n`` out of range.
    """
    if not 1 <= n <= MAX_BATCH // 2:
        raise ValueError(f"n must be in [1, {MAX_BATCH // 2}] (got {n})")
    codec = codec or Codec(compact=False)
    (x0, x1), (y0, y1) = codec.arena_bounds or ((0.0, 1.0), (0.0, 1.0))
    rng = keyed_rng(0, "bench", "bytes_per_observation")
    X = np.column_stack((rng.uniform(x0, x1, 2 * n), rng.uniform(y0, y1, 2 * n)))
    y = rng.normal(size=2 * n)

    def size(k: int) -> int:
        plan = Plan(
            run="bench", sender=0, seq=1, t=10.0, position=(x0, y0), waypoint=(x1, y1),
            previous_waypoint=(x0, y0), obs_X=X[:k], obs_y=y[:k], decision_index=1,
        )  # fmt: skip
        return len(codec.encode(plan))

    return (size(2 * n) - size(n)) / n
