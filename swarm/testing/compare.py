"""Whole-result comparison: two seeded missions must give the same result, field for field,
and the same data files (``--out``) line for line.

Pure and cheap to import (the result module, with numpy, loads on first call).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

__all__ = ["RUN_DATA_FILES", "assert_same_result", "assert_same_run", "result_diff", "run_diff"]

RUN_DATA_FILES = (
    "result.json",
    "scenario.toml",
    "legs.csv",
    "messages.csv",
    "decisions.csv",
    "snapshots.json",
    "knowledge.npz",
)
"""The files of a mission folder :func:`run_diff` compares: everything a mission computed.
The figures (``snapshot*.png``, ``mission.gif``) are drawn from these and are left out."""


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


def _run_folder(path: str | Path) -> Path:
    folder = Path(path)
    if not (folder / "result.json").is_file():
        raise ValueError(f"{folder}: not a mission folder (no result.json; see 'swarm run --out')")
    return folder


def _text_diff(name: str, a: Path, b: Path, limit: int) -> list[str]:
    """Line by line: the first ``limit`` differing lines (1-based numbers, as an editor's),
    then how many lines differ in all."""
    la, lb = a.read_text().splitlines(), b.read_text().splitlines()
    if la == lb:
        return []
    rows = [
        i for i in range(max(len(la), len(lb))) if i >= len(la) or i >= len(lb) or la[i] != lb[i]
    ]
    out = []
    for i in rows[:limit]:
        x = la[i] if i < len(la) else "<no line>"
        y = lb[i] if i < len(lb) else "<no line>"
        out.append(f"{name} line {i + 1}: {x!r} != {y!r}")
    tail = f"{name}: {len(rows)} of {max(len(la), len(lb))} lines differ"
    if len(la) != len(lb):
        tail += f" (lengths {len(la)} and {len(lb)})"
    return [*out, tail]


def _json_diff(name: str, a: Path, b: Path, limit: int) -> list[str]:
    found: list[tuple[str, Any, Any]] = []
    _walk(json.loads(a.read_text()), json.loads(b.read_text()), "", found)
    lines = [
        f"{name}: {p or 'the whole file'}: lengths {len(x)} and {len(y)}"
        if isinstance(x, list) and isinstance(y, list)
        else f"{name}: {_line(p, x, y)}"
        for p, x, y in found
    ]
    return lines[:limit] + ([f"{name}: {len(lines)} values differ"] if len(lines) > limit else [])


def _arrays_diff(name: str, a: Path, b: Path) -> list[str]:
    """Array by array, exactly (NaN equals NaN: the unmapped cells of a knowledge map)."""
    import numpy as np

    with np.load(a, allow_pickle=False) as za, np.load(b, allow_pickle=False) as zb:
        out = [f"{name}: array {k!r} only in {'a' if k in za else 'b'}"
               for k in sorted(set(za.files) ^ set(zb.files))]  # fmt: skip
        for k in sorted(set(za.files) & set(zb.files)):
            x, y = za[k], zb[k]
            if x.shape != y.shape or x.dtype != y.dtype:
                out.append(f"{name}: {k!r} is {x.dtype}{list(x.shape)} != {y.dtype}{list(y.shape)}")
                continue
            kind = x.dtype.kind
            same = np.array_equal(x, y, equal_nan=kind in "fc")
            if not same:
                bad = ~((x == y) | (np.isnan(x) & np.isnan(y))) if kind in "fc" else x != y
                text = f"{name}: {k!r} differs in {int(np.sum(bad))} of {x.size} values"
                if kind in "fc":
                    gap = np.abs(x[bad] - y[bad])
                    text += f" (largest |b - a| = {float(np.nanmax(gap)) if gap.size else 0.0!r})"
                out.append(text)
    return out


def run_diff(
    a: str | Path, b: str | Path, *, ignore: Iterable[str] = (), limit: int = 5
) -> list[str]:
    """The differences between two mission folders (``swarm run --out``), one line each.

    ``result.json`` is compared as :func:`result_diff` does (wall-time and run-identity fields
    aside); the tables (``legs.csv``, ``messages.csv``, ``decisions.csv``) and
    ``scenario.toml`` line by line, exactly; ``snapshots.json`` value by value;
    ``knowledge.npz`` array by array, exactly. A file the mission did not write in either
    folder is skipped; one in only one folder is a difference. The figures are not compared
    (they are drawn from these files). The result alone can agree while the trace does not:
    a mission whose robots all crash before deciding has the same counts whichever robot went
    first; its ``legs.csv`` and ``messages.csv`` show the order.

    Args:
        a, b: the two folders.
        ignore: result fields (or dotted paths) to leave out, as :func:`result_diff`'s.
        limit: at most this many lines per file, then a count of all that differ.

    Returns:
        ``"file: ..."`` lines, in the order of :data:`RUN_DATA_FILES`; empty when the two
        missions computed the same.

    Raises:
        ValueError: a folder holds no ``result.json``; an ``ignore`` name is in neither result.
    """
    fa, fb = _run_folder(a), _run_folder(b)
    out: list[str] = []
    for name in RUN_DATA_FILES:
        pa, pb = fa / name, fb / name
        if not pa.exists() and not pb.exists():
            continue
        if pa.exists() != pb.exists():
            out.append(
                f"{name}: only in {'a' if pa.exists() else 'b'} ({pa if pa.exists() else pb})"
            )
        elif name == "result.json":
            got = result_diff(json.loads(pa.read_text()), json.loads(pb.read_text()), ignore=ignore)
            out += [f"result.json: {line}" for line in got]
        elif name.endswith(".json"):
            out += _json_diff(name, pa, pb, limit)
        elif name.endswith(".npz"):
            out += _arrays_diff(name, pa, pb)
        else:
            out += _text_diff(name, pa, pb, limit)
    return out


def assert_same_run(a: str | Path, b: str | Path, *, ignore: Iterable[str] = ()) -> None:
    """Assert that two mission folders hold the same mission: result, traces, maps.

    Raises:
        AssertionError: they differ; the message lists what differs (:func:`run_diff`).
        ValueError: as :func:`run_diff`.
    """
    __tracebackhide__ = True
    lines = run_diff(a, b, ignore=ignore)
    if lines:
        head = f"the missions in {a} and {b} differ ({len(lines)} line(s), a != b):"
        raise AssertionError("\n  ".join([head, *lines]))
