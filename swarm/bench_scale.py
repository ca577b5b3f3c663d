"""``swarm bench scale``: how large swarms run on this machine, as one JSON object.

Every mission runs in its own process through the ``swarm`` CLI (so its peak memory is its
own): case 4 at 100 robots (wall time, mission time, real-time factor, decision cost), the
``large`` scenario at 1000 robots (wall time and peak RSS), and the parallel speed-up of the
virtual clock (case 4, 100 robots, radio latency 0.1 s: ``--processes 2`` against ``1``, the two
results asserted equal). Long: tens of minutes at full size; ``--robots`` picks the sizes.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from typing import Any

__all__ = ["bench_scale", "run_measured", "summarize"]

VARYING = {
    "wall_time_s", "startup_s", "decision_ms_p50", "decision_ms_p95", "events_per_s", "run_id",
    "endpoints", "placement", "processes", "provenance", "outages", "clock_events",
}  # fmt: skip


def run_measured(args: Sequence[str], timeout_s: float = 7200.0) -> dict[str, Any]:
    """Run ``swarm run ARGS --json --quiet`` in a child; its result with ``_wall_s`` (wall time
    of the whole command) and ``_peak_rss_mib`` (the largest resident set among the child and
    the workers it waited for: ``wait4``'s own usage of that child, so runs measured one after
    the other in the same process do not share a maximum).

    Raises:
        RuntimeError: the command failed or ran past ``timeout_s`` (then it is killed).
    """
    cmd = [sys.executable, "-m", "swarm.cli", "run", *args, "--json", "--quiet"]
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        t0 = time.perf_counter()
        child = subprocess.Popen(cmd, stdout=out, stderr=err)
        while True:
            pid, status, usage = os.wait4(child.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() - t0 > timeout_s:
                child.kill()
                os.wait4(child.pid, 0)
                child.returncode = -9
                raise RuntimeError(f"swarm run {' '.join(args)} ran past {timeout_s:g} s")
            time.sleep(0.05)
        wall = time.perf_counter() - t0
        child.returncode = os.waitstatus_to_exitcode(status)  # reaped here, not by Popen
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read().decode(), err.read().decode(errors="replace")
    if child.returncode != 0:
        raise RuntimeError(f"swarm run {' '.join(args)} failed: {stderr.strip()[-500:]}")
    result = json.loads(stdout)
    result["_wall_s"] = round(wall, 2)
    result["_peak_rss_mib"] = round(usage.ru_maxrss / 1024.0, 1)  # ru_maxrss is in KiB
    return result


def _scenario(n: int) -> str:
    """The scenario the bench runs at ``n`` robots."""
    return "case4" if n <= 200 else "large"


def _outcome(result: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in result.items() if k not in VARYING and not k.startswith("_")}


def bench_scale(
    robots: Sequence[int] = (100, 1000),
    seed: int = 0,
    *,
    passes: int = 1,
    parallel_robots: int = 100,
) -> dict[str, Any]:
    """The scale figures (see the module docstring) for the sizes in ``robots``.

    Args:
        passes: how many times to run everything, one pass after the other (each pass runs
            every size, then ``--processes 1`` and ``2`` back to back): timings on a shared
            machine drift by tens of percent within an hour, so each timing key is the median
            over the passes, its runs are listed under ``<key>_runs``, and the speed-up is the
            median of the passes' own ratios (each measured side by side).
        parallel_robots: the size of the parallel-speed-up pair (100: the issue's figure); it
            runs when that size is among ``robots``.

    Raises:
        AssertionError: a mission gave a different result in another pass, or ``--processes 2``
            and ``1`` gave different results.
    """
    if passes < 1:
        raise ValueError(f"'passes' must be >= 1 (got {passes!r})")
    runs: list[dict[str, Any]] = []
    for _ in range(passes):
        one_pass: dict[str, Any] = {}
        for n in robots:
            one_pass[n] = run_measured([_scenario(n), "--robots", str(n), "--seed", str(seed)])
        if parallel_robots in robots:
            common = ["case4", "--robots", str(parallel_robots), "--seed", str(seed)]
            common += ["--fault", "latency=0.1"]
            one = run_measured([*common, "--processes", "1"])
            two = run_measured([*common, "--processes", "2"])
            assert _outcome(one) == _outcome(two), "--processes 2 and 1 gave different results"
            one_pass["p1"], one_pass["p2"] = one, two
        if runs:
            for what, r in one_pass.items():
                same = _outcome(r) == _outcome(runs[0][what])
                assert same, f"{what}: a second pass gave a different result"
        runs.append(one_pass)
    return summarize(runs, robots, seed, parallel_robots)


def summarize(
    runs: Sequence[dict[Any, dict[str, Any]]],
    robots: Sequence[int],
    seed: int,
    parallel_robots: int = 100,
) -> dict[str, Any]:
    """The bench's JSON object from its passes (each ``{size or "p1"/"p2": run_measured()}``).

    Timings are medians over the passes with every pass's value under ``<key>_runs``; what a
    mission computed (completion time, decision cost) is its first pass's. The real-time factor
    is the mission time over the median wall time.
    """
    out: dict[str, Any] = {"robots": list(robots), "seed": seed, "passes": len(runs)}

    def timed(key: str, values: list[float]) -> None:
        out[key] = round(float(statistics.median(values)), 2)
        if len(values) > 1:
            out[f"{key}_runs"] = values

    first = runs[0]
    for n in robots:
        tag = f"{_scenario(n)}_{n}_robots"
        r = first[n]
        timed(f"{tag}_wall_s", [p[n]["_wall_s"] for p in runs])
        out[f"{tag}_completion_s"] = r["completion_time_s"]
        out[f"{tag}_t_end_s"] = r["t_end_s"]
        out[f"{tag}_rtf"] = round(r["t_end_s"] / out[f"{tag}_wall_s"], 2)
        out[f"{tag}_peak_rss_mib"] = max(p[n]["_peak_rss_mib"] for p in runs)
        timed(f"{tag}_decision_ms_p50", [p[n]["decision_ms_p50"] for p in runs])
        timed(f"{tag}_decision_ms_p95", [p[n]["decision_ms_p95"] for p in runs])
        if n == 100:
            out["case4_100_robots_rtf"] = out[f"{tag}_rtf"]
            out["decision_ms_p50"] = out[f"{tag}_decision_ms_p50"]
            out["decision_ms_p95"] = out[f"{tag}_decision_ms_p95"]
        if n == 1000:
            out["robots_1000_wall_s"] = out[f"{tag}_wall_s"]
            out["robots_1000_peak_rss_mib"] = out[f"{tag}_peak_rss_mib"]
    if "p1" in first:
        out["parallel_robots"] = parallel_robots
        timed("parallel_wall_s_processes_1", [p["p1"]["_wall_s"] for p in runs])
        timed("parallel_wall_s_processes_2", [p["p2"]["_wall_s"] for p in runs])
        timed("parallel_speedup", [round(p["p1"]["_wall_s"] / p["p2"]["_wall_s"], 2) for p in runs])
    return out
