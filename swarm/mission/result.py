"""The mission result: one flat, JSON-ready record per mission.

Same seed, same scenario, same options give the same result field for field, except the
wall-time fields listed in ``WALL_TIME_FIELDS``, whatever the number of processes.
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Mapping, Sequence
from importlib.metadata import PackageNotFoundError, version
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict

from swarm.mission.runner import MissionOutcome
from swarm.mission.spec import MissionSpec, policy_param
from transport.codec import Codec, bytes_per_observation

__all__ = [
    "RUN_IDENTITY_FIELDS",
    "VARYING_FIELDS",
    "WALL_TIME_FIELDS",
    "MissionResult",
    "assemble_result",
    "package_version",
    "provenance",
]

WALL_TIME_FIELDS = frozenset(
    {"wall_time_s", "startup_s", "decision_ms_p50", "decision_ms_p95", "events_per_s"}
)
"""Fields measured in wall time: they differ between two runs of one seeded mission."""
RUN_IDENTITY_FIELDS = frozenset(
    {"run_id", "endpoints", "placement", "processes", "provenance", "outages", "clock_events"}
)
"""Which run this was, where and how it ran (processes, hub outages, how many clock releases the
protocol needed): differ between runs and placements, never part of the outcome."""
VARYING_FIELDS = WALL_TIME_FIELDS | RUN_IDENTITY_FIELDS
"""Everything :meth:`MissionResult.comparable` leaves out."""


def package_version() -> str:
    try:
        return version("bayes-swarm-zenoh")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree
        return "0+unknown"


class MissionResult(BaseModel):
    """The result JSON of ``swarm run --json`` (documented in docs/results.md)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    scenario: str
    policy: str
    robots: int
    alpha: float | str | None
    seed: int
    clock: str
    processes: int
    success: bool
    reason: str
    completion_time_s: float | None
    found_by: int | None
    t_end_s: float
    t_max_s: float
    source: tuple[float, float]
    mapping_rmse: float | None
    mapping_rmse_per_robot: list[float | None]
    decisions_per_robot: float
    decisions: list[int | None]
    distance_m: float
    distance_per_robot_m: list[float]
    messages_sent: int
    messages_received: int
    messages_delivered: int
    messages_dropped: int
    dropped_by_cause: dict[str, int]
    messages_malformed: int
    bytes_sent: int
    observations_sent: int
    bytes_per_observation: float
    bytes_per_observation_codec: float
    aoi_mean_s: float | None
    aoi_max_s: float | None
    lost_robots: list[int]
    faults: dict[str, Any]
    clock_events: int
    decision_ms_p50: float | None
    decision_ms_p95: float | None
    events_per_s: float | None
    startup_s: float
    wall_time_s: float
    version: str
    knowledge_gain_mean: float | None = None
    run_id: str = ""
    endpoints: list[str] = []
    placement: str = "in-process"
    provenance: dict[str, Any] | None = None
    outages: list[dict[str, float]] = []
    status: Literal["complete", "aborted"] = "complete"
    bound_s: float | None = None
    noise_std: float | None = None

    def comparable(self) -> dict[str, Any]:
        """The fields that must repeat exactly for a seeded mission (``VARYING_FIELDS`` out)."""
        return {k: v for k, v in self.model_dump().items() if k not in VARYING_FIELDS}


def provenance(spec: MissionSpec, command: Sequence[str] | None = None) -> dict[str, Any]:
    """Where a result comes from: enough to run the same mission again and to tell code apart.

    Args:
        spec: the mission as run.
        command: the command line as run (``["swarm", "run", ...]``), if known.

    Returns:
        ``command`` (or None), ``params`` (the policy's parameters in effect: the scenario's
        ``[policy.params]`` over the policy's defaults), ``scenario_sha256`` (of the canonical
        TOML of the scenario as run, :func:`scenarios.dumps_scenario`; None if it has no TOML
        form), ``version``, ``git_commit`` and ``git_dirty`` (None outside a git checkout), and
        ``platform`` (:func:`platform_info`).
    """
    from agents.policies import get_policy
    from scenarios import dumps_scenario
    from swarm.sweep.execute import source_revision

    s = spec.scenario
    try:
        digest: str | None = hashlib.sha256(dumps_scenario(s).encode()).hexdigest()
    except TypeError:  # a fault value TOML cannot express (only from the Python API)
        digest = None
    revision = source_revision()
    return {
        "command": list(command) if command is not None else None,
        "params": {**get_policy(s.policy.name).params, **s.policy.params},
        "scenario_sha256": digest,
        "version": package_version(),
        "git_commit": revision["commit"] if revision else None,
        "git_dirty": revision["dirty"] if revision else None,
        "platform": platform_info(),
    }


def platform_info() -> dict[str, Any]:
    """What the floating point of a mission depends on beyond the code: the Python, numpy and
    scipy versions, the BLAS libraries loaded (their kernels are chosen by CPU), the CPU model
    and architecture.

    A seeded mission repeats exactly on one machine; on another, a BLAS kernel chosen for its
    CPU (or other library versions) may round differently in the last bit, and a mission of
    tens of thousands of decisions can then take another turn (docs/performance.md Round 8:
    ``large`` at 1000 robots gave one result on this session's machine for two commits and
    another in earlier sessions, whose platforms were not recorded). Two results that differ
    can be told apart by this.
    """
    import platform

    import scipy
    from threadpoolctl import threadpool_info

    cpu = platform.processor() or None
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            names = [ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")]
        cpu = names[0] if names else cpu
    except OSError:
        pass
    # Sorted: threadpoolctl lists the libraries in the order they were loaded, which varies
    # between runs of one command (numpy's and scipy's OpenBLAS).
    blas = sorted(
        (
            {
                "library": os.path.basename(os.path.dirname(i.get("filepath") or "")) or None,
                "api": i.get("internal_api"),
                "version": i.get("version"),
                "kernels": i.get("architecture"),
            }
            for i in threadpool_info()
            if i.get("user_api") == "blas"
        ),
        key=lambda b: tuple(str(b[k]) for k in ("library", "api", "version", "kernels")),
    )
    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "blas": blas,
        "cpu": cpu,
        "machine": platform.machine(),
    }


def _float_or_none(x: Any) -> float | None:
    return float(x) if isinstance(x, int | float) and not isinstance(x, bool) else None


def _alpha(x: Any) -> float | str | None:
    """The α a mission ran with: a number, ``"auto"`` (the adaptive α), or None."""
    return x if isinstance(x, str) else _float_or_none(x)


def straight_line_bound_s(source: Any, start: Any, epsilon_m: float, speed_mps: float) -> float:
    """(|source - start| - ε) / V: the earliest a robot starting at ``start`` can come within ε
    of the source (a mission's bound is the least over its robots' starts).

    The physical limit of a mission's completion time, whatever the policy; 0 when the start
    is already within ε.
    """
    d = math.hypot(float(source[0]) - float(start[0]), float(source[1]) - float(start[1]))
    return max(d - float(epsilon_m), 0.0) / float(speed_mps)


def _finite_or_none(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def assemble_result(
    out: MissionOutcome,
    processes: int | None = None,
    *,
    provenance: Mapping[str, Any] | None = None,
) -> MissionResult:
    """Build the result record from a mission outcome.

    Args:
        out: the outcome.
        processes: the worker-process count to record (default: the outcome's placement's).
        provenance: recorded as is (see :func:`provenance`); None leaves the field empty.

    Returns:
        The record.
    """
    if processes is None:
        processes = out.processes
    spec, s, sim = out.spec, out.spec.scenario, out.simulator
    n = s.robots.count
    end = out.end
    t_end = float(end.t_end) if end is not None else float(s.mission.t_max)
    reps = [out.reports[i] for i in range(n) if i in out.reports]
    rmse = [sim.mapping_rmse(out.knowledge[i]) if i in out.knowledge else None for i in range(n)]
    known = [r for r in rmse if r is not None]
    dropped: dict[str, int] = {}
    for r in reps:
        for cause, c in r.dropped.items():
            dropped[cause] = dropped.get(cause, 0) + c
    decision_ms = np.concatenate([r.decision_ms for r in reps]) if reps else np.empty(0)
    delivered = sum(r.delivered for r in reps)
    aoi_sum = sum(r.aoi_sum_s for r in reps)
    bytes_sent = sum(r.radio_bytes_sent for r in reps)
    obs_sent = sum(r.observations_sent for r in reps)
    codec = Codec(s.arena.bounds, compact=True)
    gains = [r.knowledge_gain_mean for r in reps if r.knowledge_gain_mean is not None]
    # A robot whose report never came (lost) has no count: None, left out of the mean.
    decisions = [out.reports[i].decisions if i in out.reports else None for i in range(n)]
    counted = [d for d in decisions if d is not None]
    ev_s = out.coordinator.get("events_per_s")
    return MissionResult(
        scenario=s.name,
        policy=s.policy.name,
        robots=n,
        alpha=_alpha(policy_param(s, "alpha")),
        seed=int(s.seed),
        clock=spec.clock,
        processes=int(processes),
        success=end is not None and end.reason == "found",
        reason=end.reason if end is not None else "aborted",
        completion_time_s=t_end if end is not None and end.reason == "found" else None,
        found_by=end.robot if end is not None else None,
        t_end_s=t_end,
        t_max_s=float(s.mission.t_max),
        source=(float(sim.source[0]), float(sim.source[1])),
        mapping_rmse=float(np.mean(known)) if known else None,
        mapping_rmse_per_robot=rmse,
        decisions_per_robot=float(np.mean(counted)) if counted else 0.0,
        decisions=decisions,
        distance_m=float(sum(sim.distance_m(i, t_end) for i in range(n))),
        distance_per_robot_m=[float(sim.distance_m(i, t_end)) for i in range(n)],
        messages_sent=sum(r.radio_sent for r in reps),
        messages_received=sum(r.delivered + sum(r.dropped.values()) for r in reps),
        messages_delivered=delivered,
        messages_dropped=sum(dropped.values()),
        dropped_by_cause=dict(sorted(dropped.items())),
        messages_malformed=sum(r.malformed for r in reps),
        bytes_sent=bytes_sent,
        observations_sent=obs_sent,
        bytes_per_observation=bytes_sent / obs_sent if obs_sent else 0.0,
        bytes_per_observation_codec=bytes_per_observation(codec),
        aoi_mean_s=aoi_sum / delivered if delivered else None,
        aoi_max_s=max((r.aoi_max_s for r in reps), default=None) if delivered else None,
        lost_robots=list(out.lost_robots),
        faults=spec.faults.model_dump(mode="json", exclude_defaults=True),
        clock_events=int(out.coordinator.get("events", 0)),
        decision_ms_p50=_finite_or_none(np.percentile(decision_ms, 50))
        if decision_ms.size
        else None,
        decision_ms_p95=_finite_or_none(np.percentile(decision_ms, 95))
        if decision_ms.size
        else None,
        events_per_s=_finite_or_none(ev_s) if ev_s is not None else None,
        startup_s=float(out.startup_s),
        wall_time_s=float(out.wall_time_s),
        version=package_version(),
        knowledge_gain_mean=float(np.mean(gains)) if gains else None,
        run_id=spec.run,
        endpoints=list(out.endpoints),
        placement=out.placement,
        provenance=dict(provenance) if provenance is not None else None,
        outages=list(getattr(out, "outages", [])),
        status=out.status,
        bound_s=min(
            straight_line_bound_s(sim.source, start, s.mission.epsilon, s.robots.speed)
            for start in {s.robots.start_of(i) for i in range(s.robots.count)}
        ),
        noise_std=float(s.field.noise_std),
    )
