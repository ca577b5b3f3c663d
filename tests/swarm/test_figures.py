"""Study figures and the results report from small synthetic sweeps (no missions run)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from swarm.analysis.figures import detect_studies, fault_value, plot_dir, quartiles, time_to_find
from swarm.analysis.report import write_report
from swarm.sweep.grid import RunSpec, expand
from swarm.sweep.studies import study
from swarm.sweep.table import SWEEP_JSON, ResultsWriter, cell, load_results, spec_cells

PNG = b"\x89PNG\r\n\x1a\n"


def _fake_row(run: RunSpec, rng: np.random.Generator) -> dict[str, str]:
    """A plausible ok row for a run: success unless alpha is large on case4."""
    robots = run.robots or 5
    alpha = "auto" if run.alpha is None else run.alpha
    t_max = run.t_max_s or 700.0
    success = bool(rng.random() < (0.3 if run.policy == "pso" else 0.9))
    t = float(rng.uniform(50, 400) * (30 if run.policy == "exhaustive" else 1))
    result = {
        "scenario": run.scenario,
        "policy": run.policy,
        "robots": robots,
        "alpha": alpha,
        "seed": run.seed,
        "success": success,
        "completion_time_s": min(t, t_max) if success else None,
        "t_max_s": t_max,
        "mapping_rmse": float(rng.uniform(0.01, 0.2)),
        "decisions_per_robot": float(rng.uniform(10, 40)),
        "distance_m": float(robots * rng.uniform(10, 40)),
        "messages_received": 100,
        "messages_dropped": 10,
        "wall_time_s": 1.5,
        "bound_s": 280.0 if run.scenario != "case2" else 29.3,
        "noise_std": run.noise_std or 0.0,
    }
    row = spec_cells(run)
    row.update({k: cell(v) for k, v in result.items()}, status="ok")
    return row


def _fake_sweep(tmp_path: Path, name: str) -> Path:
    sweep = study(name, quick=True)
    out = tmp_path / sweep.name
    out.mkdir()
    rng = np.random.default_rng(0)
    writer = ResultsWriter(out / "results.csv")
    for run in expand(sweep):
        writer.write(_fake_row(run, rng))
    writer.write({**spec_cells(run), "status": "failed", "error": "RuntimeError: boom"})
    writer.close()
    session = {"wall_s": 12.5, "jobs": 2, "source": {"commit": "0123456789abcdef", "dirty": True}}
    meta = {"name": sweep.name, "study": sweep.study, "sessions": [session]}
    (out / SWEEP_JSON).write_text(json.dumps(meta))
    return out


EXPECTED = {
    "alpha": ["alpha_case2.png", "alpha_case4.png"],
    "scalability": ["scalability_case4.png"],
    "comparison": ["comparison.png", "comparison_speedup.png"],
    "families": ["families.png"],
    "noise": ["noise.png"],
    "floor": ["variants.png"],
    "observability": ["observability_loss.png", "observability_range.png"],
}
DETECTED = ("alpha", "scalability", "comparison", "observability")
"""The studies found from the columns alone (the others need sweep.json's study)."""


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_plot_dir_writes_the_study_figures(tmp_path: Path, name: str) -> None:
    out = _fake_sweep(tmp_path, name)
    paths = plot_dir(out)
    assert sorted(p.name for p in paths) == EXPECTED[name]
    for p in paths:
        assert p.parent == out / "figures"
        data = p.read_bytes()
        assert data.startswith(PNG) and 5_000 < len(data) < 400_000


@pytest.mark.parametrize("name", sorted(DETECTED))
def test_studies_are_detected_without_sweep_json(tmp_path: Path, name: str) -> None:
    rows = load_results(_fake_sweep(tmp_path, name))
    assert name in detect_studies(rows, None)


def test_helpers() -> None:
    assert time_to_find({"success": True, "completion_time_s": 12.0, "t_max_s": 100.0}) == 12.0
    assert time_to_find({"success": False, "completion_time_s": None, "t_max_s": 100.0}) == 100.0
    assert quartiles([1, 2, 3, 4, 5]) == (3.0, 2.0, 4.0)
    assert all(np.isnan(quartiles([])))
    assert fault_value({"spec_faults": ["loss=0.3", "range=none"]}, "range") == float("inf")
    assert fault_value({"spec_faults": ["loss=0.3"]}, "loss") == 0.3
    assert fault_value({"spec_faults": []}, "loss") is None


def test_report_has_tables_paper_numbers_and_figures(tmp_path: Path) -> None:
    dirs = [_fake_sweep(tmp_path, "comparison"), _fake_sweep(tmp_path, "scalability")]
    out = tmp_path / "docs" / "results.md"
    written = write_report(dirs, out)
    text = out.read_text()
    assert written[0] == out
    assert "## Study 3: comparison against the baselines" in text
    assert "## Study 2: scalability" in text
    assert "22,174" in text and "9,163" in text and "373.2" in text and "0/5" in text
    assert "bayes-swarm α=auto (default)" in text and "bayes-swarm α=0.4" in text
    assert "speed-up vs exhaustive" in text and "time / bound" in text
    assert "Acceptance (issue 12)" in text and "best fixed α = " in text
    assert "`swarm sweep --study comparison --quick`" in text
    assert "| 2 | 12 |" in text  # jobs and the measured sweep wall time
    assert "`0123456789+`" in text  # the code that ran it (dirty tree)
    for line in text.splitlines():
        if line.startswith("![") and "](" in line:
            link = line.split("](", 1)[1].rstrip(")")
            assert (out.parent / link).is_file(), link
    assert (out.parent / "figures" / "comparison_comparison.png").is_file()
    assert (out.parent / "figures" / "scalability_scalability_case4.png").is_file()


def test_report_sections_of_issue_12(tmp_path: Path) -> None:
    dirs = [_fake_sweep(tmp_path, n) for n in ("families", "noise", "floor", "alpha")]
    out = tmp_path / "results.md"
    write_report(dirs, out)
    text = out.read_text()
    assert "## Generated fields: one α for every field" in text
    assert "auto's success ≥ 95%" in text and "| small | 5 | bayes-swarm α=auto |" in text
    assert "## Measurement noise" in text and "| case2 | 5 | 0.01 | bayes-swarm α=auto |" in text
    assert "## The GP noise floor" in text and "noise_var_min=0.0001" in text
    assert "| auto |" in text  # Study 1's auto row
    for name in ("families_families.png", "noise_noise.png", "variants_variants.png"):
        assert (tmp_path / "figures" / name).is_file(), name


def test_scalability_trend_compares_smallest_and_largest_swarm_with_the_paper() -> None:
    from swarm.analysis.report import _scalability_trend

    def row(n: int, seed: int, t: float | None, dec: float, gain: float, rmse: float) -> dict:
        return {
            "status": "ok", "scenario": "case4", "policy": "bayes-swarm", "alpha": 0.4,
            "robots": n, "seed": seed, "success": t is not None, "completion_time_s": t,
            "t_max_s": 700.0, "decisions_per_robot": dec, "knowledge_gain_mean": gain,
            "mapping_rmse": rmse,
        }  # fmt: skip

    rows = [row(2, s, 400.0, 40.0, 0.004, 0.2) for s in range(3)]
    rows += [row(10, s, 300.0, 30.0, 0.003, 0.1) for s in range(3)]
    # the largest swarm: two of three found the source at 200 s, one not (counts as 700 s)
    rows += [row(100, 0, 200.0, 10.0, 0.001, 0.15), row(100, 1, 200.0, 10.0, 0.001, 0.15)]
    rows += [row(100, 2, None, 10.0, 0.001, 0.15)]
    lines = _scalability_trend(rows)
    ours = next(line for line in lines if line.startswith("| case4 | bayes-swarm α=0.4 |"))
    assert ours == "| case4 | bayes-swarm α=0.4 | 2 → 100 | -50.0% | -75.0% | -75.0% | -25.0% |"
    paper = next(line for line in lines if line.startswith("| case4 (paper)"))
    assert "| 2 → 100 | -41.3% | -64.0% | -83.3% | -16.6% |" in paper
    assert _scalability_trend([r for r in rows if r["robots"] == 2]) == []  # one size: no trend


def test_observability_table_keeps_scenarios_and_swarm_sizes_apart() -> None:
    from swarm.analysis.report import _observability

    def row(scenario: str, n: int, loss: float, t: float) -> dict:
        return {
            "status": "ok", "scenario": scenario, "robots": n, "policy": "bayes-swarm",
            "alpha": 0.1, "spec_faults": [f"loss={loss:g}"], "messages_dropped": 1,
            "messages_received": 4, "success": True, "completion_time_s": t, "t_max_s": 700.0,
        }  # fmt: skip

    rows = [row("case2", 5, 0.3, 30.0), row("case4", 5, 0.3, 400.0), row("case4", 10, 0.3, 350.0)]
    lines = [
        line for line in _observability(rows) if line.startswith("| case") and "|---" not in line
    ][1:]
    assert len(lines) == 3
    assert lines[0].startswith("| case2 | 5 | bayes-swarm α=0.1 | 0.3 | 1/1 | 30.0")
    assert lines[1].startswith("| case4 | 5 |") and "400.0" in lines[1]
    assert lines[2].startswith("| case4 | 10 |") and "350.0" in lines[2]


def test_speedup_marks_bounds_and_keeps_small_ratios_readable() -> None:
    from swarm.analysis.report import _speedup

    def rows(times: list[float | None], t_max: float) -> list[dict]:
        return [{"success": t is not None, "completion_time_s": t, "t_max_s": t_max} for t in times]

    exh = rows([100.0, 100.0, 100.0], 60_000.0)
    assert _speedup(exh, rows([10.0, 20.0, 30.0], 100.0)) == "5.0×"
    assert _speedup(exh, rows([None, None, 30.0], 3000.0)) == "≤ 0.033×"  # policy censored
    assert _speedup(rows([None, None, 1.0], 500.0), rows([10.0], 100.0)) == "≥ 50.0×"
    assert _speedup(rows([None, None], 500.0), rows([None], 100.0)) == "—"  # both bounds


def test_alpha_sets_are_runs_on_the_grid() -> None:
    from swarm.analysis.report import _alpha_set

    grid = [0.0, 0.02, 0.04, 0.06, 0.08, 0.1, 0.2, 0.3]
    assert _alpha_set([0.02, 0.04, 0.08, 0.2], grid) == "0.02–0.04, 0.08, 0.2"
    assert _alpha_set(grid, grid) == "0–0.3"
    assert _alpha_set([], grid) == "none"


def test_comparison_marks_censored_medians_and_zero_success(tmp_path: Path, monkeypatch) -> None:
    from swarm.analysis import figures

    def row(scenario: str, policy: str, seed: int, t: float | None) -> dict:
        return {"scenario": scenario, "policy": policy, "robots": 5, "alpha": 0.4, "seed": seed,
                "success": t is not None, "completion_time_s": t, "t_max_s": 700.0,
                "status": "ok", "run_key": f"{scenario}|{policy}|s{seed}"}  # fmt: skip

    rows = [
        *(row("case2", "bayes-swarm", s, 50.0 + s) for s in range(3)),  # measured
        *(row("case4", "bayes-swarm", s, 300.0 + s) for s in range(3)),
        row("case2", "random-walk", 0, 200.0),  # one of three: the median is censored
        row("case2", "random-walk", 1, None),
        row("case2", "random-walk", 2, None),
        *(row("case4", "random-walk", s, None) for s in range(3)),  # none: success rate 0
    ]
    saved = []
    monkeypatch.setattr(figures, "_save", lambda fig, path: saved.append(fig) or path)
    figures.draw_comparison(rows, tmp_path)
    ax_s, ax_t = saved[0].axes[:2]
    # Bars in drawing order: bayes-swarm (case2, case4), then random-walk (case2, case4).
    bars = ax_t.patches
    assert [b.get_gid() for b in bars] == [None, None, "censored", "censored"]
    assert all(b.get_hatch() == "///" for b in bars[2:])
    ge = [t.get_text() for t in ax_t.texts if t.get_gid() == "censored-label"]
    assert ge == ["≥700", "≥700"]
    zero = [ln for ln in ax_s.get_lines() if ln.get_gid() == "zero-success"]
    assert len(zero) == 1 and zero[0].get_ydata()[0] == 0.0
    assert zero[0].get_xdata()[0] == pytest.approx(
        ax_s.patches[3].get_x() + ax_s.patches[3].get_width() / 2
    )


def test_generated_field_figures_mark_zero_success(tmp_path: Path, monkeypatch) -> None:
    from swarm.analysis import figures

    def row(scenario: str, alpha: Any, found: bool) -> dict:
        return {"scenario": scenario, "policy": "bayes-swarm", "robots": 2, "alpha": alpha,
                "seed": 0, "success": found, "completion_time_s": 20.0 if found else None,
                "t_max_s": 40.0, "bound_s": 10.0, "status": "ok",
                "run_key": f"{scenario}|{alpha}"}  # fmt: skip

    rows = [row("gen-small-0", "auto", True), row("gen-small-0", 0.02, False)]
    saved = []
    monkeypatch.setattr(figures, "_save", lambda fig, path: saved.append(fig) or path)
    figures.draw_families(rows, tmp_path)
    ax_s = saved[0].axes[0]
    zero = [ln for ln in ax_s.get_lines() if ln.get_gid() == "zero-success"]
    assert len(zero) == 1 and zero[0].get_ydata()[0] == 0.0  # α = 0.02 found nothing


def test_a_sweep_session_without_a_wall_time_is_not_reported_as_zero(tmp_path: Path) -> None:
    from swarm.analysis.report import _wall_rows

    ok = {"status": "ok", "wall_time_s": 5.0}
    killed = {"sessions": [{"wall_s": None, "jobs": 2}]}
    partly = {"sessions": [{"wall_s": 40.0, "jobs": 2}, {"wall_s": None, "jobs": 2}]}
    whole = {"sessions": [{"wall_s": 40.0, "jobs": 2}]}
    cells = [r[4] for r in _wall_rows([tmp_path] * 3, [killed, partly, whole], [[ok]] * 3)]
    assert cells == ["—", "≥ 40", "40"]
