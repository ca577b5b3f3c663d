"""``swarm sweep``: run a grid of missions in parallel, one CSV row per mission, resumable.

The grid and its expansion are pure (:mod:`swarm.grid`); this module executes the run specs:

- missions run in ``jobs`` worker processes (``spawn``, one BLAS thread each), or in this process
  with ``jobs=0``;
- each finished mission is appended to ``DIR/results.csv`` at once (header once, columns
  :data:`COLUMNS`, one line per row); a mission that raises becomes a ``failed`` row with its error
  and the sweep goes on;
- a sweep started again on the same ``DIR`` runs only the run keys not yet in the CSV; a trailing
  partial line left by a kill is cut off first; a lock file keeps two sweeps from writing one CSV;
- ``DIR/sweep.json`` holds the sweep definition and one entry per session (wall time, jobs).

Nothing happens at import: the start method is chosen per pool (``mp_context``), never globally.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import contextlib
import csv
import io
import json
import logging
import multiprocessing
import os
import shlex
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from swarm.argtypes import NONNEG_INT, POSITIVE_FLOAT
from swarm.grid import (
    RunSpec,
    Sweep,
    SweepError,
    SweepGrid,
    expand,
    load_sweep_file,
    parse_float_range,
    parse_int_range,
)

__all__ = [
    "COLUMNS",
    "COMMANDS",
    "RESULTS_CSV",
    "SWEEP_JSON",
    "RunSpec",
    "Sweep",
    "SweepError",
    "SweepGrid",
    "SweepSummary",
    "add_parser",
    "expand",
    "load_results",
    "plot_dir",
    "run_one",
    "run_sweep",
]

log = logging.getLogger(__name__)

RESULTS_CSV = "results.csv"
SWEEP_JSON = "sweep.json"
LOCK_FILE = ".sweep.lock"
WATCHDOG_GRACE_S = 120.0
"""The pool's workers are killed when no mission has finished for ``timeout + this``."""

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
)
"""The fields of :class:`swarm.results.MissionResult`, in its order (empty in a failed row)."""

COLUMNS: tuple[str, ...] = SPEC_COLUMNS + RESULT_COLUMNS
"""The header of ``results.csv``. Append new columns at the end only; a test pins the order."""

_STRING_COLUMNS = frozenset(
    {"run_key", "status", "error", "spec_scenario", "spec_policy"}
    | {"scenario", "policy", "clock", "reason", "version"}
)
_JSON_COLUMNS = frozenset(
    {"spec_faults", "spec_params", "source", "mapping_rmse_per_robot", "decisions"}
    | {"distance_per_robot_m", "dropped_by_cause", "lost_robots", "faults"}
)


# -- cells -----------------------------------------------------------------------------------


def _cell(v: Any) -> str:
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


def _decode(column: str, text: str) -> Any:
    if text == "":
        return None
    if column in _STRING_COLUMNS:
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
        "spec_seed": _cell(run.seed),
        "spec_scenario": run.scenario,
        "spec_policy": run.policy,
        "spec_alpha": _cell(run.alpha),
        "spec_robots": _cell(run.robots),
        "spec_faults": _cell(list(run.faults)),
        "spec_t_max_s": _cell(run.t_max_s),
        "spec_params": _cell(dict(run.params)),
    }


# -- one mission (runs in a worker) ----------------------------------------------------------


def mission_spec_for(run: RunSpec):
    """The :class:`swarm.mission.MissionSpec` of a run: scenario + overrides + faults.

    Raises:
        ScenarioError, ConfigError, PolicyError: a bad scenario, fault or policy parameter.
    """
    from scenarios import load_scenario
    from swarm.mission import MissionSpec, robot_policy
    from transport.faults import FaultConfig

    scenario = load_scenario(run.scenario).with_overrides(
        robots=run.robots,
        alpha=run.alpha,
        policy=run.policy,
        seed=run.seed,
        t_max=run.t_max_s,
        params=dict(run.params) or None,
    )
    faults = FaultConfig.from_args(list(run.faults), base=scenario.faults or None)
    spec = MissionSpec(scenario=scenario, run=MissionSpec.new_run_id(scenario), faults=faults)
    robot_policy(spec, 0)  # unknown policy or parameter: fail before any mission starts
    return spec


def run_one(run: RunSpec | Mapping[str, Any], timeout_s: float = 3600.0) -> dict[str, str]:
    """Run one mission of a sweep and return its CSV row (never raises for a mission error).

    Args:
        run: the run spec (or its ``model_dump()``, as sent to a worker process).
        timeout_s: wall-time limit of the mission.

    Returns:
        ``{column: cell}`` with ``status`` ``ok`` and every result field, or ``failed`` and
        ``error`` (the exception's type and message on one line).
    """
    from swarm.mission import run_mission_sync
    from swarm.results import assemble_result

    t0 = time.perf_counter()
    spec = run if isinstance(run, RunSpec) else RunSpec.model_validate(run)
    row = spec_cells(spec)
    try:
        with _alarm(timeout_s):
            outcome = run_mission_sync(mission_spec_for(spec), 0, timeout_s=timeout_s)
        result = assemble_result(outcome, 0).model_dump(mode="json")
        row.update({k: _cell(v) for k, v in result.items()})
        row["status"] = "ok"
    except TimeoutError:
        row["status"] = "failed"
        row["error"] = f"MissionTimeout: mission exceeded the wall-time limit of {timeout_s:g} s"
    except Exception as exc:  # a crashed mission is data: record it and go on
        row["status"] = "failed"
        row["error"] = _cell(f"{type(exc).__name__}: {exc}")
    row["row_wall_s"] = _cell(round(time.perf_counter() - t0, 4))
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


_LIMITS: list[Any] = []


def _init_worker() -> None:
    """Pool initializer: quiet logging, one BLAS/OpenMP thread in this worker."""
    from threadpoolctl import threadpool_limits

    logging.basicConfig(level=logging.WARNING)
    _LIMITS.append(threadpool_limits(1))


# -- the CSV ---------------------------------------------------------------------------------


def repair_csv(path: Path) -> dict[str, str]:
    """Make ``results.csv`` safe to append to and return ``{run_key: status}`` of its rows.

    A kill can leave a trailing partial line; it is cut off (the mission is run again). Rows are
    one line each (cells never hold a newline), so only the last line can be partial.

    Raises:
        SweepError: the header is not :data:`COLUMNS`, or a complete row is malformed.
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


def _drop_rows(path: Path, keys: set[str]) -> None:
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


def _write_meta(out_dir: Path, meta: dict[str, Any]) -> None:
    tmp = out_dir / (SWEEP_JSON + ".tmp")
    tmp.write_text(json.dumps(meta, indent=2) + "\n")
    tmp.replace(out_dir / SWEEP_JSON)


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


def _run_in_pool(todo: list[RunSpec], jobs: int, timeout_s: float, on_row: RowFn) -> None:
    """Run ``todo`` over ``jobs`` spawned workers, calling ``on_row`` as each one finishes.

    A worker that dies (segfault, OOM kill) breaks the pool: the runs it took down are retried
    once in a fresh pool, then recorded as failed.
    """
    pending = list(todo)
    attempts: dict[str, int] = {}
    while pending:
        broken: list[RunSpec] = []
        ctx = multiprocessing.get_context("spawn")
        pool = cf.ProcessPoolExecutor(
            max_workers=max(1, min(jobs, len(pending))), mp_context=ctx, initializer=_init_worker
        )
        try:
            futures = {pool.submit(run_one, r.model_dump(), timeout_s): r for r in pending}
            not_done = set(futures)
            while not_done:
                done, not_done = cf.wait(
                    not_done, timeout=timeout_s + WATCHDOG_GRACE_S, return_when=cf.FIRST_COMPLETED
                )
                if not done:
                    # Every worker is stuck past its own alarm (e.g. in a C call): kill them; the
                    # pool breaks and the runs it held are retried once.
                    log.error("no mission finished in %.0f s; killing the workers", timeout_s)
                    for proc in list(getattr(pool, "_processes", {}).values()):
                        proc.kill()
                    continue
                for fut in done:
                    run = futures[fut]
                    try:
                        row = fut.result()
                    except cf.process.BrokenProcessPool:
                        broken.append(run)
                        continue
                    except Exception as exc:  # pickling or similar: the mission never ran
                        row = {**spec_cells(run), "status": "failed", "error": _cell(repr(exc))}
                    on_row(run, row)
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown(wait=True)
        pending = []
        for run in broken:
            attempts[run.run_key] = attempts.get(run.run_key, 0) + 1
            if attempts[run.run_key] >= 2:
                row = {
                    **spec_cells(run),
                    "status": "failed",
                    "error": "BrokenProcessPool: the worker process died (twice)",
                }
                on_row(run, row)
            else:
                pending.append(run)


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
) -> SweepSummary:
    """Run every mission of ``sweep`` not yet in ``out_dir/results.csv``.

    Args:
        sweep: the sweep to run (expanded with :func:`expand`).
        out_dir: output directory; created if needed; resumed if it holds this sweep.
        jobs: worker processes (default ``os.cpu_count()``); 0 runs the missions in this process.
        progress: show a progress bar on stderr.
        extend: allow adding grids to a directory holding another sweep.
        retry_failed: run the ``failed`` rows again (their old rows are removed first).
        timeout_s: wall-time limit of one mission.
        command: the command line, recorded with the session in ``sweep.json``.

    Returns:
        A :class:`SweepSummary` of this session.

    Raises:
        SweepError: ``out_dir`` holds another sweep (without ``extend``), another sweep is
            writing to it, or its CSV has another schema.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    jobs = (os.cpu_count() or 1) if jobs is None else jobs
    if jobs < 0:
        raise SweepError(f"--jobs must be >= 0 (got {jobs})")
    # Workers are spawned with this environment: one BLAS thread each, set before numpy loads.
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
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
                _drop_rows(csv_path, failed_keys)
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
        }
        meta = {
            "name": sweep.name,
            "study": sweep.study,
            "sweep": sweep.model_dump(mode="json"),
            "runs": len(runs),
            "sessions": [*meta.get("sessions", []), session],
        }
        _write_meta(out, meta)
        t0 = time.perf_counter()
        counts = {"ran": 0, "failed": 0}
        bar, task = _progress(len(runs), skipped, progress and bool(todo))
        writer = ResultsWriter(csv_path)
        interrupted = False

        def on_row(run: RunSpec, row: dict[str, str]) -> None:
            writer.write(row)
            counts["ran"] += 1
            if row.get("status") != "ok":
                counts["failed"] += 1
                log.warning("%s failed: %s", run.run_key, row.get("error"))
            bar.update(task, advance=1, failed=counts["failed"])

        try:
            with bar:
                if jobs == 0:
                    for run in todo:
                        on_row(run, run_one(run, timeout_s))
                elif todo:
                    _run_in_pool(todo, jobs, timeout_s, on_row)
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
            )
            _write_meta(out, meta)
    return SweepSummary(out, len(runs), skipped, counts["ran"], counts["failed"], wall)


# -- CLI -------------------------------------------------------------------------------------


def _split_names(text: str) -> list[str]:
    return [s.strip() for s in text.split(",") if s.strip()]


def _alpha_list(text: str) -> list[float | None]:
    """``0:1:0.5,default`` -> [0.0, 0.5, 1.0, None] (``default``: the scenario's alpha)."""
    out: list[float | None] = []
    for part in text.split(","):
        if part.strip() == "default":
            out.append(None)
        else:
            out.extend(parse_float_range(part, "--alpha"))
    return list(dict.fromkeys(out))


def _params(items: Iterable[str]) -> dict[str, Any]:
    from swarm.cli import _parse_params

    try:
        return _parse_params(list(items))
    except Exception as exc:
        raise SweepError(str(exc)) from None


def sweep_from_args(args: argparse.Namespace) -> Sweep:
    """The sweep of ``swarm sweep``'s arguments: a file, a study, or the grid flags."""
    from swarm.studies import STUDIES, study

    grid_flags = {
        "--scenario": args.scenario,
        "--policy": args.policy,
        "--alpha": args.alpha,
        "--robots": args.robots,
        "--t-max": args.t_max,
        "--fault": args.fault or None,
        "--fault-grid": args.fault_grid or None,
        "--param": args.param or None,
    }
    given = [k for k, v in grid_flags.items() if v is not None]
    if args.file is not None and args.study is not None:
        raise SweepError("give a sweep FILE or --study, not both")
    if args.file is not None or args.study is not None:
        if given:
            raise SweepError(
                f"{', '.join(given)} cannot be combined with a sweep file or --study "
                "(only --seeds can); edit a sweep file instead"
            )
        if args.study is not None:
            if args.study not in STUDIES:
                raise SweepError(
                    f"unknown study {args.study!r} (expected one of {', '.join(STUDIES)})"
                )
            sweep = study(args.study, quick=args.quick)
        else:
            sweep = load_sweep_file(args.file)
        if args.seeds is not None:
            seeds = parse_int_range(args.seeds, "--seeds")
            sweep = sweep.model_copy(
                update={"grids": [g.model_copy(update={"seeds": seeds}) for g in sweep.grids]}
            )
        return sweep
    if args.quick:
        raise SweepError("--quick goes with --study")
    if args.scenario is None:
        raise SweepError("give a sweep FILE, --study NAME, or at least --scenario")
    data: dict[str, Any] = {"scenarios": _split_names(args.scenario)}
    if args.policy is not None:
        data["policies"] = _split_names(args.policy)
    if args.alpha is not None:
        data["alphas"] = _alpha_list(args.alpha)
    if args.robots is not None:
        data["robots"] = parse_int_range(args.robots, "--robots", minimum=1)
    data["seeds"] = parse_int_range(args.seeds or "0", "--seeds")
    if args.fault:
        data["faults"] = [list(args.fault)]
    if args.fault_grid:
        data["fault_grid"] = list(args.fault_grid)
    if args.t_max is not None:
        data["t_max_s"] = args.t_max
    if args.param:
        data["params"] = _params(args.param)
    return Sweep.parse(data, source="swarm sweep")


def _default_out(args: argparse.Namespace, sweep: Sweep) -> Path:
    suffix = "-quick" if args.quick else ""
    return Path("runs") / f"sweep-{sweep.study or sweep.name}{suffix}"


def _command_line() -> str | None:
    """This process's ``swarm sweep ...`` command line, if it was started as one."""
    if Path(sys.argv[0]).name in ("swarm", "cli.py") and sys.argv[1:2] == ["sweep"]:
        return "swarm " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    return None


def check_runs(runs: Iterable[RunSpec]) -> None:
    """Build the mission spec of one run per distinct setting (all but the seed), so that a bad
    scenario, policy, parameter or fault is one error before any process starts.

    Raises:
        ScenarioError, PolicyError, ConfigError: as :func:`mission_spec_for`.
    """
    seen = set()
    for r in runs:
        setting = r.model_copy(update={"seed": 0, "run_key": ""}).model_dump_json()
        if setting not in seen:
            seen.add(setting)
            mission_spec_for(r)


def cmd_sweep(args: argparse.Namespace) -> int:
    sweep = sweep_from_args(args)
    runs = expand(sweep)
    out = args.out or _default_out(args, sweep)
    if args.dry_run:
        for r in runs:
            print(r.run_key)
        print(f"{len(runs)} missions -> {out}", file=sys.stderr)
        return 0
    check_runs(runs)
    print(f"sweep {sweep.name}: {len(runs)} missions -> {out}/{RESULTS_CSV}", file=sys.stderr)
    s = run_sweep(
        sweep,
        out,
        jobs=args.jobs,
        progress=not args.quiet,
        extend=args.extend,
        retry_failed=args.retry_failed,
        timeout_s=args.timeout,
        command=_command_line(),
    )
    print(
        f"{s.ran} run, {s.skipped} already done, {s.failed} failed, {s.wall_s:.1f} s wall",
        file=sys.stderr,
    )
    if not args.no_plot:
        for p in plot_dir(out):
            print(f"wrote {p}", file=sys.stderr)
    return 1 if s.failed and s.failed == s.ran else 0


def cmd_report(args: argparse.Namespace) -> int:
    from swarm.report import write_report

    for p in write_report(args.dirs, args.output):
        print(f"wrote {p}", file=sys.stderr)
    return 0


def plot_dir(path: str | Path) -> list[Path]:
    """Draw a sweep's figures from ``DIR/results.csv`` into ``DIR/figures/`` (see
    :mod:`swarm.figures`); returns the files written."""
    from swarm.figures import plot_dir as _plot_dir

    return _plot_dir(Path(path))


def add_parser(sub: Any) -> None:
    """Add ``swarm sweep`` and ``swarm report`` to the CLI's subparsers."""
    p = sub.add_parser(
        "sweep",
        help="run a grid of missions in parallel (resumable), one CSV row per mission",
        description="Run scenarios x policies x alphas x robots x faults x seeds. Ranges: "
        "--alpha 0:1:0.1 or 0,0.4,default; --seeds 0-9; --robots 2,5,10.",
    )
    p.add_argument("file", nargs="?", type=Path, help="a TOML sweep file")
    p.add_argument(
        "--study",
        help="a predefined study: alpha, scalability, comparison, observability",
    )
    p.add_argument("--quick", action="store_true", help="the study's small version (minutes)")
    p.add_argument("--scenario", help="scenario names or .toml paths, comma-separated")
    p.add_argument("--policy", help="policy names, comma-separated (default bayes-swarm)")
    p.add_argument("--alpha", help="alphas: 0:1:0.1, 0,0.4 or 'default' (the scenario's)")
    p.add_argument("--robots", help="swarm sizes: 2,5,10 or 2:20:2 (default: the scenario's)")
    p.add_argument("--seeds", help="seeds: 0-9 or 0,3,7 (default 0)")
    p.add_argument("--t-max", dest="t_max", type=POSITIVE_FLOAT, help="mission time limit, s")
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a radio fault applied to every mission (repeatable)",
    )
    p.add_argument(
        "--fault-grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2",
        help="sweep a fault: loss=0,0.1,0.3 or range=2:10:2 (repeatable: product)",
    )
    p.add_argument(
        "--jobs",
        type=NONNEG_INT,
        default=None,
        help="worker processes (default: all cores; 0: in this process)",
    )
    p.add_argument("--out", type=Path, help="output directory (default runs/sweep-NAME)")
    p.add_argument("--timeout", type=POSITIVE_FLOAT, default=3600.0, help="per mission, s")
    p.add_argument("--extend", action="store_true", help="add this grid to DIR's sweep")
    p.add_argument("--retry-failed", action="store_true", help="run DIR's failed rows again")
    p.add_argument("--dry-run", action="store_true", help="print the run keys and stop")
    p.add_argument("--no-plot", action="store_true", help="do not draw the figures at the end")
    p.add_argument("--quiet", action="store_true", help="no progress bar")

    r = sub.add_parser("report", help="write the results report (markdown) from sweep dirs")
    r.add_argument("dirs", nargs="+", type=Path, help="sweep output directories")
    r.add_argument(
        "-o", "--output", type=Path, default=Path("docs/results.md"), help="markdown file"
    )


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "sweep": cmd_sweep,
    "report": cmd_report,
}
