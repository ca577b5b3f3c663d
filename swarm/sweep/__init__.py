"""Sweeps: grids of missions (``grid``: pure expansion), their execution (``execute``: the local
pool; ``cluster`` and ``jobqueue``: Dask, imported only when asked for, as Dask is an optional
extra), the append-only results table (``table``) and the paper's predefined studies
(``studies``)."""

from __future__ import annotations

from transport.lazy import lazy_exports as _lazy_exports

_EXPORTS: dict[str, str] = {
    "RESULTS_CSV": "swarm.sweep.table",
    "STUDIES": "swarm.sweep.studies",
    "SWEEP_JSON": "swarm.sweep.table",
    "LocalPool": "swarm.sweep.execute",
    "RunSpec": "swarm.sweep.grid",
    "Sweep": "swarm.sweep.grid",
    "SweepExecutor": "swarm.sweep.execute",
    "SweepGrid": "swarm.sweep.grid",
    "SweepSummary": "swarm.sweep.execute",
    "expand": "swarm.sweep.grid",
    "load_results": "swarm.sweep.table",
    "load_sweep_file": "swarm.sweep.grid",
    "read_meta": "swarm.sweep.table",
    "run_key": "swarm.sweep.grid",
    "run_one": "swarm.sweep.execute",
    "run_sweep": "swarm.sweep.execute",
    "study": "swarm.sweep.studies",
}

__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = _lazy_exports(__name__, _EXPORTS, globals())
