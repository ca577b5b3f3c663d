"""swarm sweep --cluster: a real Dask scheduler and workers (Dask's own CLIs on loopback), the
rows they give against the local pool's, SIGKILL of a worker and of the driver, the deadline,
scenario files that only the driver can open, and the SLURM/PBS job scripts."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

pytest.importorskip("distributed")

from scenarios import load_scenario
from scenarios.loader import dumps_scenario
from swarm.cli import main
from swarm.mission.result import RUN_IDENTITY_FIELDS, WALL_TIME_FIELDS
from swarm.sweep.cluster import DaskExecutor, parse_cluster
from swarm.sweep.execute import LocalPool, run_sweep
from swarm.sweep.grid import Sweep, SweepError, expand
from swarm.sweep.table import RESULTS_CSV

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
NOT_COMPARED = WALL_TIME_FIELDS | RUN_IDENTITY_FIELDS | {"row_wall_s"}
"""Cells that differ between two runs of one seeded mission wherever it runs."""


@dataclass
class DaskProcesses:
    """``dask scheduler`` and ``dask worker`` processes, each in its own process group."""

    address: str = ""
    scheduler: subprocess.Popen | None = None
    workers: list[subprocess.Popen] = field(default_factory=list)

    def kill_worker(self, i: int) -> None:
        os.killpg(self.workers[i].pid, signal.SIGKILL)  # its nanny and its worker: a lost host
        self.workers[i].wait(10)

    def stop(self) -> None:
        for proc in [*self.workers, self.scheduler]:
            if proc is not None and proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)


def _env() -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env["DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES"] = "1"  # as docs/cli.md advises
    env["DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION"] = "1.0"
    return env


def _wait_for_workers(address: str, n: int) -> None:
    from distributed import Client

    with Client(address, timeout=30, set_as_default=False) as client:
        client.wait_for_workers(n, timeout=60)


@pytest.fixture
def dask_processes(tmp_path: Path) -> Iterator[DaskProcesses]:
    """A scheduler and two single-threaded workers on loopback, started with Dask's CLIs; the
    workers run in a directory of their own (relative scenario paths do not resolve there)."""
    procs = DaskProcesses()
    sched_file = tmp_path / "scheduler.json"
    worker_dir = tmp_path / "worker-cwd"
    worker_dir.mkdir()
    common = {"env": _env(), "start_new_session": True, "stderr": subprocess.DEVNULL}
    try:
        procs.scheduler = subprocess.Popen(
            [
                *(BIN / "dask", "scheduler", "--host", "127.0.0.1", "--port", "0"),
                *("--no-dashboard", "--dashboard-address", "127.0.0.1:0"),
                *("--scheduler-file", str(sched_file)),
            ],
            **common,
        )
        deadline = time.monotonic() + 30
        while not sched_file.exists() or not sched_file.read_text().strip():
            assert time.monotonic() < deadline, "the scheduler wrote no scheduler file in 30 s"
            time.sleep(0.05)
        procs.address = json.loads(sched_file.read_text())["address"]
        for i in range(2):
            procs.workers.append(
                subprocess.Popen(
                    [
                        *(BIN / "dask", "worker", procs.address, "--nthreads", "1"),
                        *("--nworkers", "1", "--name", f"w{i}", "--no-dashboard"),
                        *("--host", "127.0.0.1"),
                    ],
                    cwd=worker_dir,
                    **common,
                )
            )
        _wait_for_workers(procs.address, 2)
        yield procs
    finally:
        procs.stop()


def _rows(out: Path) -> list[dict[str, str]]:
    with (out / RESULTS_CSV).open(newline="") as f:
        return list(csv.DictReader(f))


def _comparable(rows: list[dict[str, str]]) -> dict[str, dict[str, str]]:
    return {r["run_key"]: {k: v for k, v in r.items() if k not in NOT_COMPARED} for r in rows}


def _scenario_file(directory: Path) -> str:
    """A scenario file under ``directory``, returned as a path relative to it."""
    text = dumps_scenario(load_scenario("smoke").with_overrides(alpha=0.3))
    (directory / "mine.toml").write_text(text)
    return "mine.toml"


# -- the same rows as the local pool ----------------------------------------------------------


@pytest.mark.slow
def test_rows_match_the_local_pool_and_scenario_files_travel_as_content(
    dask_processes: DaskProcesses, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    driver = tmp_path / "driver"
    driver.mkdir()
    monkeypatch.chdir(driver)  # mine.toml exists here only, not in the workers' directory
    path = _scenario_file(driver)
    sweep = Sweep.parse({"scenarios": ["smoke", path], "seeds": "0-2", "t_max_s": 30})
    pool = run_sweep(sweep, tmp_path / "pool", executor=LocalPool(2), progress=False)
    dask = run_sweep(
        sweep,
        tmp_path / "dask",
        executor=DaskExecutor(parse_cluster(dask_processes.address)),
        progress=False,
    )
    assert (pool.ran, pool.failed) == (dask.ran, dask.failed) == (6, 0)
    assert _comparable(_rows(tmp_path / "dask")) == _comparable(_rows(tmp_path / "pool"))
    assert {r["spec_scenario"] for r in _rows(tmp_path / "dask")} == {"smoke", "mine.toml"}
    session = json.loads((tmp_path / "dask" / "sweep.json").read_text())["sessions"][-1]
    ex = session["executor"]
    assert (ex["kind"], ex["address"], ex["workers_at_start"]) == (
        "dask",
        dask_processes.address,
        2,
    )
    assert sum(w["missions"] for w in ex["ran_on"]) == 6
    assert {w["name"] for w in ex["ran_on"]} <= {"w0", "w1"}
    pool_session = json.loads((tmp_path / "pool" / "sweep.json").read_text())["sessions"][-1]
    assert pool_session["executor"] == {"kind": "local-pool", "jobs": 2}
    # the workers, started by hand with Dask's defaults, were set up by the sweep's plugin
    assert set(_worker_state(dask_processes.address).values()) == {(1, False)}


def _state(dask_worker) -> tuple[int, bool]:
    from threadpoolctl import threadpool_info

    blas = max(i["num_threads"] for i in threadpool_info())
    return blas, dask_worker.periodic_callbacks["profile"].is_running()


def _worker_state(address: str) -> dict[str, tuple[int, bool]]:
    """(BLAS threads, statistical profiler running) in each worker."""
    from distributed import Client

    with Client(address, timeout=30, set_as_default=False) as client:
        return {k: tuple(v) for k, v in client.run(_state).items()}


# -- SIGKILL ----------------------------------------------------------------------------------


def _start_driver(out: Path, address: str, seeds: str) -> subprocess.Popen:
    argv = ["sweep", "--scenario", "case2", "--seeds", seeds, "--t-max", "40"]
    argv += ["--cluster", address, "--out", str(out), "--quiet", "--no-plot"]
    return subprocess.Popen(
        [sys.executable, "-m", "swarm.cli", *argv],
        env=_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )


def _wait_rows(out: Path, n: int, proc: subprocess.Popen) -> None:
    csv_path = out / RESULTS_CSV
    deadline = time.monotonic() + 60
    while not (csv_path.exists() and csv_path.read_bytes().count(b"\n") >= n + 1):
        if proc.poll() is not None:
            pytest.fail(f"the sweep ended early: {proc.stderr.read().decode()}")
        if time.monotonic() > deadline:
            pytest.fail(f"the sweep wrote fewer than {n} rows in 60 s")
        time.sleep(0.02)


def _keys(seeds: range) -> list[str]:
    return sorted(f"case2|bayes-swarm|adef|ndef|s{i}|t40|f:-" for i in seeds)


@pytest.mark.slow
def test_a_killed_worker_loses_and_duplicates_nothing(
    dask_processes: DaskProcesses, tmp_path: Path
) -> None:
    out = tmp_path / "sweep"
    proc = _start_driver(out, dask_processes.address, "0-11")
    try:
        _wait_rows(out, 2, proc)
        dask_processes.kill_worker(0)  # mid-mission: each worker is always busy
        assert proc.wait(120) == 0, proc.stderr.read().decode()
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
    rows = _rows(out)
    assert sorted(r["run_key"] for r in rows) == _keys(range(12))  # every run key exactly once
    assert {r["status"] for r in rows} == {"ok"}  # the lost mission ran again on w1
    ex = json.loads((out / "sweep.json").read_text())["sessions"][-1]["executor"]
    assert "w1" in {w["name"] for w in ex["ran_on"]}


@pytest.mark.slow
def test_resume_after_the_driver_is_killed(dask_processes: DaskProcesses, tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    proc = _start_driver(out, dask_processes.address, "0-11")
    try:
        _wait_rows(out, 2, proc)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)
    n_before = len(_rows(out))
    assert 2 <= n_before < 12, "the kill came too late to test resuming"
    with (out / RESULTS_CSV).open("a") as f:  # a write torn by the kill
        f.write("case2|bayes-swarm|adef|ndef|s11|t40|f:-,ok,,1")
    sweep = Sweep.parse({"scenarios": ["case2"], "seeds": "0-11", "t_max_s": 40})
    executor = DaskExecutor(parse_cluster(dask_processes.address))
    s = run_sweep(sweep, out, executor=executor, progress=False)
    assert (s.skipped, s.ran, s.failed) == (n_before, 12 - n_before, 0)
    rows = _rows(out)
    assert sorted(r["run_key"] for r in rows) == _keys(range(12))
    assert {r["status"] for r in rows} == {"ok"}


# -- a LocalCluster: dying and stuck missions -------------------------------------------------


def test_a_mission_that_kills_its_worker_is_one_failed_row(tmp_path: Path) -> None:
    from tests.swarm.sweep_workers import CRASHING_SEED, crash_on_one_seed

    runs = expand(Sweep.parse({"scenarios": ["case2"], "seeds": "0-5"}))
    rows: list[tuple[str, dict[str, str]]] = []
    executor = DaskExecutor(parse_cluster("local:2"), task_fn=crash_on_one_seed)
    executor.run(runs, 60.0, lambda run, row: rows.append((run.run_key, row)))
    keys = [k for k, _ in rows]
    assert sorted(keys) == sorted(r.run_key for r in runs)
    status = {k: row["status"] for k, row in rows}
    bad = next(r.run_key for r in runs if r.seed == CRASHING_SEED)
    assert status.pop(bad) == "failed" and set(status.values()) == {"ok"}
    assert dict(rows)[bad]["error"].startswith("KilledWorker: the mission's worker died 2 times")


@pytest.mark.slow
def test_a_stuck_mission_restarts_its_worker_at_the_deadline() -> None:
    from tests.swarm.sweep_workers import STUCK_SEED, stuck_on_one_seed

    runs = expand(Sweep.parse({"scenarios": ["case2"], "seeds": "0-3"}))
    rows: list[tuple[str, dict[str, str]]] = []
    executor = DaskExecutor(parse_cluster("local:2"), grace_s=1.0, task_fn=stuck_on_one_seed)
    t0 = time.monotonic()
    executor.run(runs, 1.0, lambda run, row: rows.append((run.run_key, row)))
    assert time.monotonic() - t0 < 60.0  # two deadlines of 2 s and two restarts; not 600 s
    status = {k: row["status"] for k, row in rows}
    assert sorted(status) == sorted(r.run_key for r in runs)
    bad = next(r.run_key for r in runs if r.seed == STUCK_SEED)
    assert status.pop(bad) == "failed" and set(status.values()) == {"ok"}
    assert "restarted after 2 s (also when the mission ran again)" in dict(rows)[bad]["error"]
    assert len(executor.describe()["restarted"]) == 2


def test_the_deadline_runs_from_the_start_not_from_the_queue() -> None:
    from tests.swarm.sweep_workers import half_a_second

    # One worker, one mission running and one queued: each queued mission waits 0.5 s and runs
    # 0.5 s, past the 0.8 s limit if its clock started when it was submitted.
    runs = expand(Sweep.parse({"scenarios": ["case2"], "seeds": "0-3"}))
    rows: list[dict[str, str]] = []
    executor = DaskExecutor(parse_cluster("local:1"), grace_s=0.4, task_fn=half_a_second)
    executor.run(runs, 0.4, lambda run, row: rows.append(row))
    assert [r["status"] for r in rows] == ["ok"] * 4
    assert "restarted" not in executor.describe()


def test_a_sweep_with_nothing_left_to_run_closes_its_cluster(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import threading

    argv = ["sweep", "--scenario", "smoke", "--out", str(tmp_path), "--quiet", "--no-plot"]
    assert main([*argv, "--jobs", "0"]) == 0
    capsys.readouterr()
    assert main([*argv, "--cluster", "local:1"]) == 0  # started in the background, then closed
    assert "0 run, 1 already done" in capsys.readouterr().err
    assert not [t for t in threading.enumerate() if t.name == "swarm-dask-open"]
    assert len(_rows(tmp_path)) == 1


# -- the command line and the batch job scripts -----------------------------------------------


def test_slurm_job_script_from_flags_over_the_config_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    conf = tmp_path / "cluster.toml"
    conf.write_text(
        'cores = 2\nmemory = "4GB"\nwalltime = "00:30:00"\n'
        'job_script_prologue = ["source /opt/swarm/bin/activate"]\n'
        '[slurm]\nqueue = "short"\naccount = "swarm-lab"\n[pbs]\nqueue = "workq"\n'
    )
    argv = ["sweep", "--cluster", "slurm", "--cluster-config", str(conf), "--print-job-script"]
    assert main([*argv, "--cluster-cores", "4", "--cluster-memory", "8GB"]) == 0
    script = capsys.readouterr().out
    for line in [
        "#SBATCH -p short",
        "#SBATCH -A swarm-lab",
        "#SBATCH --cpus-per-task=4",  # the flag, not the file's 2
        "#SBATCH --mem=8G",
        "#SBATCH -t 00:30:00",  # the file's, no flag given
        "export OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1",
        "export DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False",
        "source /opt/swarm/bin/activate",
    ]:
        assert line in script.splitlines(), line
    worker = next(line for line in script.splitlines() if "distributed.cli.dask_worker" in line)
    assert "--nthreads 1" in worker and "--nworkers 4" in worker  # one thread per process
    assert script.index("OPENBLAS") < script.index("dask_worker")


def test_pbs_job_script(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["sweep", "--cluster", "pbs", "--cluster-cores", "1", "--cluster-memory", "2GB"]
    assert main([*argv, "--cluster-queue", "workq", "--print-job-script"]) == 0
    script = capsys.readouterr().out
    assert "#PBS -q workq" in script and "--nthreads 1" in script


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--cluster", "local:0"], "--cluster local:N needs N >= 1"),
        (["--cluster", "http://host:8786"], "--cluster must be tcp://HOST:PORT"),
        (["--cluster-cores", "4"], "--cluster-cores goes with --cluster slurm"),
        (["--cluster", "local:2", "--print-job-script"], "--print-job-script goes with"),
        (["--cluster", "local:2", "--jobs", "2"], "--jobs (the local pool) or --cluster"),
        (["--cluster", "slurm", "--print-job-script"], "needs --cluster-cores and --cluster-mem"),
        (
            ["--cluster", "slurm", "--cluster-cores", "2", "--cluster-memory", "lots"],
            "--cluster slurm: ",
        ),
    ],
)
def test_cluster_flags_bad_input_is_one_error_line(
    argv: list[str], match: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    full = ["sweep", "--scenario", "smoke", *argv, "--out", str(tmp_path), "--quiet"]
    if "slurm" in argv and "--print-job-script" not in argv:
        full.append("--print-job-script")
    assert main(full) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and match in err and err.count("\n") == 1


def test_unknown_option_in_the_cluster_config(tmp_path: Path) -> None:
    from swarm.sweep.jobqueue import BatchOptions

    conf = tmp_path / "cluster.toml"
    conf.write_text('cores = 2\nmemory = "4GB"\nwaltime = "01:00:00"\n')
    with pytest.raises(SweepError, match="unknown slurm option 'waltime'; did you mean 'walltime'"):
        BatchOptions.from_sources("slurm", {}, conf)


def test_dask_is_imported_only_for_a_cluster() -> None:
    code = (
        "import sys; import swarm.sweep, swarm.cli.sweep; "
        "print('distributed' in sys.modules, 'dask' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    )
    assert out.stdout.split() == ["False", "False"]


def test_an_unreachable_scheduler_is_one_error_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import swarm.sweep.cluster as cluster

    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 1.0)
    argv = ["sweep", "--scenario", "smoke", "--cluster", "tcp://127.0.0.1:1", "--no-plot"]
    assert main([*argv, "--out", str(tmp_path), "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("error: cannot reach the Dask scheduler at tcp://127.0.0.1:1")
