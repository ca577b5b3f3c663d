"""Argument types for the CLI: parse a number and check its range, with one error message form.

``argparse`` turns an ``ArgumentTypeError`` into ``error: swarm run: argument --alpha: must be a
number in [0, 1] (got '3')``.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import Any

from swarm.errors import UsageError

__all__ = [
    "ALPHA",
    "FRACTION",
    "ID_RANGE",
    "NONNEG_INT",
    "POSITIVE_FLOAT",
    "POSITIVE_INT",
    "TIMEOUT_S",
    "TIMES",
    "number",
    "parse_params",
]


def number(
    kind: type[int] | type[float],
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    expected: str,
) -> Callable[[str], int | float]:
    """A parser of ``kind`` values within ``[low, high]`` (``(low, ...`` if ``low_open``).

    Args:
        kind: ``int`` or ``float``; floats must be finite.
        low, high: bounds (None: unbounded).
        low_open: exclude ``low`` itself.
        expected: what the error says, e.g. ``"an integer >= 1"``.
    """

    def parse(text: str) -> int | float:
        try:
            value = kind(text)
        except ValueError:
            value = None
        ok = value is not None and (kind is int or math.isfinite(value))
        if ok and low is not None:
            ok = value > low if low_open else value >= low
        if ok and high is not None:
            ok = value <= high
        if not ok:
            raise argparse.ArgumentTypeError(f"must be {expected} (got {text!r})")
        return value

    parse.__name__ = f"{kind.__name__}_in_range"
    return parse


POSITIVE_INT = number(int, low=1, expected="an integer >= 1")
NONNEG_INT = number(int, low=0, expected="an integer >= 0")
FRACTION = number(float, low=0.0, high=1.0, expected="a number in [0, 1]")
POSITIVE_FLOAT = number(float, low=0.0, low_open=True, expected="a finite number > 0")
TIMEOUT_S = number(float, low=0.0, low_open=True, high=1e7, expected="seconds in (0, 1e7]")
"""A wall-time limit: bounded so that waits and timers never overflow (10^7 s is 115 days)."""
NONNEG_FLOAT = number(float, low=0.0, expected="a finite number >= 0")


def alpha(text: str) -> float | str:
    """Bayes-Swarm's exploitation weight: a number in [0, 1], or ``auto`` (the adaptive α)."""
    if text.strip().lower() == "auto":
        return "auto"
    try:
        return FRACTION(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"must be a number in [0, 1] or 'auto' (got {text!r})"
        ) from None


ALPHA = alpha


def times(text: str) -> tuple[float, ...]:
    """``4,14,24`` -> (4.0, 14.0, 24.0): comma-separated finite times >= 0, sorted, unique."""
    parts = [p.strip() for p in text.split(",")]
    if not all(parts):
        raise argparse.ArgumentTypeError(f"must be comma-separated times in s (got {text!r})")
    return tuple(sorted({float(NONNEG_FLOAT(p)) for p in parts}))


TIMES = times


def id_range(text: str) -> list[int]:
    """``0-9`` or ``0,2,5-7`` -> sorted unique robot ids."""
    out: list[int] = []
    try:
        for part in text.split(","):
            lo, _, hi = part.partition("-")
            a, b = int(lo), int(hi) if hi else int(lo)
            if a < 0 or b < a or b - a > 1_000_000:
                raise ValueError
            out.extend(range(a, b + 1))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"must be robot ids like 0-9 or 0,2,5-7 (got {text!r})"
        ) from None
    return sorted(set(out))


ID_RANGE = id_range


def parse_params(items: list[str], flag: str = "--param") -> dict[str, Any]:
    """``["refit_every=2", "exact=true"]`` -> ``{"refit_every": 2, "exact": True}``.

    Values are read as an int, else a float, else ``true``/``false``, else kept as a string.

    Raises:
        UsageError: an item is not ``KEY=VALUE``.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise UsageError(f"{flag} must be KEY=VALUE (got {item!r})")
        value: Any = text
        for conv in (int, float):
            try:
                value = conv(text)
                break
            except ValueError:
                continue
        if text.lower() in ("true", "false"):
            value = text.lower() == "true"
        out[key] = value
    return out
