"""Stand-ins for ``swarm.sweep.run_one`` that spawned pool workers can import (tests only)."""

from __future__ import annotations

import os
import time

from swarm.sweep.grid import RunSpec
from swarm.sweep.table import spec_cells

CRASHING_SEED = 3


def crash_on_one_seed(run: dict, timeout_s: float) -> dict[str, str]:
    """A row for every run, except that the run with ``CRASHING_SEED`` kills its worker."""
    spec = RunSpec.model_validate(run)
    if spec.seed == CRASHING_SEED:
        time.sleep(0.2)  # let the other worker be mid-mission when this one dies
        os._exit(1)
    time.sleep(0.3)
    return {**spec_cells(spec), "status": "ok"}


STUCK_SEED = 2


def stuck_on_one_seed(run: dict, timeout_s: float) -> dict[str, str]:
    """A row for every run, except that the run with ``STUCK_SEED`` never returns."""
    spec = RunSpec.model_validate(run)
    time.sleep(600.0 if spec.seed == STUCK_SEED else 0.2)
    return {**spec_cells(spec), "status": "ok"}


def half_a_second(run: dict, timeout_s: float) -> dict[str, str]:
    """A row for every run, after 0.5 s of wall time."""
    time.sleep(0.5)
    return {**spec_cells(RunSpec.model_validate(run)), "status": "ok"}
