"""Provenance and run folders, and inputs refused before any work: driven through the CLI."""

from __future__ import annotations

import hashlib
import json
import resource
import subprocess
import sys
from pathlib import Path

import pytest

from scenarios import load_scenario
from swarm.mission.result import VARYING_FIELDS, MissionResult
from swarm.sweep.table import RESULT_COLUMNS


def run_cli(
    *args: str, cwd: Path | None = None, timeout: float = 120, preexec=None
) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "swarm.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
        preexec_fn=preexec,
    )


def _one_error_line(p: subprocess.CompletedProcess) -> str:
    """The one ``error:`` line of stderr (progress lines such as ``run ...`` may precede it)."""
    errors = [line for line in p.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and "Traceback" not in p.stderr, p.stderr
    return errors[0]


@pytest.mark.slow
def test_result_records_its_provenance_and_the_folder_its_scenario(tmp_path: Path):
    out = tmp_path / "run"
    args = ["run", "smoke", "--seed", "3", "--param", "refit_every=2", "--out", str(out)]
    args += ["--json", "--quiet"]
    p = run_cli(*args)
    assert p.returncode == 0, p.stderr
    printed = json.loads(p.stdout)
    stored = json.loads((out / "result.json").read_text())
    assert printed == stored
    prov = stored["provenance"]
    assert prov["command"] == ["swarm", *args]
    assert prov["params"]["refit_every"] == 2 and prov["params"]["n_max"] == 400  # a default
    text = (out / "scenario.toml").read_text()
    assert prov["scenario_sha256"] == hashlib.sha256(text.encode()).hexdigest()
    assert prov["version"] == stored["version"]
    assert prov["git_commit"] is None or len(prov["git_commit"]) == 40
    # what the floating point depends on beyond the code (the BLAS kernels chosen by CPU)
    plat = prov["platform"]
    assert plat["python"].count(".") == 2 and plat["numpy"] and plat["scipy"] and plat["machine"]
    assert plat["blas"] and all(b["api"] and b["version"] for b in plat["blas"])
    # in a fixed order (threadpoolctl's is the load order, which varies between runs)
    fields = ("library", "api", "version", "kernels")
    order = [tuple(str(b[k]) for k in fields) for b in plat["blas"]]
    assert order == sorted(order) and all(b["library"] for b in plat["blas"])
    # The folder's scenario is the one that ran: run it again, get the same mission.
    again = run_cli("run", str(out / "scenario.toml"), "--json", "--quiet")
    assert again.returncode == 0, again.stderr
    same = json.loads(again.stdout)
    assert load_scenario(out / "scenario.toml").seed == 3
    keep = [k for k in stored if k not in VARYING_FIELDS]
    assert {k: same[k] for k in keep} == {k: stored[k] for k in keep}


def test_provenance_is_a_result_field_the_csv_appends():
    # The CSV's result columns are the result's fields in order, but for ``status``, which
    # the row's own status column carries (ok / aborted / failed).
    assert [f for f in MissionResult.model_fields if f != "status"] == list(RESULT_COLUMNS)
    assert "provenance" in RESULT_COLUMNS and "provenance" in VARYING_FIELDS


@pytest.mark.slow
def test_a_non_empty_out_is_refused_and_force_replaces_our_files(tmp_path: Path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "snapshot_t99.png").write_bytes(b"an earlier run's figure")
    (out / "notes.txt").write_text("the user's own file")
    p = run_cli("run", "smoke", "--out", str(out), "--quiet")
    assert p.returncode == 2
    assert "is not empty" in _one_error_line(p) and "--force" in p.stderr
    assert "run smoke" not in p.stderr  # refused before the mission started
    p = run_cli("run", "smoke", "--out", str(out), "--quiet", "--force", "--dry-run")
    assert p.returncode == 0, p.stderr
    assert (out / "snapshot_t99.png").exists()  # a dry run changes nothing
    p = run_cli("run", "smoke", "--out", str(out), "--quiet", "--force")
    assert p.returncode == 0, p.stderr
    assert not (out / "snapshot_t99.png").exists()
    assert (out / "notes.txt").read_text() == "the user's own file"
    assert (out / "result.json").exists() and (out / "scenario.toml").exists()


def test_an_unusable_out_is_refused_before_the_mission(tmp_path: Path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for out in (blocker, blocker / "sub"):
        p = run_cli("run", "smoke", "--out", str(out), "--quiet")
        assert p.returncode == 2, p.stderr
        assert str(out) in _one_error_line(p)


@pytest.mark.slow
def test_plot_default_folder_is_unique_per_run(tmp_path: Path):
    for _ in range(2):
        p = run_cli("run", "smoke", "--seed", "1", "--plot", "--quiet", cwd=tmp_path)
        assert p.returncode == 0, p.stderr
    folders = sorted((tmp_path / "runs").iterdir())
    assert len(folders) == 2
    for f in folders:
        stem, suffix = f.name.rsplit("-", 1)
        assert stem == "smoke-bayes-swarm-n3-seed1" and len(suffix) == 10, f.name
        assert (f / "snapshot.png").exists() and (f / "result.json").exists()


def _small_file_limit() -> None:
    # Writing a file past 256 bytes fails with EFBIG (Python ignores SIGXFSZ); pipes are not files.
    resource.setrlimit(resource.RLIMIT_FSIZE, (256, 256))


def test_json_result_is_printed_even_when_writing_files_fails(tmp_path: Path):
    out = tmp_path / "run"
    p = run_cli("run", "smoke", "--out", str(out), "--json", "--quiet", preexec=_small_file_limit)
    assert p.returncode == 1, p.stderr
    result = json.loads(p.stdout)
    assert result["scenario"] == "smoke" and result["provenance"]["scenario_sha256"]
    line = _one_error_line(p)
    assert "could not be written" in line and str(out) in line and "File too large" in line


@pytest.mark.parametrize(
    ("fault", "message"),
    [
        ("crash=9@30", "crash=9@30: there is no robot 9 in a swarm of 5 (ids 0..4)"),
        ("crash=2@500", "crash=2@500: at or after the time limit t_max = 100 s"),
    ],
)
def test_impossible_crashes_are_refused(fault: str, message: str):
    for extra in ((), ("--dry-run",)):
        p = run_cli("run", "case2", "--fault", fault, *extra)
        assert p.returncode == 2
        assert message in _one_error_line(p)


def test_dry_run_checks_like_a_run_and_prints_the_spec(tmp_path: Path):
    p = run_cli(
        "run",
        "case2",
        "--robots",
        "3",
        "--alpha",
        "0.2",
        "--fault",
        "loss=0.1",
        "--out",
        str(tmp_path / "r"),
        "--dry-run",
        "--json",
    )
    assert p.returncode == 0, p.stderr
    spec = json.loads(p.stdout)
    assert spec["robots"] == 3 and spec["params"]["alpha"] == 0.2
    assert spec["faults"] == {"loss": 0.1} and spec["out"] == str(tmp_path / "r")
    assert len(spec["scenario_sha256"]) == 64
    assert not (tmp_path / "r").exists()  # checked, not created
    assert "run case2" not in p.stderr
    bad = run_cli("run", "case2", "--param", "nope=1", "--dry-run")
    assert bad.returncode == 2 and "nope" in _one_error_line(bad)


@pytest.mark.slow
def test_sweep_dry_run_validates_every_run():
    p = run_cli("sweep", "--scenario", "case2", "--param", "nope=1", "--dry-run")
    assert p.returncode == 2
    assert "nope" in _one_error_line(p)
    p = run_cli("sweep", "--scenario", "case2", "--fault", "crash=7@10", "--dry-run")
    assert p.returncode == 2 and "no robot 7" in _one_error_line(p)
    ok = run_cli("sweep", "--scenario", "case2", "--seeds", "0-2", "--dry-run")
    assert ok.returncode == 0 and len(ok.stdout.splitlines()) == 3


def test_arena_too_large_for_the_compact_codec_is_refused(tmp_path: Path):
    text = (
        Path(__file__).resolve().parents[2] / "scenarios" / "builtin" / "case2.toml"
    ).read_text()
    huge = tmp_path / "huge.toml"
    huge.write_text(
        text.replace("bounds = [[0.0, 2.4], [0.0, 2.4]]", "bounds = [[0.0, 1e9], [0.0, 1e9]]")
    )
    assert huge.read_text() != text
    p = run_cli("run", str(huge), "--dry-run")
    assert p.returncode == 2
    line = _one_error_line(p)
    assert "too large for the compact codec" in line and "mission.epsilon" in line
    wide = tmp_path / "wide.toml"  # 800 m: 12 mm codes, within a quarter of epsilon 5 cm
    wide.write_text(
        text.replace("bounds = [[0.0, 2.4], [0.0, 2.4]]", "bounds = [[0.0, 800.0], [0.0, 800.0]]")
    )
    assert run_cli("run", str(wide), "--dry-run").returncode == 0


def test_messages_csv_is_what_the_csv_module_writes_for_the_sorted_rows(tmp_path: Path):
    import csv

    import numpy as np

    from swarm.mission.outputs import MESSAGE_COLUMNS, write_messages_csv
    from transport.messages import CAUSES, RobotReport, event_row

    rng = np.random.default_rng(7)
    logs = []
    for receiver in range(4):
        rows = []
        for _ in range(300):  # ties on (t, sender, seq) across receivers, and repeated rows
            t = float(rng.choice([0.0, 0.1, 1 / 3, 2.5, 1e-7, 123.456]))
            cause = None if rng.random() < 0.5 else str(rng.choice(CAUSES))
            t_del = t + float(rng.choice([0.0, 0.1, 0.30000000000000004]))
            row = (t, int(rng.integers(0, 5)), receiver, int(rng.integers(0, 3)),
                   int(rng.integers(20, 300)), cause is None, cause, t_del)  # fmt: skip
            rows.append(event_row(*row))
        logs.append(np.array(rows))
    path = tmp_path / "messages.csv"
    write_messages_csv(path, logs)
    ref = tmp_path / "ref.csv"
    reports = [RobotReport.model_construct(events=e) for e in logs]
    with ref.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(MESSAGE_COLUMNS)
        rows = [r for rep in reports for r in RobotReport.message_events(rep)]
        rows.sort(key=lambda r: (r.t_send_s, r.sender, r.seq, r.receiver))
        for r in rows:
            w.writerow(["" if v is None else v for v in r])
    assert path.read_bytes() == ref.read_bytes()
    write_messages_csv(path, [])
    assert path.read_bytes() == (",".join(MESSAGE_COLUMNS) + "\r\n").encode()
