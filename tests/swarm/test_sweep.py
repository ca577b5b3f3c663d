"""swarm sweep: pure expansion, ranges, the CSV schema, resume after SIGKILL, failed rows, CLI."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from swarm.cli import main
from swarm.mission.result import MissionResult, package_version
from swarm.sweep.execute import mission_spec_for, run_sweep
from swarm.sweep.grid import (
    Sweep,
    SweepError,
    SweepGrid,
    expand,
    expand_fault_grid,
    load_sweep_file,
    parse_float_range,
    parse_int_range,
)
from swarm.sweep.studies import BASELINES, CASES, STUDIES, study
from swarm.sweep.table import COLUMNS, RESULTS_CSV, load_results, repair_csv

ROOT = Path(__file__).resolve().parents[2]


# -- ranges ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("0:1:0.1", [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]),
        ("0:0.1:0.02,0.4", [0.0, 0.02, 0.04, 0.06, 0.08, 0.1, 0.4]),
        ("0.4", [0.4]),
        ("0,0.5,0.5,1", [0.0, 0.5, 1.0]),
        ("0.1:0.35:0.1", [0.1, 0.2, 0.3]),
    ],
)
def test_float_ranges_are_exact(text: str, expected: list[float]) -> None:
    assert parse_float_range(text) == expected  # exact: 0.3, never 0.30000000000000004


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("0:1:0", "step must be > 0"),
        ("1:0:0.1", "stop must be >= start"),
        ("0:1", "START:STOP:STEP"),
        ("abc", "'abc' is not a number"),
        ("", "empty range"),
        ("0:1:1e-9", "more than"),
        ("nan", "must be finite"),
        ("0:1e300:1e-10", "more than"),
        ("0:1e300:1e-300", "more than"),
    ],
)
def test_bad_float_ranges(text: str, match: str) -> None:
    with pytest.raises(SweepError, match=match):
        parse_float_range(text, "--alpha")


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("0-9", list(range(10))),
        ("2,5,10", [2, 5, 10]),
        ("0-2,7", [0, 1, 2, 7]),
        ("2:10:4", [2, 6, 10]),
    ],
)
def test_int_ranges(text: str, expected: list[int]) -> None:
    assert parse_int_range(text) == expected


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("9-0", "is empty"),
        ("x", "must be integers"),
        ("-1", "must be >= 0"),
        ("0-1000000000000", "more than"),  # refused before a list of 10^12 ints is built
    ],
)
def test_bad_int_ranges(text: str, match: str) -> None:
    with pytest.raises(SweepError, match=match):
        parse_int_range(text, "--seeds")


def test_fault_grid_is_a_product() -> None:
    assert expand_fault_grid(["loss=0,0.1", "range=5:10:5"]) == [
        ["loss=0", "range=5"],
        ["loss=0", "range=10"],
        ["loss=0.1", "range=5"],
        ["loss=0.1", "range=10"],
    ]
    with pytest.raises(SweepError, match="KEY=V1,V2"):
        expand_fault_grid(["loss"])


# -- expand ----------------------------------------------------------------------------------


def _grid() -> Sweep:
    return Sweep(
        grids=[
            SweepGrid(
                scenarios="case2,case4",
                policies=["bayes-swarm", "random-walk"],
                alphas="0:1:0.5",
                robots=[2, 5],
                seeds="0-2",
                fault_grid=["loss=0,0.3"],
            ),
            SweepGrid(scenarios=["case2"], alphas=[0.5], robots=[2], seeds=[1, 7], t_max_s=50),
        ]
    )


def test_expand_is_pure_and_deterministic() -> None:
    sweep = _grid()
    before = sweep.model_dump()
    a, b = expand(sweep), expand(_grid())
    assert a == b
    assert sweep.model_dump() == before
    keys = [r.run_key for r in a]
    assert len(keys) == len(set(keys))
    # 2 scenarios x (3 alphas + 1 for random-walk, which ignores alpha) x 2 sizes x 2 faults x 3
    # seeds, plus 2 runs of the second grid (distinct: they carry a time limit).
    assert len(a) == 2 * 4 * 2 * 2 * 3 + 2
    for r in a:
        assert f"|s{r.seed}|" in r.run_key
    assert a[0].run_key == "case2|bayes-swarm|a0|n2|s0|f:loss=0"
    assert a[-1].run_key == "case2|bayes-swarm|a0.5|n2|s7|t50|f:-"
    assert {r.alpha for r in a if r.policy == "random-walk"} == {None}


def test_expand_keeps_a_repeated_run_once() -> None:
    g = SweepGrid(scenarios=["smoke"], seeds="0-1")
    assert [r.run_key for r in expand(Sweep(grids=[g, g]))] == [r.run_key for r in expand(g)]


def test_grid_rejects_bad_values() -> None:
    with pytest.raises(SweepError, match=r"alphas: alpha must be in \[0, 1\] or 'auto' \(got 2\)"):
        Sweep.parse({"scenarios": ["case2"], "alphas": [2]})
    with pytest.raises(SweepError, match=r"alphas: alpha must be a number in \[0, 1\] or 'auto'"):
        Sweep.parse({"scenarios": ["case2"], "alphas": ["fast"]})
    with pytest.raises(SweepError, match=r"noise_std: noise_std must be a finite number >= 0"):
        Sweep.parse({"scenarios": ["case2"], "noise_std": [-0.1]})
    with pytest.raises(SweepError, match="unknown key 'alpah'"):
        Sweep.parse({"scenarios": ["case2"], "alpah": [0.1]})


def test_sweep_file(tmp_path: Path) -> None:
    f = tmp_path / "mine.toml"
    f.write_text(
        'study = "alpha"\nscenarios = ["case2"]\nseeds = "0-1"\n'
        '[[grid]]\nalphas = "0:0.2:0.1"\nrobots = [2]\n'
        '[[grid]]\nalphas = [0.4]\nrobots = "5,10"\nfaults = ["loss=0.1"]\n'
    )
    sweep = load_sweep_file(f)
    assert sweep.name == "mine" and sweep.study == "alpha"
    keys = [r.run_key for r in expand(sweep)]
    assert len(keys) == 3 * 2 + 2 * 2
    assert "case2|bayes-swarm|a0.4|n10|s1|f:loss=0.1" in keys
    f.write_text("scenarios = [\n")
    with pytest.raises(SweepError, match="not valid TOML"):
        load_sweep_file(f)


@pytest.mark.parametrize("name", sorted(STUDIES))
def test_studies_expand(name: str) -> None:
    full, quick = expand(study(name)), expand(study(name, quick=True))
    assert 0 < len(quick) < len(full)
    assert len({r.run_key for r in full}) == len(full)


def test_comparison_study_has_every_baseline_auto_and_the_fixed_alphas() -> None:
    runs = expand(study("comparison"))
    assert {r.scenario for r in runs} == set(CASES)
    assert {r.policy for r in runs} == {"bayes-swarm", *BASELINES}
    for case in CASES:
        bs = [r for r in runs if r.scenario == case and r.policy == "bayes-swarm"]
        assert {r.alpha for r in bs} == {"auto", 0.02, 0.05, 0.1, 0.2, 0.4}
        assert len(bs) == 6 * 10
        exh = [r for r in runs if r.scenario == case and r.policy == "exhaustive"]
        assert sorted(r.params.get("lane_spacing_m", 0.1) for r in exh) == [0.05, 0.1]
    assert len({r.seed for r in runs}) >= 10
    assert all(r.robots == 5 for r in runs)


def test_alphas_take_auto_and_noise_is_a_grid_key(tmp_path: Path) -> None:
    sweep = Sweep.parse(
        {"scenarios": ["case2", "gen:small:3"], "alphas": "auto,0:0.2:0.1,default",
         "noise_std": [0.0, 0.05], "seeds": [1]}
    )  # fmt: skip
    runs = expand(sweep)
    assert {r.alpha for r in runs} == {"auto", 0.0, 0.1, 0.2, None}
    assert len(runs) == 2 * 5 * 2
    keys = {r.run_key for r in runs}
    assert "case2|bayes-swarm|aauto|ndef|s1|e0.05|f:-" in keys
    assert "gen:small:3|bayes-swarm|a0.1|ndef|s1|e0|f:-" in keys
    assert "case2|bayes-swarm|adef|ndef|s1|e0|f:-" in keys
    spec = mission_spec_for(next(r for r in runs if r.noise_std == 0.05))
    assert spec.scenario.field.noise_std == 0.05
    auto = next(r for r in runs if r.alpha == "auto" and r.scenario == "gen:small:3")
    assert mission_spec_for(auto).scenario.policy.params == {"alpha": "auto"}
    # a table keeps "auto" a string and numbers numbers
    s = run_sweep(Sweep(grids=[SweepGrid(scenarios=["smoke"], alphas=["auto", 0.4])]), tmp_path,
                  jobs=0, progress=False)  # fmt: skip
    assert (s.ran, s.failed) == (2, 0)
    rows = {r["spec_alpha"]: r for r in load_results(tmp_path)}
    assert set(rows) == {"auto", 0.4} and rows["auto"]["alpha"] == "auto"
    assert rows[0.4]["alpha"] == 0.4 and rows["auto"]["success"] is True
    assert rows["auto"]["bound_s"] == pytest.approx((0.9 * 2**0.5 - 0.05) / 0.1)


# -- the CSV ---------------------------------------------------------------------------------

EXPECTED_SPEC_COLUMNS = (
    "run_key", "status", "error", "spec_seed", "spec_scenario", "spec_policy", "spec_alpha",
    "spec_robots", "spec_faults", "spec_t_max_s", "spec_params", "row_wall_s",
)  # fmt: skip


def test_csv_schema_is_stable() -> None:
    # The header is part of the interface: new columns go at the end, and every field of the
    # mission result has a column, in the result's order.
    assert COLUMNS[: len(EXPECTED_SPEC_COLUMNS)] == EXPECTED_SPEC_COLUMNS
    fields = tuple(f for f in MissionResult.model_fields if f != "status")  # the row's own
    assert COLUMNS[len(EXPECTED_SPEC_COLUMNS) :] == fields
    assert len(set(COLUMNS)) == len(COLUMNS)


def test_repair_upgrades_a_table_of_an_earlier_version(tmp_path: Path) -> None:
    # Columns are only appended, so an older header is a prefix: its rows get empty new cells.
    path = tmp_path / RESULTS_CSV
    old = COLUMNS[:-3]
    path.write_text(",".join(old) + "\n" + ",".join(["k1", "ok"] + ["x"] * (len(old) - 2)) + "\n")
    assert repair_csv(path) == {"k1": "ok"}
    header, row = path.read_text().splitlines()
    assert header == ",".join(COLUMNS)
    assert row.split(",")[-4:] == ["x", "", "", ""]


def test_repair_cuts_a_partial_last_line(tmp_path: Path) -> None:
    path = tmp_path / RESULTS_CSV
    rows = [",".join(COLUMNS), ",".join(["k1", "ok"] + [""] * (len(COLUMNS) - 2))]
    path.write_text("\n".join(rows) + "\nk2,o")
    assert repair_csv(path) == {"k1": "ok"}
    assert path.read_text().endswith("\n") and "k2" not in path.read_text()
    path.write_text("a,b\n")
    with pytest.raises(SweepError, match="other columns"):
        repair_csv(path)


def _rows(out: Path) -> list[dict[str, str]]:
    with (out / RESULTS_CSV).open(newline="") as f:
        return list(csv.DictReader(f))


def test_failed_mission_is_a_row_and_the_sweep_goes_on(tmp_path: Path) -> None:
    sweep = Sweep(
        grids=[
            SweepGrid(scenarios=["smoke"], seeds=[0, 1]),
            SweepGrid(scenarios=["smoke"], seeds=[0], params={"no_such_param": 1}),
        ]
    )
    s = run_sweep(sweep, tmp_path, jobs=0, progress=False)
    assert (s.ran, s.failed) == (3, 1)
    rows = {r["run_key"]: r for r in _rows(tmp_path)}
    bad = rows["smoke|bayes-swarm|adef|ndef|s0|p:no_such_param=1|f:-"]
    assert bad["status"] == "failed" and "no_such_param" in bad["error"]
    assert bad["completion_time_s"] == ""
    good = rows["smoke|bayes-swarm|adef|ndef|s1|f:-"]
    assert good["status"] == "ok" and good["seed"] == good["spec_seed"] == "1"
    assert json.loads(good["source"]) == [0.9, 0.9]
    typed = {r["run_key"]: r for r in load_results(tmp_path)}
    assert typed[good["run_key"]]["success"] is True
    # Resuming runs nothing; another sweep in the same directory is refused.
    assert run_sweep(sweep, tmp_path, jobs=0, progress=False).ran == 0
    with pytest.raises(SweepError, match="holds a different sweep"):
        run_sweep(Sweep(grids=[SweepGrid(scenarios=["case2"])]), tmp_path, jobs=0, progress=False)
    meta = json.loads((tmp_path / "sweep.json").read_text())
    assert len(meta["sessions"]) == 2 and meta["sessions"][0]["wall_s"] > 0
    first = meta["sessions"][0]
    assert first["version"] == package_version()
    # run from this git checkout: the commit the code came from, and whether it had changes
    head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True)
    if head.returncode == 0:
        assert first["source"]["commit"] == head.stdout.strip()
        assert isinstance(first["source"]["dirty"], bool)


def _sweep_process(argv: list[str], *, stderr: int) -> subprocess.Popen:
    """``swarm sweep ARGV`` in a process group of its own (its workers join it)."""
    return subprocess.Popen(
        [sys.executable, "-m", "swarm.cli", *argv],
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        stdout=subprocess.DEVNULL,
        stderr=stderr,
        start_new_session=True,
    )


def _wait_for_rows(csv_path: Path, n: int, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not (csv_path.exists() and csv_path.read_bytes().count(b"\n") >= n + 1):  # + header
        if time.monotonic() > deadline:
            pytest.fail(f"the sweep wrote fewer than {n} rows within {timeout_s:g} s")
        time.sleep(0.02)


@pytest.mark.slow
def test_resume_after_sigkill_loses_and_duplicates_nothing(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    argv = ["sweep", "--scenario", "smoke", "--seeds", "0-19", "--jobs", "1"]
    argv += ["--out", str(out), "--quiet", "--no-plot"]
    proc = _sweep_process(argv, stderr=subprocess.DEVNULL)
    csv_path = out / RESULTS_CSV
    try:
        _wait_for_rows(csv_path, 2)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its worker, mid-sweep
        proc.wait(10)
    n_before = len(_rows(out))
    assert 2 <= n_before < 20, "the kill came too late to test resuming"
    with csv_path.open("a") as f:  # what a kill in the middle of a write leaves behind
        f.write("smoke|bayes-swarm|adef|ndef|s19|f:-,ok,,1")
    s = run_sweep(Sweep.parse({"scenarios": ["smoke"], "seeds": "0-19"}), out, jobs=0)
    assert s.skipped == n_before and s.ran == 20 - n_before and s.failed == 0
    keys = [r["run_key"] for r in _rows(out)]
    assert sorted(keys) == sorted(f"smoke|bayes-swarm|adef|ndef|s{i}|f:-" for i in range(20))
    assert all(r["status"] == "ok" for r in _rows(out))


# -- CLI -------------------------------------------------------------------------------------


def test_cli_dry_run_lists_run_keys(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["sweep", "--scenario", "case2", "--alpha", "0.4,default", "--seeds", "0-1"]
    assert main([*argv, "--dry-run"]) == 0
    out = capsys.readouterr()
    assert out.out.split() == [
        "case2|bayes-swarm|a0.4|ndef|s0|f:-",
        "case2|bayes-swarm|a0.4|ndef|s1|f:-",
        "case2|bayes-swarm|adef|ndef|s0|f:-",
        "case2|bayes-swarm|adef|ndef|s1|f:-",
    ]
    assert "4 missions" in out.err


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--scenario", "case2", "--alpha", "0:1:0"], "--alpha: step must be > 0"),
        (["--scenario", "case2", "--seeds", "5-1"], "--seeds: '5-1' is empty"),
        (["--study", "nope"], "unknown study 'nope'"),
        (["--study", "alpha", "--alpha", "0.1"], "--alpha cannot be combined"),
        ([], "give a sweep FILE, --study NAME, or at least --scenario"),
        (["--scenario", "case2", "--fault", "loss=2"], "fault 'loss' must be"),
        (["--scenario", "case2", "--quick"], "--quick goes with --study"),
        (["--scenario", "case2", "--timeout", "1e10"], "--timeout: must be seconds in (0, 1e7]"),
        (["--scenario", "case2", "--param", "refit_every=0"], "'refit_every' must be an int"),
        (["--scenario", "case2", "--policy", "levy-walk", "--param", "mu=5"], "'mu'"),
    ],
)
def test_cli_bad_input_is_one_error_line(
    argv: list[str], match: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["sweep", *argv, "--out", str(tmp_path), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and match in err and err.count("\n") == 1


def test_import_has_no_side_effects() -> None:
    code = (
        "import multiprocessing, sys; import swarm.sweep; "
        "print(multiprocessing.get_start_method(allow_none=True), 'matplotlib' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    )
    assert out.stdout.split() == ["None", "False"]


def test_cli_checks_every_setting_before_running(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["sweep", "--scenario", "smoke", "--param", "no_such_param=1", "--out", str(tmp_path)]
    assert main(argv) == 2
    assert "no_such_param" in capsys.readouterr().err
    assert not (tmp_path / RESULTS_CSV).exists()


def test_a_worker_that_dies_fails_only_its_own_mission() -> None:
    from swarm.sweep.execute import _run_in_pool
    from tests.swarm.sweep_workers import CRASHING_SEED, crash_on_one_seed

    runs = expand(Sweep.parse({"scenarios": ["case2"], "seeds": "0-7"}))
    rows: list[tuple[str, dict[str, str]]] = []
    _run_in_pool(runs, 2, 60.0, lambda run, row: rows.append((run.run_key, row)), crash_on_one_seed)
    keys = [k for k, _ in rows]
    assert sorted(keys) == sorted(r.run_key for r in runs)  # every run exactly once
    status = {k: row["status"] for k, row in rows}
    bad = next(r.run_key for r in runs if r.seed == CRASHING_SEED)
    assert status.pop(bad) == "failed"
    assert set(status.values()) == {"ok"}  # the missions next to the crash were not charged
    assert "also when the mission ran alone" in dict(rows)[bad]["error"]


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ('scenarios = ["case2"]\ngrid = [1]\n', "every 'grid' entry must be a table"),
        ('scenarios = ["case2"]\ngrid = 1\n', "'grid' must be an array of tables"),
    ],
)
def test_sweep_file_with_bad_grid_entries(tmp_path: Path, text: str, match: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(SweepError, match=match) as info:
        load_sweep_file(f)
    assert str(info.value).count(str(f)) == 1  # the file named once


def test_sweep_file_that_is_a_directory_or_not_utf8(tmp_path: Path) -> None:
    with pytest.raises(SweepError, match="cannot be read"):
        load_sweep_file(tmp_path)
    f = tmp_path / "latin1.toml"
    f.write_bytes(b'name = "caf\xe9"\n')
    with pytest.raises(SweepError, match="cannot be read"):
        load_sweep_file(f)


def test_quick_with_a_sweep_file_is_refused(tmp_path: Path, capsys) -> None:
    f = tmp_path / "mine.toml"
    f.write_text('study = "alpha"\nscenarios = ["case2"]\n')
    assert main(["sweep", str(f), "--quick", "--dry-run"]) == 2
    assert "--quick goes with --study" in capsys.readouterr().err
    # the default directory is the sweep's own name, not its study's
    assert main(["sweep", str(f), "--dry-run"]) == 0
    assert "runs/sweep-mine" in capsys.readouterr().err


def test_a_stuck_mission_is_killed_at_its_own_deadline() -> None:
    from swarm.sweep.execute import _run_in_pool
    from tests.swarm.sweep_workers import STUCK_SEED, stuck_on_one_seed

    runs = expand(Sweep.parse({"scenarios": ["case2"], "seeds": "0-5"}))
    rows: list[tuple[str, dict[str, str]]] = []
    t0 = time.monotonic()
    _run_in_pool(
        runs, 2, 1.0, lambda run, row: rows.append((run.run_key, row)), stuck_on_one_seed, 1.0
    )
    assert time.monotonic() - t0 < 30.0  # two deadlines of 2 s, pool start-ups; not 600 s
    status = {k: row["status"] for k, row in rows}
    assert sorted(status) == sorted(r.run_key for r in runs)
    bad = next(r.run_key for r in runs if r.seed == STUCK_SEED)
    assert status.pop(bad) == "failed" and set(status.values()) == {"ok"}
    assert "killed after 2 s" in dict(rows)[bad]["error"]


@pytest.mark.slow
def test_sigterm_ends_a_sweep_as_ctrl_c_does(tmp_path: Path) -> None:
    """Batch schedulers send SIGTERM before their kill at the time limit. Before: the sweep
    died at once and its session recorded no wall time. After: the rows so far are kept, the
    session says how long it ran and that it was interrupted, the workers stop, status 130."""
    out = tmp_path / "sweep"
    argv = ["sweep", "--scenario", "case1", "--seeds", "0-39", "--jobs", "2"]  # ~3 s each
    argv += ["--out", str(out), "--quiet", "--no-plot"]
    proc = _sweep_process(argv, stderr=subprocess.PIPE)
    try:
        _wait_for_rows(out / RESULTS_CSV, 2)
        proc.send_signal(signal.SIGTERM)  # the sweep's own process only, as a scheduler's
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert "interrupted" in err.decode()
    rows = _rows(out)
    assert 2 <= len(rows) < 40 and all(r["status"] == "ok" for r in rows)
    session = json.loads((out / "sweep.json").read_text())["sessions"][-1]
    assert session["interrupted"] is True and session["wall_s"] > 0
    assert session["ran"] == len(rows)
    gone = time.monotonic() + 1.0  # a worker left alone would finish its ~3 s mission
    while _running_in_group(proc.pid):
        if time.monotonic() > gone:
            os.killpg(proc.pid, signal.SIGKILL)
            pytest.fail("a sweep worker outlived the sweep")
        time.sleep(0.05)


def _running_in_group(pgid: int) -> list[int]:
    """Processes of process group ``pgid`` that still run (zombies waiting to be reaped by
    init do not count)."""
    pids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError):
            fields = stat.read_text().rsplit(")", 1)[1].split()
            if int(fields[2]) == pgid and fields[0] != "Z":
                pids.append(int(stat.parent.name))
    return pids
