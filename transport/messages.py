"""Message schemas: what robots, the simulator and the runner say to each other.

Every message is a frozen pydantic v2 model with ``extra="forbid"`` that carries the header
``run`` (the mission's run id, a key chunk), ``sender`` (robot id, or -1 for the simulator),
``seq`` (the sender's sequence number on that stream) and ``t`` (virtual send time, seconds).

Floats must be finite (NaN and infinities are refused) and sizes are bounded, so a message that
exists is safe to use and to encode. Arrays are numpy float64 arrays owned by the message and made
read-only; they are validated with a few vectorised checks (shape, dtype, ``np.isfinite``), since
messages are built on the hot path of every decision.

| message          | stream (see ``keys.py``)      | payload                                       |
|------------------|-------------------------------|-----------------------------------------------|
| ``Plan``         | ``radio/<robot>`` (faults)    | pose, next waypoint, observations of the leg  |
| ``Leg``          | ``sim/leg/<robot>``           | the straight segment being driven             |
| ``FieldQuery``   | ``sim/field`` (query)         | sample points, index of the first sample      |
| ``FieldReading`` | ``sim/field`` (reply)         | the sensed values                             |
| ``MissionEnd``   | ``sim/end/sim``               | why and when the mission ended                |
| ``KnowledgeQuery`` / ``KnowledgeReply`` | ``robot/<r>/knowledge`` | the robot's GP on a grid |
| ``RobotReport``  | ``robot/<r>/report`` (reply)  | counters and message log, end of mission      |
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, NamedTuple, Self

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    Strict,
    field_validator,
    model_validator,
)

from transport.faults import CAUSES
from transport.geometry import Arena, Bounds
from transport.keys import validate_run_id

__all__ = [
    "DECISION_COLUMNS",
    "EVENT_COLUMNS",
    "MAX_BATCH",
    "MAX_DECISION_ROWS",
    "MAX_EVENTS",
    "MAX_GRID",
    "MAX_POINTS",
    "MESSAGE_TYPES",
    "Bounds",
    "FieldQuery",
    "FieldReading",
    "KnowledgeQuery",
    "KnowledgeReply",
    "Leg",
    "Message",
    "MessageEvent",
    "MissionEnd",
    "Plan",
    "RobotReport",
    "as_bounds",
    "event_row",
]

MAX_BATCH = 4096
"""Most observations one ``Plan`` may carry (a 10 s leg at 1 Hz carries ~10)."""
MAX_POINTS = 4096
"""Most sample points of one ``FieldQuery`` (and values of one ``FieldReading``)."""
MAX_GRID = 256
"""Most grid cells per axis of a ``KnowledgeQuery`` / ``KnowledgeReply``."""
_MAX_INT = 2**63 - 1  # ints must fit msgpack's int64


# --- scalar field types -------------------------------------------------------------------------


def _plain_int(value: Any) -> Any:
    """Let numpy integers through as Python ints; the strict int check then refuses the rest."""
    if isinstance(value, np.integer):
        return int(value)
    return value


def _pair(value: Any) -> Any:
    """Accept a numpy array of shape (2,) or a list where a pair is expected."""
    if isinstance(value, np.ndarray):
        if value.shape != (2,):
            raise ValueError(f"must be a pair (x, y) (got an array of shape {value.shape})")
        return tuple(value.tolist())
    if isinstance(value, list):
        return tuple(value)
    return value


FiniteFloat = Annotated[float, Strict(), Field(allow_inf_nan=False)]
Time = Annotated[float, Strict(), Field(allow_inf_nan=False, ge=0.0)]
Int = Annotated[int, BeforeValidator(_plain_int), Strict(), Field(le=_MAX_INT)]
Count = Annotated[int, BeforeValidator(_plain_int), Strict(), Field(ge=0, le=_MAX_INT)]
Point = Annotated[tuple[FiniteFloat, FiniteFloat], BeforeValidator(_pair)]
RunId = Annotated[str, Strict(), AfterValidator(validate_run_id)]


def as_bounds(value: Any) -> Bounds:
    """Validate ``[[xmin, xmax], [ymin, ymax]]`` (see :class:`transport.geometry.Arena`) and
    return it as a tuple of float pairs.

    Args:
        value: anything shaped (2, 2): nested lists, tuples or an array.

    Returns:
        ``((xmin, xmax), (ymin, ymax))`` as Python floats.

    Raises:
        ValueError: not (2, 2), not finite, or ``min >= max`` on an axis.
    """
    if isinstance(value, Arena):
        return value.bounds
    try:
        arr = np.asarray(value, dtype=np.float64)
        return Arena(arr.tolist() if arr.shape == (2, 2) else value).bounds
    except (TypeError, ValueError) as exc:  # pydantic's ValidationError is a ValueError
        raise ValueError(
            f"bounds must be finite [[xmin, xmax], [ymin, ymax]] with min < max on each axis "
            f"(got {value!r})"
        ) from exc


# --- array field types --------------------------------------------------------------------------


def _over_bytes(arr: np.ndarray) -> bool:
    """True if the array's memory belongs to an immutable ``bytes`` object."""
    base = arr.base
    while isinstance(base, np.ndarray):
        base = base.base
    return isinstance(base, bytes)


def _float_array(value: Any) -> np.ndarray:
    """Convert to a read-only float64 array the message owns, refusing non-numeric input."""
    if isinstance(value, np.ndarray):
        arr = value
    elif isinstance(value, list | tuple):
        arr = np.asarray(value)
    else:
        raise ValueError(f"must be an array or a list of numbers (got {type(value).__name__})")
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"must hold real numbers (got dtype {arr.dtype})")
    # An array decoded straight from immutable bytes (codec) is shared as is; anything else is
    # copied, so that freezing it cannot change the caller's array and the caller cannot change it.
    if not (arr.dtype == np.float64 and not arr.flags.writeable and _over_bytes(arr)):
        arr = arr.astype(np.float64, copy=True)
        arr.setflags(write=False)
    return arr


def _finite(arr: np.ndarray) -> np.ndarray:
    if not np.isfinite(arr).all():
        bad = int(np.flatnonzero(~np.isfinite(arr.ravel()))[0])
        raise ValueError(f"must be finite (got {float(arr.ravel()[bad])} at flat index {bad})")
    return arr


def _vector(max_len: int):
    def check(value: Any) -> np.ndarray:
        if isinstance(value, list | tuple) and len(value) > max_len:
            raise ValueError(f"must hold at most {max_len} values (got {len(value)})")
        arr = _float_array(value)
        if arr.ndim != 1:
            raise ValueError(f"must be 1-D (got shape {arr.shape})")
        if arr.shape[0] > max_len:
            raise ValueError(f"must hold at most {max_len} values (got {arr.shape[0]})")
        return _finite(arr)

    return check


def _points(max_len: int):
    def check(value: Any) -> np.ndarray:
        if isinstance(value, list | tuple) and len(value) > max_len:
            raise ValueError(f"must hold at most {max_len} points (got {len(value)})")
        arr = _float_array(value)
        if arr.size == 0 and arr.shape != (0, 2):  # [] and np.empty(0) mean "no points"
            arr = np.empty((0, 2))
            arr.setflags(write=False)
        if arr.ndim != 2 or arr.shape[1] != 2:
            raise ValueError(f"must have shape (n, 2) (got {arr.shape})")
        if arr.shape[0] > max_len:
            raise ValueError(f"must hold at most {max_len} points (got {arr.shape[0]})")
        return _finite(arr)

    return check


def _grid(value: Any) -> np.ndarray:
    if isinstance(value, list | tuple) and len(value) > MAX_GRID:
        raise ValueError(f"must have at most {MAX_GRID} rows (got {len(value)})")
    arr = _float_array(value)
    if arr.ndim != 2 or not (1 <= arr.shape[0] <= MAX_GRID and 1 <= arr.shape[1] <= MAX_GRID):
        raise ValueError(
            f"must have shape (ny, nx) with 1 <= nx, ny <= {MAX_GRID} (got {arr.shape})"
        )
    return _finite(arr)


ObsPoints = Annotated[np.ndarray, BeforeValidator(_points(MAX_BATCH))]
ObsValues = Annotated[np.ndarray, BeforeValidator(_vector(MAX_BATCH))]
QueryPoints = Annotated[np.ndarray, BeforeValidator(_points(MAX_POINTS))]
QueryValues = Annotated[np.ndarray, BeforeValidator(_vector(MAX_POINTS))]
Grid = Annotated[np.ndarray, BeforeValidator(_grid)]
GridSize = Annotated[int, BeforeValidator(_plain_int), Strict(), Field(ge=1, le=MAX_GRID)]


def _bounds_field(value: Any) -> Bounds:
    return as_bounds(value)


BoundsField = Annotated[Bounds, BeforeValidator(_bounds_field)]


# --- messages -----------------------------------------------------------------------------------


class Message(BaseModel):
    """The header every message carries.

    Attributes:
        run: the mission's run id (1-64 characters of ``[A-Za-z0-9_-]``).
        sender: robot id (>= 0), or -1 for the simulator.
        seq: the sender's sequence number on this stream (>= 0).
        t: virtual send time in seconds (>= 0).

    Equality compares types and field values (arrays element-wise, with their shapes); messages
    are hashable (arrays hash by shape and bytes).
    """

    model_config = ConfigDict(frozen=True, extra="forbid", arbitrary_types_allowed=True)

    run: RunId
    sender: Annotated[int, BeforeValidator(_plain_int), Strict(), Field(ge=-1, le=_MAX_INT)]
    seq: Count
    t: Time

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        for name in type(self).model_fields:
            a, b = getattr(self, name), getattr(other, name)
            if isinstance(a, np.ndarray):
                if a.shape != b.shape or not np.array_equal(a, b):
                    return False
            elif a != b:
                return False
        return True

    def __hash__(self) -> int:
        parts = []
        for name in type(self).model_fields:
            v = getattr(self, name)
            parts.append((v.shape, v.tobytes()) if isinstance(v, np.ndarray) else v)
        return hash((type(self).__name__, *parts))


class Plan(Message):
    """A robot's broadcast after each decision (radio; faults apply).

    Attributes:
        position: where the robot is now (x, y), metres.
        waypoint: the next waypoint it drives to.
        previous_waypoint: where the leg just finished started (its previous waypoint).
        obs_X: (n, 2) sample positions of the leg just finished; n may be 0.
        obs_y: (n,) sensed values at those positions.
        decision_index: how many decisions the robot has taken before this one (0 = first).
    """

    position: Point
    waypoint: Point
    previous_waypoint: Point
    obs_X: ObsPoints
    obs_y: ObsValues
    decision_index: Count

    @model_validator(mode="after")
    def _same_length(self) -> Self:
        if self.obs_X.shape[0] != self.obs_y.shape[0]:
            raise ValueError(
                f"obs_X has {self.obs_X.shape[0]} rows but obs_y has {self.obs_y.shape[0]} values"
            )
        return self


class Leg(Message):
    """The straight segment a robot drives from ``t_start`` to ``t_end`` (sim plane, no faults)."""

    start: Point
    end: Point
    t_start: Time
    t_end: Time

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if self.t_end < self.t_start:
            raise ValueError(f"t_end must be >= t_start (got {self.t_end} < {self.t_start})")
        return self


class FieldQuery(Message):
    """A robot asks the simulator for the signal at its sample points.

    Attributes:
        points: (n, 2) sample positions.
        first_sample_index: the robot's running sample counter at ``points[0]``; the simulator
            keys the measurement noise of point i by ``(seed, robot, first_sample_index + i)``.
    """

    points: QueryPoints
    first_sample_index: Count


class FieldReading(Message):
    """The simulator's reply to a :class:`FieldQuery`.

    Attributes:
        values: (n,) sensed values, one per queried point.
        query_seq: the ``seq`` of the query answered.
    """

    values: QueryValues
    query_seq: Count


class MissionEnd(Message):
    """The referee ends the mission.

    Attributes:
        reason: ``"found"`` (a robot came within epsilon of the source), ``"timeout"`` (t_max
            reached) or ``"no_robots"`` (every robot died).
        t_end: the virtual time the mission ended.
        robot: who found the source; required when ``reason == "found"``, else usually None.
        source: the global source position (x, y).
    """

    reason: Literal["found", "timeout", "no_robots"]
    t_end: Time
    robot: Count | None
    source: Point

    @model_validator(mode="after")
    def _finder(self) -> Self:
        if self.reason == "found" and self.robot is None:
            raise ValueError("robot must name the finder when reason is 'found' (got None)")
        return self


class KnowledgeQuery(Message):
    """Ask a robot for its knowledge model on a regular grid.

    Attributes:
        bounds: ``((xmin, xmax), (ymin, ymax))`` of the grid, min < max.
        nx, ny: grid points per axis, 1..MAX_GRID; cell (j, i) is at
            ``(linspace(xmin, xmax, nx)[i], linspace(ymin, ymax, ny)[j])``.
        std: also the standard deviation (False: the mean only, about half the robot's work
            on a 100 x 100 grid; the reply's ``std`` is then None).
    """

    bounds: BoundsField
    nx: GridSize
    ny: GridSize
    std: bool = True


class KnowledgeReply(Message):
    """A robot's GP on the grid of a :class:`KnowledgeQuery`.

    Attributes:
        mean: (ny, nx) predictive mean.
        std: (ny, nx) predictive standard deviation (>= 0), or None if the query did not ask.
        n_obs: observations in the model.
        decisions: decisions taken so far.
    """

    mean: Grid
    std: Grid | None = None
    n_obs: Count
    decisions: Count

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        if self.std is None:
            return self
        if self.mean.shape != self.std.shape:
            raise ValueError(f"mean {self.mean.shape} and std {self.std.shape} must have one shape")
        if not (self.std >= 0).all():
            raise ValueError("std must be >= 0 everywhere")
        return self


MAX_EVENTS = 200_000
"""Most message-log rows one :class:`RobotReport` carries (the robot keeps the first ones)."""
MAX_DECISIONS = 1_000_000
EVENT_COLUMNS = (
    "t_send_s",
    "sender",
    "receiver",
    "seq",
    "bytes",
    "delivered",
    "cause",
    "t_deliver_s",
)
"""Columns of :attr:`RobotReport.events`; ``cause`` is 0 when delivered, else 1 + the index of
the drop cause in :data:`transport.faults.CAUSES`; ``t_deliver_s`` is -1 when dropped."""


class MessageEvent(NamedTuple):
    """One radio message as judged by its receiver (a row of ``messages.csv``)."""

    t_send_s: float
    sender: int
    receiver: int
    seq: int
    bytes: int
    delivered: bool
    cause: str
    t_deliver_s: float | None


def _events(value: Any) -> np.ndarray:
    if isinstance(value, list | tuple) and len(value) > MAX_EVENTS:
        raise ValueError(f"must hold at most {MAX_EVENTS} rows (got {len(value)})")
    arr = _float_array(value)
    if arr.size == 0:
        arr = np.empty((0, len(EVENT_COLUMNS)))
        arr.setflags(write=False)
    if arr.ndim != 2 or arr.shape[1] != len(EVENT_COLUMNS):
        raise ValueError(f"must have shape (n, {len(EVENT_COLUMNS)}) (got {arr.shape})")
    if arr.shape[0] > MAX_EVENTS:
        raise ValueError(f"must hold at most {MAX_EVENTS} rows (got {arr.shape[0]})")
    _finite(arr)
    cause = arr[:, 6]
    if ((cause < 0) | (cause > len(CAUSES)) | (cause != np.round(cause))).any():
        raise ValueError(f"cause codes must be integers in 0..{len(CAUSES)}")
    return arr


def _peer_plans(value: Any) -> np.ndarray:
    arr = _float_array(value)
    if arr.size == 0:
        arr = np.empty((0, 5))
        arr.setflags(write=False)
    if arr.ndim != 2 or arr.shape[1] != 5 or arr.shape[0] > MAX_BATCH:
        raise ValueError(f"must have shape (m, 5) with m <= {MAX_BATCH} (got {arr.shape})")
    return _finite(arr)


MAX_DECISION_ROWS = 20_000
"""Most rows of :attr:`RobotReport.decision_log` (the robot keeps the first ones)."""
DECISION_COLUMNS = (
    "t_s",
    "decision",
    "x_m",
    "y_m",
    "waypoint_x_m",
    "waypoint_y_m",
    "x_star_x_m",
    "x_star_y_m",
    "g",
    "h",
    "alpha",
)
"""Columns of :attr:`RobotReport.decision_log`, one row per decision: time, decision index,
position, the waypoint chosen (clipped to the arena and the reach), x̄* (the expected source), the
knowledge-gain and source-seeking terms g and h of the chosen waypoint and the α in effect. NaN
where the policy gives no such value (Alg. 1's first decision, baselines without g or x̄*)."""


def _decision_log(value: Any) -> np.ndarray:
    if isinstance(value, list | tuple) and len(value) > MAX_DECISION_ROWS:
        raise ValueError(f"must hold at most {MAX_DECISION_ROWS} rows (got {len(value)})")
    arr = _float_array(value)
    if arr.size == 0:
        arr = np.empty((0, len(DECISION_COLUMNS)))
        arr.setflags(write=False)
    if arr.ndim != 2 or arr.shape[1] != len(DECISION_COLUMNS):
        raise ValueError(f"must have shape (n, {len(DECISION_COLUMNS)}) (got {arr.shape})")
    if arr.shape[0] > MAX_DECISION_ROWS:
        raise ValueError(f"must hold at most {MAX_DECISION_ROWS} rows (got {arr.shape[0]})")
    # NaN marks a value the policy does not give; infinities are refused.
    if np.isinf(arr).any():
        raise ValueError("must not hold infinities (NaN marks a missing value)")
    if arr.shape[0] and not np.isfinite(arr[:, :6]).all():
        raise ValueError("t_s, decision, position and waypoint must be finite")
    return arr


_NO_DECISIONS = np.empty((0, len(DECISION_COLUMNS)))
_NO_DECISIONS.setflags(write=False)
Events = Annotated[np.ndarray, BeforeValidator(_events)]
DecisionLog = Annotated[np.ndarray, BeforeValidator(_decision_log)]
PeerPlans = Annotated[np.ndarray, BeforeValidator(_peer_plans)]
Seconds = Annotated[float, Strict(), Field(allow_inf_nan=False, ge=0.0)]
DecisionTimes = Annotated[np.ndarray, BeforeValidator(_vector(MAX_DECISIONS))]


class RobotReport(Message):
    """A robot's counters and message log at the end of a mission (``robot/<r>/report``).

    The runner reads it after the mission's end; :func:`swarm.mission.assemble_result` sums the
    counters into the result and ``messages.csv`` is the union of the ``events``.

    Attributes:
        decisions: decisions taken.
        distance_m: distance driven (the referee measures its own from the legs).
        radio_sent, radio_bytes_sent, observations_sent: what this robot broadcast.
        received: radio messages handed to it by the clock (own ones included).
        delivered: peers' messages that passed the fault model and were merged.
        dropped: per drop cause (``transport.faults.CAUSES``), messages the fault model dropped.
        malformed: messages that failed to decode (counted and dropped).
        aoi_sum_s, aoi_max_s: age of information of the delivered messages, sum and maximum.
        decision_ms: wall time of each decision, ms.
        events: the message log, one row per judged message (columns ``EVENT_COLUMNS``).
        crashed: the robot crashed on schedule.
        field_errors: field queries the simulator did not answer.
        knowledge_gain_mean: mean knowledge-gain term g of the chosen waypoints, or None.
        n_obs, n_own_obs: observations known, and how many are its own.
        position: where it is.
        peer_plans: the peers' planned segments it holds, rows ``(peer, sx, sy, ex, ey)``.
        decision_log: one row per decision (columns :data:`DECISION_COLUMNS`; empty from a
            robot that predates it): what the viewer and ``decisions.csv`` show.
    """

    decisions: Count
    distance_m: Seconds
    radio_sent: Count
    radio_bytes_sent: Count
    observations_sent: Count
    received: Count
    delivered: Count
    dropped: dict[str, Count]
    malformed: Count
    aoi_sum_s: Seconds
    aoi_max_s: Seconds
    decision_ms: DecisionTimes
    events: Events
    crashed: bool
    field_errors: Count
    knowledge_gain_mean: FiniteFloat | None
    n_obs: Count
    n_own_obs: Count
    position: Point
    peer_plans: PeerPlans
    decision_log: DecisionLog = _NO_DECISIONS

    @field_validator("dropped")
    @classmethod
    def _causes(cls, value: dict[str, int]) -> dict[str, int]:
        unknown = sorted(set(value) - set(CAUSES))
        if unknown:
            raise ValueError(f"unknown drop cause(s) {unknown} (expected {', '.join(CAUSES)})")
        return value

    def message_events(self) -> list[MessageEvent]:
        """The message log as typed rows."""
        out = []
        for t, snd, rcv, seq, size, ok, cause, t_del in self.events.tolist():
            out.append(
                MessageEvent(
                    t,
                    int(snd),
                    int(rcv),
                    int(seq),
                    int(size),
                    bool(ok),
                    CAUSES[int(cause) - 1] if cause else "",
                    t_del if ok else None,
                )
            )
        return out

    def peer_segments(self) -> dict[int, tuple[tuple[float, float], tuple[float, float]]]:
        """The peers' planned segments by peer id."""
        return {int(p): ((sx, sy), (ex, ey)) for p, sx, sy, ex, ey in self.peer_plans.tolist()}


def event_row(
    t_send: float,
    sender: int,
    receiver: int,
    seq: int,
    size: int,
    delivered: bool,
    cause: str | None,
    t_deliver: float | None,
) -> tuple[float, ...]:
    """One row of :attr:`RobotReport.events` (see ``EVENT_COLUMNS``)."""
    code = 0 if not cause else 1 + CAUSES.index(cause)
    t_del = t_deliver if delivered and t_deliver is not None else -1.0
    return (t_send, sender, receiver, seq, size, 1.0 if delivered else 0.0, code, t_del)


MESSAGE_TYPES: tuple[type[Message], ...] = (
    Plan,
    Leg,
    FieldQuery,
    FieldReading,
    MissionEnd,
    KnowledgeQuery,
    KnowledgeReply,
    RobotReport,
)
