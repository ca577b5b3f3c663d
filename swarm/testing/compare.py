"""Whole-result comparison: two seeded missions must give the same result, field for field.

Pure and cheap to import (the result module, with numpy, loads on first call).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

__all__ = ["assert_same_result", "result_diff"]


class _Missing:
    def __repr__(self) -> str:
        return "<missing>"


MISSING = _Missing()
"""Stands for a field one result has and the other does not."""


def _comparable(result: Any) -> dict[str, Any]:
    """A result as JSON-like data without the fields that vary between runs."""
    from swarm.mission.result import VARYING_FIELDS, MissionResult

    if isinstance(result, MissionResult):
        data = result.model_dump(mode="json")
    elif isinstance(result, Mapping):
        data = dict(result)
    else:
        raise TypeError(f"a result must be a MissionResult or a dict (got {type(result).__name__})")
    return {k: _plain(v) for k, v in data.items() if k not in VARYING_FIELDS}


def _plain(value: Any) -> Any:
    """Tuples as lists (a MissionResult holds tuples, its JSON lists), recursively."""
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, bool) or isinstance(b, bool):
        return type(a) is type(b) and a == b
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def _walk(a: Any, b: Any, path: str, out: list[tuple[str, Any, Any]]) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b), key=str):
            sub = f"{path}.{k}" if path else str(k)
            _walk(a.get(k, MISSING), b.get(k, MISSING), sub, out)
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _walk(x, y, f"{path}[{i}]", out)
    elif not _same(a, b):
        out.append((path, a, b))


def _ignored(path: str, ignore: Iterable[str]) -> bool:
    return any(path == i or path.startswith((f"{i}.", f"{i}[")) for i in ignore)


def _line(path: str, a: Any, b: Any) -> str:
    # repr: floats in full (the shortest text that reads back as the same float)
    text = f"{path}: {a!r} != {b!r}"
    if isinstance(a, float) and isinstance(b, float) and math.isfinite(a - b):
        text += f"  (b - a = {b - a!r})"
    elif isinstance(a, list) and isinstance(b, list):
        text += f"  (lengths {len(a)} and {len(b)})"
    return text


def result_diff(a: Any, b: Any, *, ignore: Iterable[str] = ()) -> list[str]:
    """The differences between two mission results, one line per differing field.

    Wall-time and run-identity fields (``swarm.mission.VARYING_FIELDS``) are left out, as
    :meth:`MissionResult.comparable` does. Dicts and equal-length lists are compared element by
    element (``distance_per_robot_m[3]``, ``dropped_by_cause.loss``); ``NaN`` equals ``NaN``.

    Args:
        a, b: :class:`~swarm.mission.MissionResult` objects or their JSON dicts (``--json``,
            ``result.json``); the two may be of either kind.
        ignore: more fields to leave out, top-level names or dotted paths
            (``"mapping_rmse"``, ``"dropped_by_cause.loss"``).

    Returns:
        ``"field: value_a != value_b"`` lines, shortest first (then by name); empty when the
        results are the same.

    Raises:
        TypeError: a result is neither a MissionResult nor a dict.
        ValueError: an ``ignore`` name is in neither result (a typo would ignore nothing).
    """
    ignore = [str(i) for i in ([ignore] if isinstance(ignore, str) else ignore)]
    da, db = _comparable(a), _comparable(b)
    from swarm.mission.result import VARYING_FIELDS

    fields = set(da) | set(db) | VARYING_FIELDS
    unknown = [i for i in ignore if i.split(".", 1)[0].split("[", 1)[0] not in fields]
    if unknown:
        raise ValueError(f"ignore: no field {unknown[0]!r} in either result")
    found: list[tuple[str, Any, Any]] = []
    _walk(da, db, "", found)
    lines = [_line(p, x, y) for p, x, y in found if not _ignored(p, ignore)]
    return sorted(lines, key=lambda s: (len(s), s))


def assert_same_result(a: Any, b: Any, *, ignore: Iterable[str] = ()) -> None:
    """Assert that two mission results are the same, wall-time and run-identity fields aside.

    Args:
        a, b: :class:`~swarm.mission.MissionResult` objects or their JSON dicts.
        ignore: more fields (or dotted paths) to leave out.

    Raises:
        AssertionError: they differ; the message lists every differing field with both
            values (floats in full), shortest first.
        TypeError, ValueError: as :func:`result_diff`.
    """
    __tracebackhide__ = True  # pytest shows the caller's line
    lines = result_diff(a, b, ignore=ignore)
    if lines:
        head = f"the results differ in {len(lines)} field(s) (a != b):"
        raise AssertionError("\n  ".join([head, *lines]))
