"""Pure geometry shared by every layer: the arena, a timed straight leg, a robot's track.

One :class:`Arena` type is the scenario's ``[arena]`` table, the brain's feasible region, the
codec's quantisation box and the figures' frame. One :class:`Segment` (a straight leg driven from
``start`` at ``t0`` to ``end`` at ``t1``) and one :class:`Track` (a robot's legs in time order)
are what the robot drives, what the referee judges and what the figures draw. Their arithmetic is
written once here, so the robot's idea of where it was, the referee's distances and the figures'
paths cannot drift apart.

No I/O, no asyncio, no Zenoh: the brain imports this module.
"""

from __future__ import annotations

import bisect
import functools
import math
from collections.abc import Iterable, Iterator
from typing import Annotated, Any, NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from transport.errors import field_error

__all__ = [
    "Arena",
    "Bounds",
    "Segment",
    "Track",
    "leg_samples",
]

Bounds = tuple[tuple[float, float], tuple[float, float]]
"""``((xmin, xmax), (ymin, ymax))`` in metres."""

_Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]


class Arena(BaseModel):
    """The rectangular search arena ``[[xmin, xmax], [ymin, ymax]]`` in metres.

    ``Arena(((0, 2.4), (0, 2.4)))`` or ``Arena(bounds=...)``; frozen, validated (finite, each
    range strictly increasing). ``lower``, ``upper`` and ``size`` are read-only numpy arrays.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    bounds: tuple[tuple[_Finite, _Finite], tuple[_Finite, _Finite]]

    def __init__(self, bounds: Any = None, /, **data: Any) -> None:
        if bounds is not None:
            data["bounds"] = bounds
        super().__init__(**data)

    @field_validator("bounds", mode="before")
    @classmethod
    def _plain(cls, value: Any) -> Any:
        if isinstance(value, np.ndarray):
            return value.tolist()
        return value

    @field_validator("bounds")
    @classmethod
    def _ordered(cls, bounds: Bounds) -> Bounds:
        for i, (lo, hi) in enumerate(bounds):
            if not lo < hi:
                axis = "xy"[i]
                raise field_error(f"{axis}min must be < {axis}max", [lo, hi], sub=f"[{i}]")
        return bounds

    @property
    def lower(self) -> np.ndarray:
        """``(xmin, ymin)``."""
        return _corners(self.bounds)[0]

    @property
    def upper(self) -> np.ndarray:
        """``(xmax, ymax)``."""
        return _corners(self.bounds)[1]

    @property
    def size(self) -> np.ndarray:
        """``(width, height)``."""
        return _corners(self.bounds)[2]

    @property
    def diagonal(self) -> float:
        """Length of the diagonal, m."""
        return float(np.hypot(*self.size))

    def contains(self, points: Any, tol: float = 0.0) -> np.ndarray:
        """Whether points lie in the closed arena (widened by ``tol``).

        Returns a numpy bool for one point (shape (2,)), a bool array for (n, 2) points.
        """
        p = np.asarray(points, dtype=float)
        return np.all((p >= self.lower - tol) & (p <= self.upper + tol), axis=-1)

    def clip(self, points: Any) -> np.ndarray:
        """Points moved onto the arena (coordinate-wise clamp)."""
        return np.clip(points, self.lower, self.upper)


@functools.lru_cache(maxsize=256)
def _corners(bounds: Bounds) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read-only ``(lower, upper, size)`` arrays of ``bounds``, made once per arena (kept out of
    the model so that equality, hashing and pickling see only the bounds)."""
    lower = np.array([bounds[0][0], bounds[1][0]], dtype=float)
    upper = np.array([bounds[0][1], bounds[1][1]], dtype=float)
    size = upper - lower
    for arr in (lower, upper, size):
        arr.setflags(write=False)
    return lower, upper, size


def leg_samples(
    start: np.ndarray, end: np.ndarray, t_start: float, t_end: float, rate_hz: float
) -> tuple[np.ndarray, np.ndarray]:
    """Sample times and positions along a straight leg at ``rate_hz``.

    Samples are taken at ``t_start + j / rate_hz`` for ``j = 1 .. floor((t_end - t_start) *
    rate_hz)``: a 4 s first leg at 1 Hz gives 4 observations, as in the paper's snapshot.
    """
    duration = t_end - t_start
    m = math.floor(duration * rate_hz + 1e-9)
    if m <= 0 or duration <= 0:
        return np.empty(0), np.empty((0, 2))
    ts = t_start + np.arange(1, m + 1) / rate_hz
    u = (ts - t_start) / duration
    pts = start[None, :] + u[:, None] * (end - start)[None, :]
    return ts, pts


class Segment(NamedTuple):
    """A straight leg: from ``start`` at time ``t0`` to ``end`` at ``t1`` (``t1 >= t0``).

    A tuple, so ``t0, t1, a, b = segment`` works where legs were plain tuples.
    """

    t0: float
    t1: float
    start: np.ndarray
    end: np.ndarray

    @classmethod
    def of(cls, t0: float, t1: float, start: Any, end: Any) -> Segment:
        """A segment from plain values (lists, tuples or arrays)."""
        return cls(
            float(t0), float(t1), np.asarray(start, dtype=float), np.asarray(end, dtype=float)
        )

    @property
    def length(self) -> float:
        """``|end - start|``, m."""
        return float(np.linalg.norm(self.end - self.start))

    def position_at(self, t: float) -> np.ndarray:
        """Where the robot is at ``t``: ``start`` before ``t0``, ``end`` from ``t1`` on (and for a
        zero-duration leg), in between on the straight line (a new array)."""
        t0, t1, a, b = self
        if t >= t1 or t1 <= t0:
            return b.copy()
        if t < t0:
            return a.copy()
        return a + (b - a) * ((t - t0) / (t1 - t0))

    def truncate(self, t: float) -> Segment:
        """The part driven by ``t`` (clamped to ``[t0, t1]``): ends there, at the point reached."""
        tc = min(max(t, self.t0), self.t1)
        return Segment(self.t0, tc, self.start, self.position_at(tc))

    def length_until(self, t: float) -> float:
        """Distance driven along this leg by time ``t`` (proportional to the time driven)."""
        t0, t1, _a, _b = self
        if t <= t0:
            return 0.0
        full = self.length
        if t1 <= t or t1 <= t0:
            return full
        return full * (t - t0) / (t1 - t0)

    def samples(self, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
        """Sample times and positions along the leg (see :func:`leg_samples`)."""
        return leg_samples(self.start, self.end, self.t0, self.t1, rate_hz)


class Track:
    """A robot's legs in time order (each leg starts no earlier than the one before).

    Args:
        legs: initial legs, as :class:`Segment` or ``(t0, t1, start, end)`` tuples.
    """

    __slots__ = ("_starts", "legs")

    def __init__(self, legs: Iterable[Segment | tuple] = ()) -> None:
        self.legs: list[Segment] = []
        self._starts: list[float] = []
        for leg in legs:
            self.append(leg)

    def __len__(self) -> int:
        return len(self.legs)

    def __iter__(self) -> Iterator[Segment]:
        return iter(self.legs)

    def __getitem__(self, i: int) -> Segment:
        return self.legs[i]

    def __repr__(self) -> str:
        return f"Track({len(self.legs)} legs)"

    def append(self, leg: Segment | tuple) -> Segment:
        """Add the next leg; returns it as a :class:`Segment`.

        Raises:
            ValueError: it ends before it starts, or starts before the previous leg.
        """
        seg = leg if isinstance(leg, Segment) else Segment.of(*leg)
        if seg.t1 < seg.t0:
            raise ValueError(f"a leg must end at or after its start (got {seg.t0} -> {seg.t1})")
        if self._starts and seg.t0 < self._starts[-1]:
            raise ValueError(
                f"legs must come in time order (a leg at t0={seg.t0} after one at "
                f"t0={self._starts[-1]})"
            )
        self.legs.append(seg)
        self._starts.append(seg.t0)
        return seg

    @property
    def last(self) -> Segment | None:
        return self.legs[-1] if self.legs else None

    def position_at(self, t: float, before: Any = None) -> np.ndarray:
        """Where the robot is at ``t``: on the last leg started by ``t``; holding the last point
        reached between legs; before the first leg, ``before`` (default: the first leg's start).

        Raises:
            ValueError: the track is empty and no ``before`` is given.
        """
        i = bisect.bisect_right(self._starts, t) - 1
        if i < 0:
            if before is not None:
                return np.array(before, dtype=float)
            if not self.legs:
                raise ValueError("position_at needs at least one leg (got none)")
            return self.legs[0].start.copy()
        return self.legs[i].position_at(t)

    def positions_at(self, ts: np.ndarray, before: Any = None) -> np.ndarray:
        """:meth:`position_at` for many times at once, shape (len(ts), 2): the same values
        (the same arithmetic, element by element)."""
        ts = np.asarray(ts, dtype=np.float64).reshape(-1)
        out = np.empty((len(ts), 2))
        idx = np.searchsorted(np.asarray(self._starts, dtype=np.float64), ts, side="right") - 1
        early = idx < 0
        if early.any():
            out[early] = self.position_at(-math.inf, before)
        used = np.unique(idx[~early])
        if used.size:
            legs = [self.legs[i] for i in used.tolist()]
            pos = np.searchsorted(used, idx[~early])
            t0 = np.array([leg.t0 for leg in legs])[pos]
            t1 = np.array([leg.t1 for leg in legs])[pos]
            a = np.array([leg.start for leg in legs]).reshape(-1, 2)[pos]
            b = np.array([leg.end for leg in legs]).reshape(-1, 2)[pos]
            t = ts[~early]
            with np.errstate(divide="ignore", invalid="ignore"):
                mid = a + (b - a) * ((t - t0) / (t1 - t0))[:, None]
            at_end = (t >= t1) | (t1 <= t0)
            mid[at_end] = b[at_end]
            at_start = ~at_end & (t < t0)
            mid[at_start] = a[at_start]
            out[~early] = mid
        return out

    def truncate_last(self, t: float) -> Segment:
        """End the last leg at ``t`` (a crash, the mission's end); returns the shortened leg.

        Raises:
            ValueError: the track is empty.
        """
        if not self.legs:
            raise ValueError("truncate_last needs at least one leg (got none)")
        self.legs[-1] = self.legs[-1].truncate(t)
        return self.legs[-1]

    def until(self, t: float) -> list[Segment]:
        """The legs as driven by ``t``: legs started at or after ``t`` are dropped and the one
        under way ends at ``t``; legs finished by then are the same objects."""
        out: list[Segment] = []
        for seg in self.legs:
            if seg.t0 >= t:
                break
            out.append(seg.truncate(t) if seg.t1 > t and seg.t1 > seg.t0 else seg)
        return out

    def length(self, until: float = math.inf) -> float:
        """Distance driven by time ``until`` along every leg, m."""
        total = 0.0
        for seg in self.legs:
            if seg.t0 >= until:
                break
            total += seg.length_until(until)
        return total
