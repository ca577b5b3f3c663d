"""Sweeps on a Dask cluster: :class:`DaskExecutor`, the second sweep executor.

``swarm sweep --cluster ADDRESS`` runs the missions on Dask distributed workers instead of the
local process pool; everything else (the CSV, resume, the progress bar, ``sweep.json``) stays in
:func:`swarm.sweep.execute.run_sweep`, on the driver, the only writer of the table. The cluster:

- ``tcp://HOST:PORT`` (or ``tls://``): an existing scheduler (``dask scheduler`` and
  ``dask worker`` started by hand, on any hosts);
- ``local:N``: a ``LocalCluster`` of N single-threaded worker processes on this machine;
- ``slurm`` / ``pbs``: batch jobs through dask-jobqueue (:mod:`swarm.sweep.jobqueue`).

How the driver keeps the pool's guarantees:

- one task per mission (``Client.submit``, ``pure=False``), as many running as the workers have
  threads and, where the scheduler's ``worker-saturation`` is 1 (clusters this module starts;
  ``dask scheduler`` as docs/cli.md says), as many again queued in the scheduler, so a worker
  goes on at once; a row comes back (and is flushed) as each mission ends; a mission's
  driver-side clock starts when its worker reports that it started it;
- a worker that dies: Dask runs its mission again elsewhere; one that kills ``allowed_failures
  + 1`` workers (clusters this module starts: 1, so two tries like the pool) ends as a
  ``KilledWorker`` failed row. The driver writes a run key at most once whatever Dask reports;
- the per-mission timeout: ``run_one``'s own limit applies in the worker; a mission still running
  ``timeout + grace`` after it started (stuck in C code, where nothing in its thread can stop
  it) is cancelled, its worker restarted (a worker without a nanny is ended), and it runs once
  more; stuck again, it is a failed row;
- a scenario given as a path is read on the driver and sent as content
  (``Scenario.model_dump``), so workers need only the installed package; the run spec, and so
  its run key and ``spec_scenario`` cell, are sent unchanged;
- every worker pins one BLAS thread (a worker plugin, and the environment of the workers this
  module starts) and gets glibc's usual malloc thresholds back from Dask's memory-trimming
  setting, which made missions ~20 % slower (:func:`prepare_worker_process`), and has its
  statistical profiler off, which can deadlock a mission on Python 3.11 (:func:`stop_profiler`).

This module imports ``distributed``: import it only when a cluster is asked for (the ``cluster``
extra); ``swarm sweep --cluster`` says what to install when it is missing.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import os
import re
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from queue import Empty, Queue
from typing import Any

import dask
from distributed import Client, LocalCluster
from distributed.diagnostics.plugin import WorkerPlugin

from swarm.errors import PartLost, SweepError
from swarm.sweep.execute import WATCHDOG_GRACE_S, RowFn, run_one
from swarm.sweep.grid import RunSpec
from swarm.sweep.table import cell, spec_cells

__all__ = [
    "ALLOWED_FAILURES",
    "ClusterSpec",
    "DaskExecutor",
    "SweepWorkerSetup",
    "mission_task",
    "parse_cluster",
    "prepare_worker_process",
    "scenario_contents",
    "stop_profiler",
]

log = logging.getLogger(__name__)

ALLOWED_FAILURES = 1
"""Workers a mission may kill before it is a failed row, on the clusters this module starts (an
existing scheduler keeps its own ``distributed.scheduler.allowed-failures``, default 3)."""
WORKER_SATURATION = 1.0
"""Tasks a worker holds per thread, on the clusters this module starts (Dask's default 1.1 lets
a single-threaded worker hold two, and a worker that dies then charges both missions)."""
CONNECT_TIMEOUT_S = 30.0
"""How long the driver tries to reach an existing scheduler."""
POLL_S = 5.0
"""The longest the driver waits between looks at the cluster (new workers, deadlines)."""
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
"""glibc's ``mallopt`` parameter numbers (``malloc.h``)."""
RESTART_TIMEOUT_S = 30.0
"""How long a nanny may take to end a stuck worker's process."""
SOLO_TRIES = 2
"""A mission that runs past its deadline is tried this many times in all."""

_ADDRESS = re.compile(r"(tcp|tls)://[^\s/:]+(:\d{1,5})?|(tcp|tls)://\[[0-9a-fA-F:]+\](:\d{1,5})?")


@dataclass(frozen=True)
class ClusterSpec:
    """A parsed ``--cluster`` value.

    Attributes:
        kind: ``address`` (an existing scheduler), ``local``, ``slurm`` or ``pbs``.
        address: the scheduler's address, for ``address``.
        workers: the number of worker processes, for ``local``.
    """

    kind: str
    address: str | None = None
    workers: int | None = None

    def __str__(self) -> str:
        if self.kind == "address":
            return str(self.address)
        return f"local:{self.workers}" if self.kind == "local" else self.kind


def parse_cluster(text: str) -> ClusterSpec:
    """Parse ``tcp://HOST:PORT``, ``local:N``, ``local`` (a worker per core), ``slurm``, ``pbs``.

    Raises:
        SweepError: anything else, naming what was expected.
    """
    value = text.strip()
    if value in ("slurm", "pbs"):
        return ClusterSpec(value)
    if value == "local":
        return ClusterSpec("local", workers=os.cpu_count() or 1)
    if value.startswith("local:"):
        n = value.removeprefix("local:")
        if not n.isdigit() or int(n) < 1:
            raise SweepError(f"--cluster local:N needs N >= 1 worker processes (got {text!r})")
        return ClusterSpec("local", workers=int(n))
    if _ADDRESS.fullmatch(value):
        return ClusterSpec("address", address=value)
    raise SweepError(
        f"--cluster must be tcp://HOST:PORT (a running 'dask scheduler'), local:N, slurm or pbs "
        f"(got {text!r})"
    )


# -- in the worker ---------------------------------------------------------------------------


def prepare_worker_process() -> None:
    """One BLAS/OpenMP thread, and glibc's malloc thresholds back to their usual ceilings.

    Dask's nanny starts each worker with ``MALLOC_TRIM_THRESHOLD_=65536`` (so freed memory goes
    back to the OS at once and its memory accounting stays close), which also stops glibc from
    raising its mmap threshold: every array over 128 KiB is then a fresh ``mmap`` and its page
    faults. Missions allocate many such arrays: a case2 mission took 0.46 s with that setting
    against 0.38 s without, in one process here. ``mallopt`` to glibc's own dynamic ceilings
    (32 MiB mmap threshold, twice that for trimming) gives the 0.38 s back, whoever started the
    worker. Not glibc (macOS, musl): nothing to do.
    """
    from agents.blas import pin_one_blas_thread

    pin_one_blas_thread()
    mallopt = _mallopt()
    if mallopt is not None:
        mallopt(M_MMAP_THRESHOLD, 32 << 20)
        mallopt(M_TRIM_THRESHOLD, 64 << 20)


@functools.cache
def _mallopt() -> Callable[[int, int], int] | None:
    import ctypes

    try:
        return ctypes.CDLL(None).mallopt  # this process's own symbols, libc's among them
    except (OSError, AttributeError):
        return None


def stop_profiler(worker: Any, wait_s: float = 0.0) -> None:
    """Stop the worker's statistical profiler, in its event loop.

    Every 10 ms it calls ``sys._current_frames()``, which on Python 3.11 can deadlock a process
    whose other threads start threads, as a mission does (CPython issue 106883: a garbage
    collection inside it runs finalizers while the thread-state lock is held). A sweep here hung
    that way: the worker's loop in ``trigger_profile``, the mission in ``Thread.start``. Only
    the dashboard's profile page needs it.

    Args:
        worker: the Dask worker.
        wait_s: from a task thread, wait up to this long for the loop to have stopped it (never
            from the loop itself, which would wait for itself).
    """
    callbacks = getattr(worker, "periodic_callbacks", {})
    running = [callbacks[n] for n in ("profile", "profile-cycle") if n in callbacks]
    if not any(pc.is_running() for pc in running):
        return
    stopped = threading.Event()

    def stop() -> None:
        for pc in running:
            pc.stop()
        stopped.set()

    worker.loop.add_callback(stop)
    if wait_s > 0:
        stopped.wait(wait_s)


class SweepWorkerSetup(WorkerPlugin):
    """Runs :func:`prepare_worker_process` and :func:`stop_profiler` in every worker, including
    those that join later or restart."""

    name = "swarm-sweep-worker-setup"

    def setup(self, worker: Any) -> None:
        prepare_worker_process()
        stop_profiler(worker)


def mission_task(
    run: dict[str, Any],
    scenario: dict[str, Any] | None,
    timeout_s: float,
    fn: Callable[..., dict[str, str]] = run_one,
    topic: str | None = None,
) -> tuple[dict[str, str], dict[str, str]]:
    """One mission in a Dask worker: ``(its row, {"address", "name"} of the worker)``.

    Args:
        run: the run spec's ``model_dump()``.
        scenario: the scenario's content when ``run["scenario"]`` is a path, else ``None``.
        timeout_s: the mission's wall-time limit.
        fn: what runs the mission (``run_one``; tests pass stand-ins).
        topic: where to log ``{"key", "worker"}`` as the mission starts (the driver's deadline
            clock starts then).
    """
    from distributed import get_worker

    worker = get_worker()
    if topic is not None:
        worker.log_event(topic, {"key": worker.get_current_task(), "worker": worker.address})
    prepare_worker_process()  # cheap and idempotent; the plugin may not have run yet
    stop_profiler(worker, wait_s=1.0)  # a restarted worker has it running again
    row = fn(run, timeout_s) if scenario is None else fn(run, timeout_s, scenario=scenario)
    return row, {"address": str(worker.address), "name": str(worker.name)}


def scenario_contents(runs: list[RunSpec]) -> dict[str, dict[str, Any]]:
    """The content of every scenario named by path in ``runs``, read here, on the driver.

    Built-in names stay names: workers have the same package. A path becomes the validated
    scenario's JSON, which workers rebuild with ``Scenario.model_validate``, exactly as a
    mission's spawned processes do.

    Raises:
        ScenarioError: a scenario file is missing or invalid.
    """
    from scenarios import builtin_names, load_scenario

    builtins = set(builtin_names())
    return {
        name: load_scenario(name).model_dump(mode="json")
        for name in dict.fromkeys(r.scenario for r in runs)
        if name not in builtins
    }


# -- on the driver ---------------------------------------------------------------------------


@dataclass
class _Tally:
    """What the workers did: missions per worker address, and the most workers seen at once."""

    ran_on: dict[str, dict[str, Any]] = field(default_factory=dict)
    workers_max: int = 0
    restarted: list[str] = field(default_factory=list)

    def count(self, worker: Mapping[str, str]) -> None:
        entry = self.ran_on.setdefault(
            worker["address"], {"address": worker["address"], "name": worker["name"]}
        )
        entry["missions"] = entry.get("missions", 0) + 1


class DaskExecutor:
    """Runs a sweep's missions on a Dask cluster (see the module's docstring).

    Args:
        cluster: the parsed ``--cluster`` value.
        batch: for ``slurm``/``pbs``, the jobs' :class:`swarm.sweep.jobqueue.BatchOptions`.
        grace_s: the driver-side deadline's margin over the mission timeout.
        task_fn: what a worker runs per mission (``run_one``; tests pass stand-ins).
    """

    def __init__(
        self,
        cluster: ClusterSpec,
        batch: Any = None,
        *,
        grace_s: float = WATCHDOG_GRACE_S,
        task_fn: Callable[..., dict[str, str]] = run_one,
    ) -> None:
        if cluster.kind in ("slurm", "pbs") and batch is None:
            from swarm.sweep.jobqueue import BatchOptions

            batch = BatchOptions()
        self.cluster = cluster
        self.batch = batch
        self.grace_s = grace_s
        self.task_fn = task_fn
        self._address: str | None = cluster.address
        self._workers_at_start: int | None = None
        self._tally = _Tally()
        self._opening: threading.Thread | None = None
        self._opened: _Opened | None = None
        self._open_error: BaseException | None = None
        self._cluster: Any = None

    def describe(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "kind": "dask",
            "cluster": str(self.cluster),
            "address": self._address,
            "workers_at_start": self._workers_at_start,
            "workers_max": self._tally.workers_max or None,
            "ran_on": sorted(self._tally.ran_on.values(), key=lambda w: w["address"]),
        }
        if self._tally.restarted:
            out["restarted"] = list(self._tally.restarted)
        if self.batch is not None:
            out["batch"] = self.batch.recorded()
        return out

    def start(self) -> DaskExecutor:
        """Begin connecting to the cluster (or starting it) in the background, so that its
        start-up overlaps the driver's own (checking the grid, reading the CSV); :meth:`run`
        waits for it. Optional: :meth:`run` starts it too. Idempotent.

        Returns:
            This executor.
        """
        if self._opening is None:
            self._open_error = None
            self._opening = threading.Thread(
                target=self._open_in_background, name="swarm-dask-open", daemon=True
            )
            self._opening.start()
        return self

    def close(self) -> None:
        """Close the client, and the cluster if this executor started it. Idempotent."""
        if self._opening is not None:
            self._opening.join()
            self._opening = None
        opened, self._opened = self._opened, None
        if opened is not None:
            opened.close()

    def run(self, todo: list[RunSpec], timeout_s: float, on_row: RowFn) -> None:
        """Run ``todo`` on the cluster, then close it (see :meth:`start`).

        Raises:
            PartLost: the scheduler is unreachable, or went away (rows so far are kept).
            SweepError: dask-jobqueue rejects the batch options.
        """
        contents = scenario_contents(todo)
        try:
            client = self._client()
            self._address = str(client.scheduler.address)
            self._workers_at_start = len(client.nthreads())
            _Stream(client, self, contents, timeout_s, on_row).run(todo)
        finally:
            self.close()

    def _client(self) -> Client:
        self.start()
        assert self._opening is not None
        self._opening.join()
        if self._open_error is not None:
            error, self._open_error = self._open_error, None
            self._opening = None
            raise error
        assert self._opened is not None
        return self._opened.client

    def _open_in_background(self) -> None:
        try:
            self._opened = self._open()
        except BaseException as exc:  # handed to the thread that waits for it
            self._open_error = exc

    def _open(self) -> _Opened:
        """A client of the cluster (started here for local/slurm/pbs), workers set up."""
        from agents.blas import pin_one_blas_thread

        pin_one_blas_thread()  # workers started here inherit the environment it sets
        spec = self.cluster
        stack = contextlib.ExitStack()
        try:
            stack.enter_context(_quiet_distributed())
            # read once, when the scheduler and the nannies are made
            with dask.config.set(
                {
                    "distributed.scheduler.allowed-failures": ALLOWED_FAILURES,
                    "distributed.scheduler.worker-saturation": WORKER_SATURATION,
                    "distributed.worker.profile.enabled": False,  # see stop_profiler
                }
            ):
                if spec.kind == "address":
                    try:
                        client = Client(
                            spec.address, timeout=CONNECT_TIMEOUT_S, set_as_default=False
                        )
                    except (OSError, TimeoutError) as exc:
                        raise PartLost(
                            f"cannot reach the Dask scheduler at {spec.address} within "
                            f"{CONNECT_TIMEOUT_S:g} s ({exc}); is 'dask scheduler' running there?"
                        ) from None
                else:
                    stack.enter_context(self._start_cluster())
                    client = Client(self._cluster, set_as_default=False)
            stack.enter_context(client)
            client.register_plugin(SweepWorkerSetup(), name=SweepWorkerSetup.name)
        except BaseException:
            stack.close()
            raise
        return _Opened(client, stack)

    @contextlib.contextmanager
    def _start_cluster(self) -> Iterator[None]:
        spec = self.cluster
        if spec.kind == "local":
            cluster = LocalCluster(
                n_workers=spec.workers,
                threads_per_worker=1,
                processes=True,
                # no dashboard; the scheduler's HTTP server (health, metrics) is started anyway,
                # so on a free port rather than 8787, where two sweeps would clash
                dashboard_address=":0",
                scheduler_kwargs={"dashboard": False},
                silence_logs=logging.ERROR,
            )
        else:
            from swarm.sweep.jobqueue import start_batch_cluster

            cluster = start_batch_cluster(spec.kind, self.batch)
        self._cluster = cluster
        try:
            with cluster:
                yield
        finally:
            self._cluster = None


@dataclass
class _Opened:
    """An open client and what closes it (and the cluster, if it was started here)."""

    client: Client
    stack: contextlib.ExitStack

    def close(self) -> None:
        self.stack.close()


@contextlib.contextmanager
def _quiet_distributed() -> Iterator[None]:
    """Dask's INFO chatter (every worker and client registering) only with ``swarm -v``."""
    logger = logging.getLogger("distributed")
    old = logger.level
    if logging.getLogger().getEffectiveLevel() >= logging.WARNING:
        logger.setLevel(logging.WARNING)
    try:
        yield
    finally:
        logger.setLevel(old)


class _Stream:
    """The driver's loop: keep every worker thread busy and one mission queued per thread, write
    rows as missions end, enforce the deadline, and turn what Dask reports into exactly one row
    per run.

    A mission's deadline runs from when a worker starts it: the task logs a start event on a
    topic of this session, which the scheduler forwards here (:meth:`_on_start`). The queued
    missions (waiting in the scheduler for a free thread) so have no clock yet, and a worker
    takes the next one without a round trip to the driver.
    """

    def __init__(
        self,
        client: Client,
        owner: DaskExecutor,
        contents: dict[str, dict[str, Any]],
        timeout_s: float,
        on_row: RowFn,
    ) -> None:
        self.client = client
        self.owner = owner
        self.contents = contents
        self.timeout_s = timeout_s
        self.limit_s = timeout_s + owner.grace_s
        self.on_row = on_row
        self.in_flight: dict[Any, RunSpec] = {}
        self.started: dict[str, tuple[float, str]] = {}  # task key -> (monotonic, worker)
        self.tries: dict[str, int] = {}
        self.done: Queue[Any] = Queue()  # futures that ended, put by Dask's callback thread
        self.topic = f"swarm-mission-start-{uuid.uuid4().hex}"
        self.queued_per_thread = 1 if _saturation(client) <= 1.0 else 0

    def run(self, todo: list[RunSpec]) -> None:
        queue = deque(todo)
        self.client.subscribe_topic(self.topic, self._on_start)
        try:
            while queue or self.in_flight:
                threads = self._threads()
                while queue and len(self.in_flight) < max(
                    1, threads * (1 + self.queued_per_thread)
                ):
                    self._submit(queue.popleft())
                deadline = self._deadline()
                wait_s = min(POLL_S, max(0.0, deadline - time.monotonic()))
                with contextlib.suppress(Empty):
                    self._finish(self.done.get(timeout=wait_s), queue)
                    while True:  # every other mission that ended meanwhile
                        self._finish(self.done.get_nowait(), queue)
                if time.monotonic() >= self._deadline():
                    self._overdue(queue)
        except OSError as exc:  # CommClosedError too: the scheduler is gone
            raise PartLost(f"lost the Dask scheduler at {self.owner._address} ({exc})") from None
        finally:
            for fut in self.in_flight:
                fut.cancel()
            with contextlib.suppress(Exception):
                self.client.unsubscribe_topic(self.topic)

    def _on_start(self, event: tuple[float, Any]) -> None:
        """A worker started a mission (in the client's event-loop thread)."""
        msg = event[1]
        self.started[msg["key"]] = (time.monotonic(), msg["worker"])

    def _deadline(self) -> float:
        starts = [self.started[f.key][0] for f in self.in_flight if f.key in self.started]
        return min(starts, default=math.inf) + self.limit_s

    def _threads(self) -> int:
        nthreads = self.client.nthreads()
        self.owner._tally.workers_max = max(self.owner._tally.workers_max, len(nthreads))
        return sum(nthreads.values())

    def _submit(self, run: RunSpec) -> None:
        fut = self.client.submit(
            mission_task,
            run.model_dump(),
            self.contents.get(run.scenario),
            self.timeout_s,
            self.owner.task_fn,
            self.topic,
            key=f"mission-{uuid.uuid4().hex}",
            pure=False,
        )
        self.in_flight[fut] = run
        fut.add_done_callback(self.done.put)
        self.tries[run.run_key] = self.tries.get(run.run_key, 0) + 1

    def _finish(self, fut: Any, queue: deque[RunSpec]) -> None:
        from distributed.scheduler import KilledWorker

        run = self.in_flight.pop(fut, None)
        self.started.pop(fut.key, None)
        if run is None:
            return
        if fut.status == "cancelled":
            if self.client.status != "running":
                raise PartLost(f"lost the Dask scheduler at {self.owner._address}")
            # The scheduler forgot it (e.g. it restarted): run it again, a bounded number of times.
            if self.tries[run.run_key] < SOLO_TRIES:
                queue.appendleft(run)
                return
            self.on_row(run, _failed(run, "CancelledError: the Dask scheduler dropped the task"))
            return
        try:
            row, worker = fut.result()
        except KilledWorker as exc:
            n = exc.allowed_failures + 1
            row = _failed(run, f"KilledWorker: the mission's worker died {n} times ({exc.task})")
        except Exception as exc:  # the task could not run (unpicklable, import error in worker)
            row = _failed(run, f"{type(exc).__name__}: {exc}")
        else:
            self.owner._tally.count(worker)
        self.on_row(run, row)

    def _overdue(self, queue: deque[RunSpec]) -> None:
        """Cancel each mission past its deadline and restart its worker; run it once more."""
        now = time.monotonic()
        late = [
            f
            for f in self.in_flight
            if f.key in self.started and now - self.started[f.key][0] >= self.limit_s
        ]
        if not late:
            return
        where = {key: addr for addr, keys in self.client.processing().items() for key in keys}
        for fut in late:
            addr = self.started[fut.key][1]
            if where.get(fut.key) != addr:  # its worker died and Dask moved it: a start is due
                del self.started[fut.key]
                continue
            run = self.in_flight.pop(fut)
            del self.started[fut.key]
            fut.cancel()
            log.error("%s ran past %.0f s; restarting worker %s", run.run_key, self.limit_s, addr)
            self.owner._tally.restarted.append(addr)
            _restart_worker(self.client, addr)
            if self.tries[run.run_key] < SOLO_TRIES:
                queue.appendleft(run)
            else:
                msg = (
                    f"MissionTimeout: the mission's worker was restarted after {self.limit_s:g} s "
                    f"(also when the mission ran again)"
                )
                self.on_row(run, _failed(run, msg))


def _restart_worker(client: Client, addr: str) -> None:
    """Have ``addr``'s nanny kill and restart its process (a worker without one is ended).

    Through the nanny, a separate process, so it works even if the mission holds the GIL. The
    scheduler's own handler, as ``Client.restart_workers`` calls it, but without waiting for the
    worker to come back: Dask counts all workers for that, so with a second restart in flight
    it can wait out its whole timeout; the sweep needs only the other workers meanwhile.
    """
    try:
        client.sync(
            client.scheduler.restart_workers,
            workers=[addr],
            timeout=RESTART_TIMEOUT_S,
            wait_for_workers=False,
            on_error="return",
            stimulus_id=f"swarm-sweep-deadline-{time.time()}",
        )
    except TypeError:  # a scheduler without those options
        with contextlib.suppress(Exception):
            client.restart_workers([addr], timeout=RESTART_TIMEOUT_S, raise_for_error=False)
    except Exception as exc:  # gone already: nothing left to stop
        log.warning("could not restart worker %s: %s", addr, exc)


def _saturation(client: Client) -> float:
    """The scheduler's ``worker-saturation``. Missions are queued ahead only where it is at most
    1: the scheduler then keeps them until a thread is free, where above 1 it would hand a busy
    worker a second mission, which its death would charge too (and ``inf`` queues nothing)."""
    try:  # a lambda, pickled by value: the scheduler need not have this package
        return float(
            client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.WORKER_SATURATION)
        )
    except Exception:  # an old or locked-down scheduler: do not queue ahead
        return math.inf


def _failed(run: RunSpec, error: str) -> dict[str, str]:
    return {**spec_cells(run), "status": "failed", "error": cell(error)}
