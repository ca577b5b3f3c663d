"""Read a Rerun recording back with Rerun's own API (``rerun.chunk.RrdReader``), for tests."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

TIMELINE = "mission_time"


def read_rrd(path: Path) -> dict[str, list[tuple[float | None, dict[str, Any]]]]:
    """Every row of the recording's data store, by entity path (without the leading ``/``):
    ``(mission time in s or None for static rows, {component: value})``, in time order."""
    import pyarrow as pa
    import rerun.chunk as rc

    out: dict[str, list[tuple[float | None, dict[str, Any]]]] = defaultdict(list)
    for chunk in rc.RrdReader(str(path)).stream().to_chunks():
        entity = chunk.entity_path.lstrip("/")
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if n != "rerun.controls.RowId"]
        cols = {
            n: (
                batch.column(n).cast(pa.int64()).to_pylist()  # durations, ns
                if pa.types.is_duration(batch.column(n).type)
                else batch.column(n).to_pylist()
            )
            for n in names
        }
        for k in range(chunk.num_rows):
            t = cols[TIMELINE][k] / 1e9 if TIMELINE in cols else None
            row = {n: v[k] for n, v in cols.items() if n != TIMELINE}
            out[entity].append((t, row))
    order = lambda r: -1.0 if r[0] is None else r[0]  # noqa: E731
    return {e: sorted(rows, key=order) for e, rows in out.items()}


def blueprint_count(path: Path) -> int:
    """How many blueprints the file carries."""
    import rerun.chunk as rc

    return len(rc.RrdReader(str(path)).blueprints())
