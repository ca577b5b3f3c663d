"""``swarm sweep``: run a grid of missions in parallel, one CSV row per mission, resumable.

The grid and its expansion are pure (:mod:`swarm.sweep.grid`), the table's format is
:mod:`swarm.sweep.table`, the command line :mod:`swarm.cli.sweep`; this module executes the run
specs:

- missions run through an executor (:class:`SweepExecutor`): by default :class:`LocalPool`,
  ``jobs`` worker processes (``spawn``, one BLAS thread each), or this process with ``jobs=0``;
  :class:`swarm.sweep.cluster.DaskExecutor` runs them on a Dask cluster instead. Whatever the
  executor, this process is the only writer of the CSV and of ``sweep.json``;
- each finished mission is appended to ``DIR/results.csv`` at once (header once, columns
  :data:`swarm.sweep_table.COLUMNS`, one line per row); a mission that raises becomes a
  ``failed`` row with its error and the sweep goes on;
- a sweep started again on the same ``DIR`` runs only the run keys not yet in the CSV; a trailing
  partial line left by a kill is cut off first; a lock file keeps two sweeps from writing one CSV;
- ``DIR/sweep.json`` holds the sweep definition and one entry per session (wall time, jobs, the
  executor and the workers that ran missions).

Nothing happens at import: the start method is chosen per pool (``mp_context``), never globally.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import logging
import multiprocessing
import os
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol

from swarm.sweep.grid import RunSpec, Sweep, SweepError, expand
from swarm.sweep.table import (
    RESULTS_CSV,
    ResultsWriter,
    cell,
    drop_rows,
    read_meta,
    repair_csv,
    spec_cells,
    write_meta,
)

__all__ = [
    "LocalPool",
    "MissionTimeout",
    "SweepExecutor",
    "SweepSummary",
    "mission_spec_for",
    "run_one",
    "run_sweep",
]

log = logging.getLogger(__name__)


LOCK_FILE = ".sweep.lock"
WATCHDOG_GRACE_S = 120.0
"""The pool's workers are killed when no mission has finished for ``timeout + this``."""

# -- one mission (runs in a worker) ----------------------------------------------------------


def mission_spec_for(run: RunSpec, scenario: Mapping[str, Any] | None = None):
    """The :class:`swarm.mission.MissionSpec` of a run: scenario + overrides + faults.

    Args:
        run: the run spec.
        scenario: the run's scenario as content (``Scenario.model_dump(mode="json")``), used
            instead of loading ``run.scenario`` (a path that exists only on the sweep's driver).

    Raises:
        ScenarioError, ConfigError, PolicyError: a bad scenario, fault or policy parameter.
    """
    from scenarios import load_scenario
    from scenarios.schema import Scenario
    from swarm.mission.spec import build_mission_spec

    chosen: Any = run.scenario if scenario is None else Scenario.model_validate(scenario)
    if run.noise_std is not None:  # a study factor: field.noise_std of the named scenario
        base = load_scenario(chosen) if isinstance(chosen, str) else chosen
        chosen = base.with_overrides(noise_std=run.noise_std)
    return build_mission_spec(
        chosen,
        robots=run.robots,
        alpha=run.alpha,
        policy=run.policy,
        seed=run.seed,
        t_max=run.t_max_s,
        params=dict(run.params) or None,
        faults=list(run.faults),
    )


def run_one(
    run: RunSpec | Mapping[str, Any],
    timeout_s: float = 3600.0,
    scenario: Mapping[str, Any] | None = None,
) -> dict[str, str]:
    """Run one mission of a sweep and return its CSV row (never raises for a mission error).

    Args:
        run: the run spec (or its ``model_dump()``, as sent to a worker process).
        timeout_s: wall-time limit of the mission.
        scenario: the scenario's content, when ``run.scenario`` is a path this process may not
            see (see :func:`mission_spec_for`); ``None`` loads ``run.scenario`` itself.

    Returns:
        ``{column: cell}`` with ``status`` ``ok`` and every result field, or ``failed`` and
        ``error`` (the exception's type and message on one line).
    """
    from swarm.mission.result import assemble_result
    from swarm.mission.runner import run_mission_sync

    t0 = time.perf_counter()
    spec = run if isinstance(run, RunSpec) else RunSpec.model_validate(run)
    row = spec_cells(spec)
    try:
        with _alarm(timeout_s):
            outcome = run_mission_sync(mission_spec_for(spec, scenario), 0, timeout_s=timeout_s)
        result = assemble_result(outcome, 0).model_dump(mode="json")
        status = result.pop("status")
        row.update({k: cell(v) for k, v in result.items()})
        row["status"] = "ok" if status == "complete" else status
    except TimeoutError:
        row["status"] = "failed"
        row["error"] = f"MissionTimeout: mission exceeded the wall-time limit of {timeout_s:g} s"
    except Exception as exc:  # a crashed mission is data: record it and go on
        row["status"] = "failed"
        row["error"] = cell(f"{type(exc).__name__}: {exc}")
    row["row_wall_s"] = cell(round(time.perf_counter() - t0, 4))
    return row


class MissionTimeout(Exception):
    """A mission ran past the sweep's ``--timeout`` (wall time); recorded as a failed row."""


@contextlib.contextmanager
def _alarm(timeout_s: float) -> Iterator[None]:
    """Interrupt a mission stuck in computation (which ``asyncio.wait_for`` cannot interrupt)
    after ``timeout_s`` plus a grace period. Only in the main thread of a process (SIGALRM)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread() or not hasattr(
        signal, "setitimer"
    ):
        yield
        return
    limit = timeout_s + 30.0

    def on_alarm(_sig: int, _frame: Any) -> None:
        raise MissionTimeout(f"mission exceeded the wall-time limit of {timeout_s:g} s")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, limit)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _init_worker() -> None:
    """Pool initializer: quiet logging, one BLAS/OpenMP thread in this worker."""
    from agents.blas import pin_one_blas_thread

    logging.basicConfig(level=logging.WARNING)
    pin_one_blas_thread()


def _merge_sweep(old: Sweep, new: Sweep, extend: bool, out_dir: Path) -> Sweep:
    if old.model_dump() == new.model_dump():
        return new
    if not extend:
        raise SweepError(
            f"{out_dir} holds a different sweep ({old.name}); use another --out, or --extend "
            "to add this grid to it"
        )
    grids = list(old.grids) + [g for g in new.grids if g not in old.grids]
    return Sweep(name=old.name, study=old.study or new.study, grids=grids)


# -- execution -------------------------------------------------------------------------------


@dataclass(frozen=True)
class SweepSummary:
    """What one ``run_sweep`` session did."""

    out_dir: Path
    total: int
    skipped: int
    ran: int
    failed: int
    wall_s: float
    interrupted: bool = False


RowFn = Callable[[RunSpec, dict[str, str]], None]


def _package_version() -> str:
    from swarm.mission.result import package_version  # not at import: it loads the mission stack

    return package_version()


def source_revision() -> dict[str, Any] | None:
    """The git commit of the code this process runs and whether its tree had changes, or None
    outside a git checkout (an installed wheel): two sessions of one sweep on different code show
    here, since the package version does not change with every commit."""
    import subprocess

    here = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5
        )
        if commit.returncode != 0:
            return None
        status = subprocess.run(
            ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return {"commit": commit.stdout.strip(), "dirty": bool(status.stdout.strip())}


def _run_in_pool(
    todo: list[RunSpec],
    jobs: int,
    timeout_s: float,
    on_row: RowFn,
    worker: Callable[..., dict[str, str]] = run_one,
    grace_s: float = WATCHDOG_GRACE_S,
) -> None:
    """Run ``todo`` over ``jobs`` spawned workers, calling ``on_row`` as each one finishes.

    At most ``jobs`` missions are in flight, so when a worker dies (segfault, OOM kill) and
    breaks the pool, only the missions then running are affected; the queue goes on in a fresh
    pool. Which of those killed the worker is unknown, so each is run again alone: a mission that
    breaks its solo pool too is recorded as failed, the others' rows are as if nothing happened.

    A mission still running ``timeout_s + grace_s`` after it started (stuck where its own alarm
    cannot reach, e.g. in a C call) has its pool's workers killed, which is handled the same way.

    Args:
        worker: the function a worker runs per mission (``run_one``; tests pass a picklable
            stand-in).
        grace_s: the watchdog's margin over ``timeout_s``.
    """
    queue = list(todo)
    while queue:
        lost, queue = _pool_pass(queue, jobs, timeout_s, on_row, worker, grace_s)
        for run in lost:
            again, _ = _pool_pass([run], 1, timeout_s, on_row, worker, grace_s)
            if again:
                on_row(
                    run,
                    {
                        **spec_cells(run),
                        "status": "failed",
                        "error": "BrokenProcessPool: the worker process died or was killed "
                        f"after {timeout_s + grace_s:g} s (also when the mission ran alone)",
                    },
                )


def _pool_pass(
    runs: list[RunSpec],
    jobs: int,
    timeout_s: float,
    on_row: RowFn,
    worker: Callable[..., dict[str, str]],
    grace_s: float,
) -> tuple[list[RunSpec], list[RunSpec]]:
    """One pool over ``runs`` until they are done or the pool breaks.

    Returns:
        (the runs in flight when the pool broke, the runs not yet started); both empty when
        every run finished.
    """
    queue = list(runs)
    ctx = multiprocessing.get_context("spawn")
    pool = cf.ProcessPoolExecutor(
        max_workers=max(1, min(jobs, len(queue))), mp_context=ctx, initializer=_init_worker
    )
    in_flight: dict[cf.Future, RunSpec] = {}
    started: dict[cf.Future, float] = {}
    lost: list[RunSpec] = []
    try:
        while queue or in_flight:
            while queue and not lost and len(in_flight) < max(1, jobs):
                try:
                    fut = pool.submit(worker, queue[0].model_dump(), timeout_s)
                except cf.process.BrokenProcessPool:
                    break
                in_flight[fut] = queue.pop(0)
                started[fut] = time.monotonic()
            if not in_flight:
                if queue and not lost:  # broke at a submit with nothing running: try it alone
                    lost.append(queue.pop(0))
                break
            # The watchdog's deadline is the oldest running mission's, not a fixed wait after
            # the last completion (a stuck mission would hold its worker while others finish).
            deadline = min(started[f] for f in in_flight) + timeout_s + grace_s
            done, _ = cf.wait(
                set(in_flight),
                timeout=max(0.0, deadline - time.monotonic()),
                return_when=cf.FIRST_COMPLETED,
            )
            if not done:
                # A mission is stuck past its own alarm (e.g. in a C call): kill the workers;
                # the pool breaks and the runs it held are retried alone.
                log.error("a mission ran past %.0f s; killing the workers", timeout_s + grace_s)
                for proc in list(getattr(pool, "_processes", {}).values()):
                    proc.kill()
                # killed: the pool breaks at once; look again only after another grace period
                started = dict.fromkeys(started, time.monotonic() - timeout_s)
                continue
            for fut in done:
                started.pop(fut, None)
                run = in_flight.pop(fut)
                try:
                    row = fut.result()
                except cf.process.BrokenProcessPool:
                    lost.append(run)
                    continue
                except Exception as exc:  # pickling or similar: the mission never ran
                    row = {**spec_cells(run), "status": "failed", "error": cell(repr(exc))}
                on_row(run, row)
    except BaseException:
        # Interrupted (Ctrl-C, SIGTERM): nobody will record what the workers are running, so
        # they stop now rather than finish their missions orphaned.
        for proc in list((getattr(pool, "_processes", None) or {}).values()):
            with contextlib.suppress(Exception):
                proc.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    return lost, queue


class SweepExecutor(Protocol):
    """Where a sweep's missions run. :func:`run_sweep` hands it the runs still to do and writes
    each row it reports; the executor never touches the CSV.

    Implementations: :class:`LocalPool` (processes on this machine, the default) and
    :class:`swarm.sweep.cluster.DaskExecutor` (a Dask cluster: local, remote or batch jobs).
    """

    def run(self, todo: list[RunSpec], timeout_s: float, on_row: RowFn) -> None:
        """Run every spec of ``todo``, calling ``on_row(run, row)`` once per run as it ends.

        Raises:
            PartLost: the executor's resources went away (rows reported so far are kept).
        """
        ...

    def describe(self) -> dict[str, Any]:
        """What ran the missions, for the session entry of ``sweep.json`` (``kind`` first)."""
        ...


class LocalPool:
    """``jobs`` spawned worker processes on this machine (``jobs=0``: this process).

    Args:
        jobs: worker processes (default ``os.cpu_count()``).

    Raises:
        SweepError: ``jobs < 0``.
    """

    def __init__(self, jobs: int | None = None) -> None:
        self.jobs = (os.cpu_count() or 1) if jobs is None else jobs
        if self.jobs < 0:
            raise SweepError(f"--jobs must be >= 0 (got {self.jobs})")

    def run(self, todo: list[RunSpec], timeout_s: float, on_row: RowFn) -> None:
        if self.jobs == 0:
            for run in todo:
                on_row(run, run_one(run, timeout_s))
        elif todo:
            _run_in_pool(todo, self.jobs, timeout_s, on_row)

    def describe(self) -> dict[str, Any]:
        return {"kind": "local-pool" if self.jobs else "in-process", "jobs": self.jobs}


def _progress(total: int, done: int, enabled: bool):
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    progress = Progress(
        TextColumn("[bold]sweep"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("failed {task.fields[failed]}"),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        TimeElapsedColumn(),
        console=Console(stderr=True),
        disable=not enabled,
    )
    task = progress.add_task("sweep", total=total, completed=done, failed=0)
    return progress, task


@contextlib.contextmanager
def _locked(out_dir: Path) -> Iterator[None]:
    import fcntl

    with (out_dir / LOCK_FILE).open("w") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise SweepError(f"another sweep is writing to {out_dir}") from None
        yield


def run_sweep(
    sweep: Sweep,
    out_dir: str | Path,
    *,
    jobs: int | None = None,
    progress: bool = True,
    extend: bool = False,
    retry_failed: bool = False,
    timeout_s: float = 3600.0,
    command: str | None = None,
    executor: SweepExecutor | None = None,
) -> SweepSummary:
    """Run every mission of ``sweep`` not yet in ``out_dir/results.csv``.

    Args:
        sweep: the sweep to run (expanded with :func:`expand`).
        out_dir: output directory; created if needed; resumed if it holds this sweep.
        jobs: worker processes (default ``os.cpu_count()``); 0 runs the missions in this process.
            Ignored when ``executor`` is given.
        progress: show a progress bar on stderr.
        extend: allow adding grids to a directory holding another sweep.
        retry_failed: run the ``failed`` rows again (their old rows are removed first).
        timeout_s: wall-time limit of one mission.
        command: the command line, recorded with the session in ``sweep.json``.
        executor: where the missions run (default :class:`LocalPool` of ``jobs``); its
            :meth:`~SweepExecutor.describe` is recorded with the session.

    Returns:
        A :class:`SweepSummary` of this session.

    Raises:
        SweepError: ``out_dir`` holds another sweep (without ``extend``), another sweep is
            writing to it, or its CSV has another schema.
        PartLost: the executor's cluster is unreachable or went away (rows so far are kept).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if executor is None:
        executor = LocalPool(jobs)
    jobs = executor.jobs if isinstance(executor, LocalPool) else None
    from agents.blas import pin_one_blas_thread

    pin_one_blas_thread()  # workers are spawned with the environment it sets
    with _locked(out):
        meta = read_meta(out) or {}
        if "sweep" in meta:
            sweep = _merge_sweep(Sweep.model_validate(meta["sweep"]), sweep, extend, out)
        runs = expand(sweep)
        csv_path = out / RESULTS_CSV
        done = repair_csv(csv_path)
        if retry_failed:
            failed_keys = {k for k, s in done.items() if s != "ok"}
            if failed_keys:
                drop_rows(csv_path, failed_keys)
                done = {k: s for k, s in done.items() if k not in failed_keys}
        keys = {r.run_key for r in runs}
        todo = [r for r in runs if r.run_key not in done]
        skipped = len(keys & set(done))
        session = {
            "started_utc": datetime.now(UTC).isoformat(timespec="seconds"),
            "jobs": jobs,
            "cpu_count": os.cpu_count(),
            "missions": len(todo),
            "wall_s": None,
            "command": command,
            "version": _package_version(),
            "source": source_revision(),
            "executor": executor.describe(),
        }
        meta = {
            "name": sweep.name,
            "study": sweep.study,
            "sweep": sweep.model_dump(mode="json"),
            "runs": len(runs),
            "sessions": [*meta.get("sessions", []), session],
        }
        write_meta(out, meta)
        t0 = time.perf_counter()
        counts = {"ran": 0, "failed": 0}
        bar, task = _progress(len(runs), skipped, progress and bool(todo))
        writer = ResultsWriter(csv_path)
        interrupted = False

        written: set[str] = set()

        def on_row(run: RunSpec, row: dict[str, str]) -> None:
            if run.run_key in written:  # an executor that ran a mission twice: keep the first
                log.warning("%s reported twice; the second row is dropped", run.run_key)
                return
            written.add(run.run_key)
            writer.write(row)
            counts["ran"] += 1
            if row.get("status") != "ok":
                counts["failed"] += 1
                log.warning("%s failed: %s", run.run_key, row.get("error"))
            bar.update(task, advance=1, failed=counts["failed"])

        try:
            with bar:
                if todo:
                    executor.run(todo, timeout_s, on_row)
        except KeyboardInterrupt:
            interrupted = True
            raise
        finally:
            writer.close()
            wall = time.perf_counter() - t0
            session.update(
                wall_s=round(wall, 3),
                ran=counts["ran"],
                failed=counts["failed"],
                interrupted=interrupted,
                executor=executor.describe(),
            )
            write_meta(out, meta)
    return SweepSummary(out, len(runs), skipped, counts["ran"], counts["failed"], wall)
