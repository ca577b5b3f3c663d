"""One BLAS thread per process: the single place that pins it.

Parallelism belongs to robots and processes, not to BLAS: with two threads, numpy's and scipy's
OpenBLAS pools fight over two cores and a Bayes-Swarm decision gets ~30x slower
(``notes/gp-performance.md``); and a seeded result must not depend on the machine's thread
settings. :func:`pin_one_blas_thread` limits this process's pools now and sets the environment
variables that processes spawned from it read before their numpy loads.
"""

from __future__ import annotations

import os

from threadpoolctl import threadpool_limits

__all__ = ["BLAS_ENV", "pin_one_blas_thread"]

BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
"""Environment variables the BLAS/OpenMP runtimes read at start-up."""


def pin_one_blas_thread() -> None:
    """Limit BLAS and OpenMP to one thread in this process and in processes it spawns.

    Idempotent and not undone: every robot of a process shares the limit, and an outer context
    may have restored an earlier one, so each caller applies it again. A variable the user set
    explicitly is left alone for children.
    """
    for var in BLAS_ENV:
        os.environ.setdefault(var, "1")
    threadpool_limits(1)
