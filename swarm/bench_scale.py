"""``swarm bench scale``: how large swarms run on this machine, as one JSON object.

Every mission runs in its own process through the ``swarm`` CLI (so its peak memory is its
own): case 4 at 100 robots (wall time, mission time, real-time factor, decision cost), the
``large`` scenario at 1000 robots (wall time and peak RSS), and the parallel speed-up of the
virtual clock (case 4, 100 robots, radio latency 0.1 s: ``--processes 2`` against ``1``, the two
results asserted equal). Long: tens of minutes at full size; ``--robots`` picks the sizes.
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import time
from collections.abc import Sequence
from typing import Any

__all__ = ["bench_scale", "run_measured"]

VARYING = {
    "wall_time_s", "startup_s", "decision_ms_p50", "decision_ms_p95", "events_per_s", "run_id",
    "endpoints", "placement", "processes", "provenance", "outages", "clock_events",
}  # fmt: skip


def run_measured(args: Sequence[str], timeout_s: float = 7200.0) -> dict[str, Any]:
    """Run ``swarm run ARGS --json --quiet`` in a child; its result with ``_wall_s`` (wall time
    of the whole command) and ``_peak_rss_mib`` (the largest resident set among the process
    and the workers it waited for)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "swarm.cli", "run", *args, "--json", "--quiet"],
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"swarm run {' '.join(args)} failed: {done.stderr.strip()[-500:]}")
    after = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    result = json.loads(done.stdout)
    result["_wall_s"] = round(wall, 2)
    result["_peak_rss_mib"] = round(max(after, before) / 1024.0, 1)  # ru_maxrss is in KiB
    return result


def _outcome(result: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in result.items() if k not in VARYING and not k.startswith("_")}


def bench_scale(robots: Sequence[int] = (100, 1000), seed: int = 0) -> dict[str, Any]:
    """The scale figures (see the module docstring) for the sizes in ``robots``.

    Raises:
        AssertionError: ``--processes 2`` and ``1`` gave different results.
    """
    out: dict[str, Any] = {"robots": list(robots), "seed": seed}
    for n in robots:
        scenario = "case4" if n <= 200 else "large"
        r = run_measured([scenario, "--robots", str(n), "--seed", str(seed)])
        tag = f"{scenario}_{n}_robots"
        out[f"{tag}_wall_s"] = r["_wall_s"]
        out[f"{tag}_completion_s"] = r["completion_time_s"]
        out[f"{tag}_t_end_s"] = r["t_end_s"]
        out[f"{tag}_rtf"] = round(r["t_end_s"] / r["_wall_s"], 2)
        out[f"{tag}_peak_rss_mib"] = r["_peak_rss_mib"]
        out[f"{tag}_decision_ms_p50"] = r["decision_ms_p50"]
        out[f"{tag}_decision_ms_p95"] = r["decision_ms_p95"]
        if n == 100:
            out["case4_100_robots_rtf"] = out[f"{tag}_rtf"]
            out["decision_ms_p50"] = r["decision_ms_p50"]
            out["decision_ms_p95"] = r["decision_ms_p95"]
        if n == 1000:
            out["robots_1000_wall_s"] = r["_wall_s"]
            out["robots_1000_peak_rss_mib"] = r["_peak_rss_mib"]
    if 100 in robots:
        common = ["case4", "--robots", "100", "--seed", str(seed), "--fault", "latency=0.1"]
        one = run_measured([*common, "--processes", "1"])
        two = run_measured([*common, "--processes", "2"])
        assert _outcome(one) == _outcome(two), "--processes 2 and 1 gave different results"
        out["parallel_wall_s_processes_1"] = one["_wall_s"]
        out["parallel_wall_s_processes_2"] = two["_wall_s"]
        out["parallel_speedup"] = round(one["_wall_s"] / two["_wall_s"], 2)
    return out
