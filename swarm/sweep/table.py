"""The table a sweep writes: ``DIR/results.csv`` (one row per mission) and ``DIR/sweep.json``.

The columns (:data:`COLUMNS`) are a stable contract: the run's parameters as given
(:data:`SPEC_COLUMNS`) followed by the fields of :class:`swarm.results.MissionResult`
(:data:`RESULT_COLUMNS`); new ones are only ever appended. A row is one line (cells never hold
a newline), so a kill can only tear the last line, which :func:`repair_csv` cuts off.
"""

from __future__ import annotations

import csv
import io
import json
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from swarm.sweep.grid import RunSpec, SweepError

__all__ = [
    "COLUMNS",
    "RESULTS_CSV",
    "RESULT_COLUMNS",
    "SPEC_COLUMNS",
    "SWEEP_JSON",
    "ResultsWriter",
    "cell",
    "drop_rows",
    "load_results",
    "read_meta",
    "repair_csv",
    "spec_cells",
    "write_meta",
]

log = logging.getLogger(__name__)

RESULTS_CSV = "results.csv"
SWEEP_JSON = "sweep.json"


SPEC_COLUMNS = (
    "run_key",
    "status",
    "error",
    "spec_seed",
    "spec_scenario",
    "spec_policy",
    "spec_alpha",
    "spec_robots",
    "spec_faults",
    "spec_t_max_s",
    "spec_params",
    "row_wall_s",
)
"""The run's identity and parameters as given (empty = the scenario's default)."""

RESULT_COLUMNS = (
    "scenario",
    "policy",
    "robots",
    "alpha",
    "seed",
    "clock",
    "processes",
    "success",
    "reason",
    "completion_time_s",
    "found_by",
    "t_end_s",
    "t_max_s",
    "source",
    "mapping_rmse",
    "mapping_rmse_per_robot",
    "decisions_per_robot",
    "decisions",
    "distance_m",
    "distance_per_robot_m",
    "messages_sent",
    "messages_received",
    "messages_delivered",
    "messages_dropped",
    "dropped_by_cause",
    "messages_malformed",
    "bytes_sent",
    "observations_sent",
    "bytes_per_observation",
    "bytes_per_observation_codec",
    "aoi_mean_s",
    "aoi_max_s",
    "lost_robots",
    "faults",
    "clock_events",
    "decision_ms_p50",
    "decision_ms_p95",
    "events_per_s",
    "startup_s",
    "wall_time_s",
    "version",
    "knowledge_gain_mean",
    "run_id",
    "endpoints",
    "placement",
    "provenance",
    "outages",
    "bound_s",
    "noise_std",
)
"""The fields of :class:`swarm.mission.MissionResult`, in its order (empty in a failed row),
but for ``status``: a mission that ran but aborted is a row of status ``aborted``."""

COLUMNS: tuple[str, ...] = SPEC_COLUMNS + RESULT_COLUMNS
"""The header of ``results.csv``. Append new columns at the end only; a test pins the order."""

_STRING_COLUMNS = frozenset(
    {"run_key", "status", "error", "spec_scenario", "spec_policy"}
    | {"scenario", "policy", "clock", "reason", "version", "run_id", "placement"}
)
_JSON_COLUMNS = frozenset(
    {"spec_faults", "spec_params", "source", "mapping_rmse_per_robot", "decisions"}
    | {"distance_per_robot_m", "dropped_by_cause", "lost_robots", "faults", "endpoints"}
    | {"provenance", "outages"}
)


# -- cells -----------------------------------------------------------------------------------


def cell(v: Any) -> str:
    """One CSV cell: "" for None, JSON for lists and dicts, never a newline."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, list | tuple | dict):
        return json.dumps(v, separators=(",", ":"), sort_keys=isinstance(v, dict))
    return " ".join(str(v).split("\n")).replace("\r", " ")


_ALPHA_COLUMNS = frozenset({"alpha", "spec_alpha"})
"""A number, or the string ``auto`` (Bayes-Swarm's adaptive α), which stays a string."""


def _decode(column: str, text: str) -> Any:
    if text == "":
        return None
    if column in _STRING_COLUMNS:
        return text
    if column in _ALPHA_COLUMNS:
        try:
            return float(text)
        except ValueError:
            return text
    if column in _JSON_COLUMNS:
        return json.loads(text)
    if text in ("true", "false"):
        return text == "true"
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def spec_cells(run: RunSpec) -> dict[str, str]:
    """The ``spec_*`` cells of a run (its parameters as given)."""
    return {
        "run_key": run.run_key,
        "spec_seed": cell(run.seed),
        "spec_scenario": run.scenario,
        "spec_policy": run.policy,
        "spec_alpha": cell(run.alpha),
        "spec_robots": cell(run.robots),
        "spec_faults": cell(list(run.faults)),
        "spec_t_max_s": cell(run.t_max_s),
        "spec_params": cell(dict(run.params)),
    }


# -- the CSV ---------------------------------------------------------------------------------


def repair_csv(path: Path) -> dict[str, str]:
    """Make ``results.csv`` safe to append to and return ``{run_key: status}`` of its rows.

    A kill can leave a trailing partial line; it is cut off (the mission is run again). Rows are
    one line each (cells never hold a newline), so only the last line can be partial.

    A table written by an earlier version, whose header is a prefix of :data:`COLUMNS` (columns
    are only ever appended), is upgraded in place: the new header, and empty cells for the new
    columns of its rows.

    Raises:
        SweepError: the header is neither :data:`COLUMNS` nor a prefix of it, or a complete row
            is malformed.
    """
    if not path.exists():
        return {}
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        keep = data.rfind(b"\n") + 1
        log.warning("%s: cutting a partial last line (%d bytes)", path, len(data) - keep)
        with path.open("r+b") as f:
            f.truncate(keep)
        data = data[:keep]
    if not data:
        return {}
    reader = csv.reader(io.StringIO(data.decode("utf-8"), newline=""))
    header = next(reader)
    if len(header) < len(COLUMNS) and tuple(header) == COLUMNS[: len(header)]:
        _upgrade(path, len(COLUMNS) - len(header))
        return repair_csv(path)
    if tuple(header) != COLUMNS:
        raise SweepError(
            f"{path} has other columns than this version writes; start a new --out directory"
        )
    done: dict[str, str] = {}
    for n, row in enumerate(reader, start=2):
        if len(row) != len(COLUMNS):
            raise SweepError(f"{path}:{n}: {len(row)} cells, expected {len(COLUMNS)}")
        done[row[0]] = row[1]
    return done


def _upgrade(path: Path, extra: int) -> None:
    """Rewrite an older table with the current header and ``extra`` empty cells per row."""
    with path.open(newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    log.warning("%s: adding %d columns of this version (left empty in old rows)", path, extra)
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(COLUMNS)
        w.writerows(row + [""] * extra for row in rows[1:] if row)
    tmp.replace(path)


class ResultsWriter:
    """Appends rows to ``results.csv``, header once, flushed after every row."""

    def __init__(self, path: Path) -> None:
        self.path = path
        new = not path.exists() or path.stat().st_size == 0
        self._f = path.open("a", newline="", encoding="utf-8")
        self._w = csv.writer(self._f, lineterminator="\n")
        if new:
            self._w.writerow(COLUMNS)
            self._f.flush()

    def write(self, row: Mapping[str, str]) -> None:
        self._w.writerow([row.get(c, "") for c in COLUMNS])
        self._f.flush()

    def close(self) -> None:
        self._f.close()


def drop_rows(path: Path, keys: set[str]) -> None:
    """Rewrite the CSV without the rows of ``keys`` (for ``--retry-failed``), atomically."""
    with path.open(newline="", encoding="utf-8") as f:
        rows = [r for r in csv.reader(f) if r and r[0] not in keys]
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="", encoding="utf-8") as f:
        csv.writer(f, lineterminator="\n").writerows(rows)
    tmp.replace(path)


def load_results(path: str | Path) -> list[dict[str, Any]]:
    """Read a sweep's ``results.csv`` (or the directory holding it) into typed rows.

    Numbers become int/float, ``true``/``false`` bool, JSON cells lists/dicts, empty cells None.
    A trailing partial line is ignored.
    """
    p = Path(path)
    if p.is_dir():
        p = p / RESULTS_CSV
    if not p.is_file():
        raise SweepError(f"no {RESULTS_CSV} in {p.parent} (run 'swarm sweep --out DIR' first)")
    text = p.read_text(encoding="utf-8")
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    reader = csv.reader(io.StringIO(text, newline=""))
    header = next(reader, None)
    if header is None:
        return []
    return [
        {c: _decode(c, v) for c, v in zip(header, row, strict=True)}
        for row in reader
        if len(row) == len(header)
    ]


# -- sweep.json ------------------------------------------------------------------------------


def read_meta(out_dir: Path) -> dict[str, Any] | None:
    """``DIR/sweep.json`` as a dict, or None."""
    p = Path(out_dir) / SWEEP_JSON
    if not p.is_file():
        return None
    return json.loads(p.read_text())


def write_meta(out_dir: Path, meta: dict[str, Any]) -> None:
    tmp = out_dir / (SWEEP_JSON + ".tmp")
    tmp.write_text(json.dumps(meta, indent=2) + "\n")
    tmp.replace(out_dir / SWEEP_JSON)
