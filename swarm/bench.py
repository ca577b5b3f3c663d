"""``swarm bench``: the performance figures of the design's budget, as one JSON object.

- ``decision``: one full Bayes-Swarm decision at n = 400 with 4 peers, one BLAS thread, next to a
  scikit-learn decision measured in the same run (``agents.brain.bench``); refit and plain
  decisions apart; and at 99 peers with all pseudo-inputs and with the default budget.
- ``transport``: radio throughput and latency across processes, query round trip, virtual-clock
  events per second, bytes per observation (``transport.bench``, ``transport.codec``).
- ``mission``: wall time of seeded missions on the virtual clock in one process (start-up
  excluded), and how it grows with the swarm size on case 4.
"""

from __future__ import annotations

import statistics
import time
from typing import Any

import numpy as np

__all__ = ["bench_decision", "bench_mission", "bench_transport", "run_bench"]


def bench_decision(repeats: int = 30) -> dict[str, Any]:
    from agents.blas import pin_one_blas_thread
    from agents.brain.bayes_swarm import PSEUDO_AUTO
    from agents.brain.bench import bench_decision as _bench

    pin_one_blas_thread()
    out = _bench(n=400, peers=4, repeats=repeats)
    # 100 robots: ~990 pseudo-inputs; the default ("auto") caps them at PSEUDO_AUTO[1]
    big = max(4, repeats // 3)
    every = _bench(n=400, peers=99, repeats=big, baseline_repeats=0, pseudo_max=None)
    capped = _bench(n=400, peers=99, repeats=big, baseline_repeats=0, pseudo_max="auto")
    out["peers99_all_pseudo_ms_p50"] = every["p50_ms"]
    out["peers99_all_pseudo_cpu_ms_p50"] = every["cpu_p50_ms"]
    out["peers99_budget_ms_p50"] = capped["p50_ms"]
    out["peers99_budget_cpu_ms_p50"] = capped["cpu_p50_ms"]
    out["peers99_pseudo_inputs"] = [every["pseudo_inputs_p50"], capped["pseudo_inputs_p50"]]
    out["pseudo_auto"] = list(PSEUDO_AUTO)
    # the policy's default decision (adaptive α): the series above keeps α = 0.1
    auto = _bench(n=400, peers=4, repeats=repeats, baseline_repeats=0, alpha="auto")
    for key in ("p50_ms", "p95_ms", "cpu_p50_ms", "cpu_p95_ms"):
        out[f"alpha_auto_{key}"] = auto[key]
    return out


def bench_transport(repeats: int = 1) -> dict[str, Any]:
    from transport.bench import bench_bus, bench_virtual_clock
    from transport.codec import Codec, bytes_per_observation

    bus = bench_bus()
    clock_1 = bench_virtual_clock(n_participants=10, processes=1, events=3000)
    clock_3 = bench_virtual_clock(n_participants=10, processes=3, events=3000)
    # grants against one release per round trip, side by side (the box's speed drifts)
    clock_3_off = bench_virtual_clock(n_participants=10, processes=3, events=3000, batch="off")
    clock_100 = bench_virtual_clock(n_participants=100, processes=2, events=3000)
    clock_100_off = bench_virtual_clock(n_participants=100, processes=2, events=3000, batch="off")
    arena = ((-24.0, 24.0), (-24.0, 24.0))
    return {
        "msgs_per_s": bus["msgs_per_s"],
        "latency_ms_p50": bus["latency_ms_p50"],
        "latency_ms_p99": bus["latency_ms_p99"],
        "query_rtt_ms_p50": bus["query_rtt_ms_p50"],
        "virtual_clock_events_per_s": clock_1["events_per_s"],
        "virtual_clock_events_per_s_3_processes": clock_3["events_per_s"],
        "virtual_clock_ms_per_event": clock_1["ms_per_event"],
        "virtual_clock_ms_per_event_3_processes": clock_3["ms_per_event"],
        "virtual_clock_ms_per_event_3_processes_unbatched": clock_3_off["ms_per_event"],
        "virtual_clock_ms_per_event_100_2_processes": clock_100["ms_per_event"],
        "virtual_clock_ms_per_event_100_2_processes_unbatched": clock_100_off["ms_per_event"],
        "virtual_clock_batched_fraction_3_processes": clock_3["batched"] / clock_3["events"],
        "virtual_clock_batched_fraction_100_2_processes": clock_100["batched"]
        / clock_100["events"],
        "bytes_per_observation": bytes_per_observation(Codec(arena, compact=True)),
        "bytes_per_observation_msgpack": bytes_per_observation(Codec(arena, compact=False)),
        "details": {
            "bus": bus,
            "clock_1_process": clock_1,
            "clock_3_processes": clock_3,
            "clock_3_processes_unbatched": clock_3_off,
            "clock_100_2_processes": clock_100,
            "clock_100_2_processes_unbatched": clock_100_off,
        },
    }


def _one_mission(name: str, robots: int, seed: int = 0) -> dict[str, Any]:
    from scenarios import load_scenario
    from swarm.mission import MissionSpec, run_mission_sync
    from swarm.mission.result import assemble_result

    sc = load_scenario(name).with_overrides(robots=robots, seed=seed)
    t0 = time.perf_counter()
    out = run_mission_sync(MissionSpec(scenario=sc, run=MissionSpec.new_run_id(sc)))
    total = time.perf_counter() - t0
    r = assemble_result(out)
    return {
        "wall_s": total - out.startup_s,
        "startup_s": out.startup_s,
        "success": r.success,
        "completion_time_s": r.completion_time_s,
        "decision_ms_p50": r.decision_ms_p50,
        "decisions": int(sum(r.decisions)),
        "clock_events": r.clock_events,
    }


def bench_mission(repeats: int = 3, sizes: tuple[int, ...] = (5, 10, 20, 50)) -> dict[str, Any]:
    case2 = [_one_mission("case2", 5) for _ in range(max(1, min(repeats, 5)))]
    growth = {n: _one_mission("case4", n) for n in sizes}
    return {
        "case2_5_robots_wall_s": statistics.median(m["wall_s"] for m in case2),
        "case2_5_robots_decision_ms_p50": statistics.median(m["decision_ms_p50"] for m in case2),
        "case4_20_robots_wall_s": growth[20]["wall_s"] if 20 in growth else None,
        "case4_20_robots_decision_ms_p50": growth[20]["decision_ms_p50"] if 20 in growth else None,
        "case4_growth": {
            str(n): {
                "wall_s": m["wall_s"],
                "decisions": m["decisions"],
                "wall_ms_per_decision": 1e3 * m["wall_s"] / max(1, m["decisions"]),
                "decision_ms_p50": m["decision_ms_p50"],
                "success": m["success"],
                "completion_time_s": m["completion_time_s"],
            }
            for n, m in growth.items()
        },
        "case2_runs": case2,
    }


def run_bench(what: str, repeats: int = 30) -> dict[str, Any]:
    """Run one benchmark family (or ``all``); returns a JSON-ready dict."""
    out: dict[str, Any] = {}
    if what in ("decision", "all"):
        out["decision"] = bench_decision(repeats)
    if what in ("transport", "all"):
        out["transport"] = bench_transport()
    if what in ("mission", "all"):
        out["mission"] = bench_mission()
    result = out[what] if what != "all" else out
    return _jsonable(result)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj
