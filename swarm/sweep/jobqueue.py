"""SLURM and PBS for sweeps: dask-jobqueue's clusters, configured from flags and a TOML file.

``swarm sweep --cluster slurm`` (or ``pbs``) starts a Dask scheduler in the driver and submits
batch jobs, each running single-threaded Dask workers (one per core of the job); the missions
then run as on any Dask cluster (:mod:`swarm.sweep.cluster`).

Precedence, per option: ``--cluster-*`` flags > ``--cluster-config FILE`` > dask's own jobqueue
configuration (``~/.config/dask/jobqueue.yaml``, ``DASK_JOBQUEUE__SLURM__CORES``, ...) >
dask-jobqueue's defaults. Only the options given are passed on, so dask's configuration fills in
the rest.

The file holds the same options as the flags, without the prefix, plus any job option of
dask-jobqueue (``account``, ``job_extra_directives``, ``job_script_prologue``, ``interface``,
``python``, ...); a ``[slurm]`` or ``[pbs]`` table overrides the top-level keys for that kind::

    cores = 8
    memory = "16GB"
    walltime = "04:00:00"
    jobs = 4
    job_script_prologue = ["source ~/venvs/swarm/bin/activate"]

    [slurm]
    queue = "compute"
    account = "swarm-lab"

:func:`job_script` renders the script a job would run without starting a scheduler or
submitting anything (``--print-job-script``), so it works on a machine without ``sbatch``.
"""

from __future__ import annotations

import difflib
import inspect
import tomllib
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from agents.blas import BLAS_ENV
from swarm.errors import SweepError

__all__ = ["BATCH_KINDS", "BatchOptions", "job_kwargs", "job_script", "start_batch_cluster"]

BATCH_KINDS = ("slurm", "pbs")
PLACEHOLDER_ADDRESS = "tcp://<scheduler-address>:8786"
"""The scheduler address shown in a printed job script (the real one is known at start-up)."""
BLAS_PROLOGUE = "export " + " ".join(f"{var}=1" for var in BLAS_ENV)
"""The first line of every job's prologue: one BLAS thread per worker process."""
PROFILER_PROLOGUE = "export DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False"
"""The second: no statistical profiler in the workers (``swarm.sweep.cluster.stop_profiler``)."""


class BatchOptions(BaseModel):
    """The options of a sweep's batch jobs (``None``: dask's jobqueue configuration decides).

    Attributes:
        cores: cores per job; the job runs this many single-threaded workers unless
            ``processes`` says otherwise.
        memory: memory per job, e.g. ``"16GB"``.
        walltime: the job's time limit, e.g. ``"04:00:00"``.
        queue: the partition (SLURM) or queue (PBS).
        jobs: how many jobs to submit.
        processes: worker processes per job (default: ``cores``, one thread each).
        extra: other dask-jobqueue job options, by their keyword name.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    cores: int | None = Field(default=None, ge=1)
    memory: str | None = None
    walltime: str | None = None
    queue: str | None = None
    jobs: int = Field(default=1, ge=1)
    processes: int | None = Field(default=None, ge=1)
    extra: dict[str, Any] = Field(default_factory=dict)

    @classmethod
    def from_sources(
        cls, kind: str, flags: dict[str, Any], config_file: str | Path | None = None
    ) -> BatchOptions:
        """Merge the flags over the config file (flags win; ``None`` flags are not given).

        Args:
            kind: ``slurm`` or ``pbs`` (selects the file's table of that name).
            flags: ``{"cores": 8, "memory": None, ...}`` from the command line.
            config_file: the ``--cluster-config`` TOML file.

        Raises:
            SweepError: the file is missing or not TOML, or an option is unknown or invalid.
        """
        data = _read_config(kind, config_file) if config_file is not None else {}
        data.update({k: v for k, v in flags.items() if v is not None})
        known = set(cls.model_fields) - {"extra"}
        options = {k: v for k, v in data.items() if k in known}
        extra = {k: v for k, v in data.items() if k not in known}
        allowed = _job_keywords(kind)
        for key in extra:
            if key not in allowed:
                close = difflib.get_close_matches(key, sorted(allowed | known), n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                raise SweepError(
                    f"{config_file or '--cluster-config'}: unknown {kind} option {key!r}{hint}"
                )
        try:
            return cls(**options, extra=extra)
        except ValidationError as exc:
            err = exc.errors(include_url=False)[0]
            loc = ".".join(str(p) for p in err["loc"])
            source = config_file or f"--cluster-{loc}"
            raise SweepError(f"{source}: {loc} {err['msg']} (got {err['input']!r})") from None

    def recorded(self) -> dict[str, Any]:
        """The options given, for ``sweep.json``."""
        return self.model_dump(exclude_none=True, exclude_defaults=False)


def _read_config(kind: str, path: str | Path) -> dict[str, Any]:
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise SweepError(f"--cluster-config: {str(p)!r} not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SweepError(f"--cluster-config: {str(p)!r} cannot be read ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{p}: not valid TOML ({exc})") from None
    tables = {k: data.pop(k) for k in BATCH_KINDS if k in data}
    for name, table in tables.items():
        if not isinstance(table, dict):
            raise SweepError(f"{p}: {name!r} must be a table ([{name}])")
    return {**data, **tables.get(kind, {})}


def _cluster_class(kind: str) -> type:
    if kind not in BATCH_KINDS:
        raise SweepError(f"batch cluster must be one of {', '.join(BATCH_KINDS)} (got {kind!r})")
    try:
        import dask_jobqueue
    except ImportError:
        raise SweepError(
            f"--cluster {kind} needs dask-jobqueue: pip install 'bayes-swarm-zenoh[cluster]'"
        ) from None
    return dask_jobqueue.SLURMCluster if kind == "slurm" else dask_jobqueue.PBSCluster


def _job_keywords(kind: str) -> set[str]:
    """The keyword options a job of ``kind`` takes (its class and dask-jobqueue's base Job)."""
    from dask_jobqueue.core import Job

    job_cls = _cluster_class(kind).job_cls
    names: set[str] = set()
    for fn in (job_cls.__init__, Job.__init__):
        names |= {
            p.name
            for p in inspect.signature(fn).parameters.values()
            if p.kind is p.KEYWORD_ONLY or p.kind is p.POSITIONAL_OR_KEYWORD
        }
    names |= {"scheduler_options"}  # a cluster option, not a job's
    return names - {"self", "scheduler", "name", "config_name"}


def job_kwargs(kind: str, options: BatchOptions) -> dict[str, Any]:
    """The keyword arguments of dask-jobqueue's cluster class for ``options``.

    One thread per worker process (``processes`` defaults to ``cores``), and the BLAS pin and
    the profiler's switch first in the job's prologue.
    """
    kw: dict[str, Any] = dict(options.extra)
    for key in ("cores", "memory", "walltime", "queue", "processes"):
        value = getattr(options, key)
        if value is not None:
            kw[key] = value
    if "processes" not in kw and options.cores is not None:
        kw["processes"] = options.cores
    prologue = list(kw.get("job_script_prologue") or [])
    kw["job_script_prologue"] = [BLAS_PROLOGUE, PROFILER_PROLOGUE, *prologue]
    return kw


def _missing_size(kind: str, exc: ValueError) -> SweepError:
    if "cores and memory" in str(exc):
        return SweepError(
            f"--cluster {kind} needs --cluster-cores and --cluster-memory (or cores and memory "
            "in --cluster-config, or in dask's jobqueue configuration)"
        )
    return SweepError(f"--cluster {kind}: {exc}")


def job_script(kind: str, options: BatchOptions) -> str:
    """The script each job would run, with a placeholder scheduler address; submits nothing.

    Raises:
        SweepError: dask-jobqueue is missing, or rejects the options (no cores or memory, a bad
            memory size, ...).
    """
    cls = _cluster_class(kind)
    kw = job_kwargs(kind, options)
    kw.pop("scheduler_options", None)
    try:
        # what dask-jobqueue's own ``cluster.job_script()`` builds, minus the scheduler it starts
        return cls.job_cls(PLACEHOLDER_ADDRESS, name="dummy-name", **kw).job_script()
    except ValueError as exc:
        raise _missing_size(kind, exc) from None


def start_batch_cluster(kind: str, options: BatchOptions) -> Any:
    """Start the scheduler (in this process) and submit ``options.jobs`` jobs.

    Returns:
        The dask-jobqueue cluster; close it to cancel the jobs.

    Raises:
        SweepError: as :func:`job_script`.
    """
    cls = _cluster_class(kind)
    try:
        cluster = cls(**job_kwargs(kind, options))
    except ValueError as exc:
        raise _missing_size(kind, exc) from None
    cluster.scale(jobs=options.jobs)
    return cluster
