"""Sweeps: grids of missions (``grid``: pure expansion), their execution (``execute``: the local
pool; ``cluster`` and ``jobqueue``: Dask, imported only when asked for, as Dask is an optional
extra), the append-only results table (``table``) and the paper's predefined studies
(``studies``)."""

from swarm.sweep.execute import LocalPool, SweepExecutor, SweepSummary, run_one, run_sweep
from swarm.sweep.grid import RunSpec, Sweep, SweepGrid, expand, load_sweep_file, run_key
from swarm.sweep.studies import STUDIES, study
from swarm.sweep.table import RESULTS_CSV, SWEEP_JSON, load_results, read_meta

__all__ = [
    "RESULTS_CSV",
    "STUDIES",
    "SWEEP_JSON",
    "LocalPool",
    "RunSpec",
    "Sweep",
    "SweepExecutor",
    "SweepGrid",
    "SweepSummary",
    "expand",
    "load_results",
    "load_sweep_file",
    "read_meta",
    "run_key",
    "run_one",
    "run_sweep",
    "study",
]
