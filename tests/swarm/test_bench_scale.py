"""``swarm bench scale``: the summary of its passes, and a real run of it at a tiny size."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from swarm.bench_scale import bench_scale, run_measured, summarize


def _run(wall: float, t_end: float = 300.0, rss: float = 500.0, p50: float = 10.0) -> dict:
    return {
        "_wall_s": wall,
        "_peak_rss_mib": rss,
        "completion_time_s": t_end - 1.0,
        "t_end_s": t_end,
        "decision_ms_p50": p50,
        "decision_ms_p95": 2 * p50,
    }


def test_summary_takes_medians_lists_every_pass_and_pairs_the_speedup_per_pass():
    passes = [
        {100: _run(60.0, p50=9.0), "p1": _run(100.0), "p2": _run(50.0)},  # ratio 2.0
        {100: _run(90.0, p50=12.0, rss=520.0), "p1": _run(120.0), "p2": _run(80.0)},  # 1.5
        {100: _run(70.0, p50=10.0), "p1": _run(90.0), "p2": _run(75.0)},  # 1.2
    ]
    out = summarize(passes, [100], seed=3)
    assert (out["passes"], out["seed"], out["robots"]) == (3, 3, [100])
    assert out["case4_100_robots_wall_s"] == 70.0
    assert out["case4_100_robots_wall_s_runs"] == [60.0, 90.0, 70.0]
    assert out["case4_100_robots_rtf"] == round(300.0 / 70.0, 2)  # mission time / median wall
    assert out["case4_100_robots_peak_rss_mib"] == 520.0  # the largest of the passes
    assert out["decision_ms_p50"] == 10.0 and out["decision_ms_p95"] == 20.0
    assert out["case4_100_robots_completion_s"] == 299.0
    assert out["parallel_wall_s_processes_1"] == 100.0
    assert out["parallel_wall_s_processes_2"] == 75.0
    # the median of each pass's own ratio, not the ratio of the medians (100 / 75 = 1.33)
    assert out["parallel_speedup"] == 1.5
    assert out["parallel_speedup_runs"] == [2.0, 1.5, 1.2]


def test_one_pass_has_no_run_lists_and_1000_robots_get_their_own_keys():
    out = summarize([{1000: _run(700.0, t_end=400.0, rss=5600.0)}], [1000], seed=0)
    assert out["robots_1000_wall_s"] == out["large_1000_robots_wall_s"] == 700.0
    assert out["robots_1000_peak_rss_mib"] == 5600.0
    assert not any(k.endswith("_runs") for k in out)
    assert "parallel_speedup" not in out  # 100 robots not asked for


def test_run_measured_reports_a_failed_command():
    with pytest.raises(RuntimeError, match="failed"):
        run_measured(["no-such-scenario"])


def test_passes_must_be_positive():
    with pytest.raises(ValueError, match="passes"):
        bench_scale([2], passes=0)


def test_a_pass_with_another_result_fails_the_bench(monkeypatch):
    calls = []

    def fake(args, timeout_s=7200.0):
        calls.append(args)
        r = _run(10.0)
        r["completion_time_s"] += (len(calls) - 1) // 3  # the second pass's missions end later
        return r

    monkeypatch.setattr("swarm.bench_scale.run_measured", fake)
    with pytest.raises(AssertionError, match="second pass gave a different result"):
        bench_scale([2], passes=2, parallel_robots=2)
    assert len(calls) == 6  # both passes ran: the size, then --processes 1 and 2


@pytest.mark.slow
@pytest.mark.timeout(900)  # three `swarm run` children: ~15 s of CPU, far more on a throttled box
def test_the_cli_runs_real_missions_and_prints_them_as_json():
    # Through the CLI, as a user runs it: the size, then the parallel pair (which asserts that
    # --processes 2 gives --processes 1's result); more passes are the fakes' test above
    argv = ["bench", "scale", "--robots", "2", "--passes", "1", "--parallel-robots", "2"]
    done = subprocess.run(
        [sys.executable, "-m", "swarm.cli", *argv], capture_output=True, text=True, timeout=900
    )
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert (out["passes"], out["robots"], out["parallel_robots"]) == (1, [2], 2)
    assert out["case4_2_robots_wall_s"] > 0 and out["case4_2_robots_completion_s"] > 0
    assert out["case4_2_robots_rtf"] == round(
        out["case4_2_robots_t_end_s"] / out["case4_2_robots_wall_s"], 2
    )
    # a child's own peak (a Python process with numpy, scipy and Zenoh: tens of MiB or more)
    assert 30 < out["case4_2_robots_peak_rss_mib"] < 4096
    assert out["parallel_speedup"] == round(
        out["parallel_wall_s_processes_1"] / out["parallel_wall_s_processes_2"], 2
    )
    assert not any(k.endswith("_runs") for k in out)  # one pass: no lists
