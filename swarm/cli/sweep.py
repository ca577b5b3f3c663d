"""``swarm sweep`` and ``swarm report`` on the command line: flags and files to a sweep, run it.

The grid comes from a TOML file (:func:`swarm.grid.load_sweep_file`), a predefined study
(:mod:`swarm.sweep.studies`) or the grid flags; :mod:`swarm.sweep.execute` runs it, on the local
pool or, with ``--cluster``, on Dask (:mod:`swarm.sweep.cluster`, :mod:`swarm.sweep.jobqueue`).
"""

from __future__ import annotations

import argparse
import contextlib
import shlex
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from swarm.cli.argtypes import NONNEG_INT, POSITIVE_FLOAT, POSITIVE_INT, TIMEOUT_S, parse_params
from swarm.sweep.execute import mission_spec_for, run_sweep
from swarm.sweep.grid import (
    RunSpec,
    Sweep,
    SweepError,
    expand,
    load_sweep_file,
    parse_alpha_list,
    parse_int_range,
)
from swarm.sweep.table import RESULTS_CSV

__all__ = [
    "COMMANDS",
    "add_parsers",
    "check_runs",
    "cmd_plot",
    "cmd_report",
    "cmd_sweep",
    "executor_from_args",
    "sweep_from_args",
]


def _split_names(text: str) -> list[str]:
    return [s.strip() for s in text.split(",") if s.strip()]


def _alpha_list(text: str) -> list[float | str | None]:
    """``0:1:0.5,auto,default`` -> [0.0, 0.5, 1.0, "auto", None] (``auto``: the adaptive α,
    ``default``: the scenario's alpha)."""
    return parse_alpha_list(text, "--alpha")


def _params(items: Iterable[str]) -> dict[str, Any]:
    return parse_params(list(items))


def sweep_from_args(args: argparse.Namespace) -> Sweep:
    """The sweep of ``swarm sweep``'s arguments: a file, a study, or the grid flags."""
    from swarm.sweep.studies import STUDIES, study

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
    if args.quick and args.study is None:
        raise SweepError("--quick goes with --study")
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


def _default_out(sweep: Sweep) -> Path:
    """``runs/sweep-NAME``: the sweep's own name (a study's is ``alpha`` or ``alpha-quick``), so
    a sweep file of study ``alpha`` never lands in the full study's directory."""
    return Path("runs") / f"sweep-{sweep.name}"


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


def executor_from_args(args: argparse.Namespace) -> Any:
    """The executor of ``--cluster`` (and its ``--cluster-*`` options), or None for the pool.

    Raises:
        SweepError: a bad ``--cluster`` value, ``--cluster-*`` without a batch cluster, or the
            ``cluster`` extra not installed.
    """
    batch_flags = {
        "cores": args.cluster_cores,
        "memory": args.cluster_memory,
        "walltime": args.cluster_walltime,
        "queue": args.cluster_queue,
        "jobs": args.cluster_jobs,
    }
    given = [f"--cluster-{k}" for k, v in batch_flags.items() if v is not None]
    if args.cluster_config is not None:
        given.append("--cluster-config")
    if args.cluster is None:
        if given or args.print_job_script:
            flag = given[0] if given else "--print-job-script"
            raise SweepError(f"{flag} goes with --cluster slurm or --cluster pbs")
        return None
    if args.jobs is not None:
        raise SweepError("give --jobs (the local pool) or --cluster, not both")
    try:
        from swarm.sweep.cluster import DaskExecutor, parse_cluster
    except ImportError as exc:
        raise SweepError(
            f"--cluster needs Dask ({exc.name} is missing): "
            "pip install 'bayes-swarm-zenoh[cluster]'"
        ) from None
    spec = parse_cluster(args.cluster)
    if spec.kind not in ("slurm", "pbs"):
        if given or args.print_job_script:
            flag = given[0] if given else "--print-job-script"
            raise SweepError(f"{flag} goes with --cluster slurm or --cluster pbs")
        return DaskExecutor(spec)
    from swarm.sweep.jobqueue import BatchOptions

    options = BatchOptions.from_sources(spec.kind, batch_flags, args.cluster_config)
    return DaskExecutor(spec, options)


@contextlib.contextmanager
def _terminate_as_interrupt():
    """SIGTERM ends a sweep as Ctrl-C does: the results so far and the session's wall time are
    recorded and it exits 130. Batch schedulers (SLURM, PBS) send SIGTERM before their kill at
    the time limit; Python's default would end the process without running any cleanup."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(_sig: int, _frame: object) -> None:
        raise KeyboardInterrupt("SIGTERM")

    old = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def cmd_sweep(args: argparse.Namespace) -> int:
    with _terminate_as_interrupt():
        return _sweep(args)


def _sweep(args: argparse.Namespace) -> int:
    executor = executor_from_args(args)
    if args.print_job_script:
        from swarm.sweep.jobqueue import job_script

        print(job_script(executor.cluster.kind, executor.batch), end="")
        return 0
    sweep = sweep_from_args(args)
    runs = expand(sweep)
    out = args.out or _default_out(sweep)
    check_runs(runs)  # a dry run validates exactly as a run does
    if args.dry_run:
        for r in runs:
            print(r.run_key)
        print(f"{len(runs)} missions -> {out}", file=sys.stderr)
        return 0
    if executor is not None:
        executor.start()
    try:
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
            executor=executor,
        )
    finally:
        if executor is not None:
            executor.close()  # when run_sweep had nothing to run
    print(
        f"{s.ran} run, {s.skipped} already done, {s.failed} failed, {s.wall_s:.1f} s wall",
        file=sys.stderr,
    )
    if not args.no_plot:
        from swarm.analysis.figures import plot_dir

        for p in plot_dir(out):
            print(f"wrote {p}", file=sys.stderr)
    return 1 if s.failed and s.failed == s.ran else 0


def cmd_report(args: argparse.Namespace) -> int:
    from swarm.analysis.report import write_report

    for p in write_report(args.dirs, args.output):
        print(f"wrote {p}", file=sys.stderr)
    return 0


def add_parsers(sub: Any) -> None:
    """Add ``sweep``, ``report`` and ``plot`` to the CLI's subparsers."""
    p = sub.add_parser(
        "sweep",
        help="run a grid of missions in parallel (resumable), one CSV row per mission",
        description="Run scenarios x policies x alphas x robots x faults x seeds. Ranges: "
        "--alpha 0:1:0.1 or auto,0.4,default; --seeds 0-9; --robots 2,5,10.",
    )
    p.add_argument("file", nargs="?", type=Path, help="a TOML sweep file")
    p.add_argument(
        "--study",
        help="a predefined study: alpha, scalability, comparison, families, noise, floor, "
        "observability",
    )
    p.add_argument("--quick", action="store_true", help="the study's small version (minutes)")
    p.add_argument("--scenario", help="scenario names or .toml paths, comma-separated")
    p.add_argument(
        "--policy",
        help="policy names or import paths package.module:Class, comma-separated "
        "(default bayes-swarm)",
    )
    p.add_argument(
        "--alpha", help="alphas: 0:1:0.1, 0,0.4, 'auto' (adaptive) or 'default' (the scenario's)"
    )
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
    c = p.add_argument_group(
        "cluster", "run the missions on a Dask cluster instead of local processes (docs/cli.md)"
    )
    c.add_argument(
        "--cluster",
        metavar="WHERE",
        help="tcp://HOST:8786 (a running 'dask scheduler'), local:N (N worker processes), "
        "slurm or pbs (batch jobs through dask-jobqueue)",
    )
    c.add_argument("--cluster-cores", type=POSITIVE_INT, help="slurm/pbs: cores per job")
    c.add_argument("--cluster-memory", help="slurm/pbs: memory per job, e.g. 16GB")
    c.add_argument("--cluster-walltime", help="slurm/pbs: time limit per job, e.g. 04:00:00")
    c.add_argument("--cluster-queue", help="slurm/pbs: partition or queue")
    c.add_argument("--cluster-jobs", type=POSITIVE_INT, help="slurm/pbs: jobs to submit (1)")
    c.add_argument(
        "--cluster-config", type=Path, metavar="FILE", help="slurm/pbs: a TOML file of job options"
    )
    c.add_argument(
        "--print-job-script",
        action="store_true",
        help="slurm/pbs: print the script a job would run, submit nothing",
    )
    p.add_argument("--out", type=Path, help="output directory (default runs/sweep-NAME)")
    p.add_argument("--timeout", type=TIMEOUT_S, default=3600.0, help="per mission, s")
    p.add_argument("--extend", action="store_true", help="add this grid to DIR's sweep")
    p.add_argument("--retry-failed", action="store_true", help="run DIR's failed rows again")
    p.add_argument(
        "--dry-run", action="store_true", help="check every run, print the run keys and stop"
    )
    p.add_argument("--no-plot", action="store_true", help="do not draw the figures at the end")
    p.add_argument("--quiet", action="store_true", help="no progress bar")

    r = sub.add_parser("report", help="write the results report (markdown) from sweep dirs")
    r.add_argument("dirs", nargs="+", type=Path, help="sweep output directories")
    r.add_argument(
        "-o", "--output", type=Path, default=Path("docs/results.md"), help="markdown file"
    )

    plot = sub.add_parser("plot", help="redraw a sweep's figures from its CSV")
    plot.add_argument("dir", type=Path)


def cmd_plot(args: argparse.Namespace) -> int:
    from swarm.analysis.figures import plot_dir

    for p in plot_dir(args.dir):
        print(f"wrote {p}", file=sys.stderr)
    return 0


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "sweep": cmd_sweep,
    "report": cmd_report,
    "plot": cmd_plot,
}
