"""What one mission is: :class:`MissionSpec`, and the one builder every command goes through.

``swarm run``/``sim``/``agents`` and every sweep row build their spec with
:func:`build_mission_spec`, so a flag means the same thing everywhere and a bad value fails the
same way before any process starts.
"""

from __future__ import annotations

import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from agents.brain.policy import MotionSpec
from agents.config import RobotConfig
from agents.errors import PolicyError
from scenarios.schema import Scenario
from swarm.errors import MissionSpecError
from transport.faults import FaultConfig

__all__ = [
    "ClockMode",
    "MissionSpec",
    "build_mission_spec",
    "policy_param",
    "robot_config",
]

ClockMode = Literal["virtual", "wall"]


@dataclass(frozen=True)
class MissionSpec:
    """Everything needed to run one mission; plain data, sent as JSON to worker processes.

    Attributes:
        scenario: the validated scenario (overrides already applied).
        run: the run id; unique per mission so that concurrent missions never hear each other.
        clock: ``virtual`` (deterministic) or ``wall`` (real time, scaled by ``speed``).
        speed: wall-clock speed-up factor.
        faults: the radio fault model (scenario ``[faults]`` merged with ``--fault`` flags).
        snapshot_times: virtual times (s) at which the simulator records every robot's knowledge
            (``MissionOutcome.snapshots``); they change nothing in the mission.
    """

    scenario: Scenario
    run: str
    clock: ClockMode = "virtual"
    speed: float = 1.0
    faults: FaultConfig = field(default_factory=FaultConfig)
    snapshot_times: tuple[float, ...] = ()

    @staticmethod
    def new_run_id(scenario: Scenario) -> str:
        return f"{scenario.name[:24]}-{scenario.seed}-{uuid.uuid4().hex[:10]}".replace(".", "_")

    def to_json(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario.model_dump(mode="json"),
            "run": self.run,
            "clock": self.clock,
            "speed": self.speed,
            "faults": self.faults.model_dump(mode="json"),
            "snapshot_times": list(self.snapshot_times),
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> MissionSpec:
        return cls(
            scenario=Scenario.model_validate(data["scenario"]),
            run=data["run"],
            clock=data["clock"],
            speed=float(data["speed"]),
            faults=FaultConfig.model_validate(data["faults"]),
            snapshot_times=tuple(float(t) for t in data.get("snapshot_times", ())),
        )


def build_mission_spec(
    scenario: str | Path | Scenario,
    *,
    robots: int | None = None,
    alpha: float | str | None = None,
    policy: str | None = None,
    seed: int | None = None,
    t_max: float | None = None,
    params: Mapping[str, Any] | None = None,
    faults: Sequence[str] = (),
    clock: ClockMode = "virtual",
    speed: float = 1.0,
    snapshot_times: Sequence[float] = (),
    run_id: str | None = None,
) -> MissionSpec:
    """The spec of one mission: a scenario, its overrides, faults and clock, checked whole.

    Args:
        scenario: a built-in name, a TOML path, or a scenario object.
        robots, alpha, policy, seed, t_max, params: overrides (``None``: the scenario's).
        faults: ``KEY=VALUE`` fault settings added to the scenario's ``[faults]``.
        clock, speed: the clock and the wall clock's speed-up.
        snapshot_times: virtual times of knowledge snapshots (virtual clock only).
        run_id: the run id (default: a new unique one).

    Returns:
        The spec; robot 0's policy has been built from it, so an unknown policy or parameter
        has already failed.

    Raises:
        ScenarioError: the scenario or an override is invalid.
        ConfigError: a fault setting is invalid.
        PolicyError: an unknown policy or a bad policy parameter.
        MissionSpecError: the options contradict each other (e.g. snapshots on the wall clock,
            a crash of a robot the swarm does not have, a crash at or after ``t_max``, or an
            arena too large for the compact codec's 16-bit positions).
    """
    from scenarios import load_scenario
    from swarm.mission.hosting import robot_policy

    base = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    chosen = base.with_overrides(
        robots=robots,
        alpha=alpha,
        policy=policy,
        seed=seed,
        t_max=t_max,
        params=dict(params) if params else None,
    )
    fault_config = FaultConfig.from_args(list(faults), base=chosen.faults or None)
    snapshots = tuple(float(t) for t in snapshot_times)
    limit = chosen.mission.t_max
    if snapshots and clock != "virtual":
        raise MissionSpecError(
            "--snapshot-at needs the virtual clock (on the wall clock the robots move on while "
            "the referee asks them, so a snapshot would be neither at its time nor harmless)"
        )
    late = [t for t in snapshots if t >= limit]
    if late:
        times = ", ".join(f"{t:g}" for t in late)
        raise MissionSpecError(
            f"--snapshot-at: {times} not before the time limit t_max = {limit:g} s"
        )
    _check_crashes(fault_config, chosen.robots.count, limit)
    _check_resolution(chosen)
    spec = MissionSpec(
        scenario=chosen,
        run=run_id or MissionSpec.new_run_id(chosen),
        clock=clock,
        speed=speed,
        faults=fault_config,
        snapshot_times=snapshots,
    )
    try:
        robot_policy(spec, 0)  # an unknown policy or a bad parameter fails before any process
    except PolicyError as exc:
        where = base.name if isinstance(scenario, Scenario) else str(scenario)
        raise PolicyError(f"{where}: {exc}") from None
    return spec


POSITION_CODES = 65535
"""Steps of a compact-codec position code across the arena (``transport.codec``: uint16)."""
RESOLUTION_MARGIN = 4.0
"""A position code step must be at most 1/4 of epsilon and of the sample spacing, so that a
shared position is off by at most 1/8 of either (0.7 mm steps on the 48 m arena, 37 µm on 2.4 m)."""


def _check_resolution(scenario: Scenario) -> None:
    """Refuse an arena the compact codec cannot represent at the mission's scales.

    Peers receive observations with positions quantised to 16 bits over the arena (a 48 m arena:
    0.7 mm steps). On a huge arena the steps outgrow the success radius and the spacing of
    samples, and every shared observation lands on a few codes (a 1e9 m arena rounds all of
    them to the same point), so the swarm's shared map is meaningless.
    """
    spans = [float(hi - lo) for lo, hi in scenario.arena.bounds]
    step = max(spans) / POSITION_CODES
    eps = float(scenario.mission.epsilon)
    spacing = float(scenario.robots.speed) / float(scenario.robots.sample_rate)
    finest = min(eps, spacing)
    if step * RESOLUTION_MARGIN > finest:
        widest = finest / RESOLUTION_MARGIN * POSITION_CODES
        raise MissionSpecError(
            f"{scenario.name}: the arena ({spans[0]:g} x {spans[1]:g} m) is too large for the "
            f"compact codec: positions travel as 16-bit codes over the arena, {step:.3g} m "
            f"apart, and that step must be at most 1/{RESOLUTION_MARGIN:g} of mission.epsilon "
            f"({eps:g} m) and of the sample spacing robots.speed / robots.sample_rate "
            f"({spacing:.3g} m); make the arena at most {widest:.4g} m across, or raise "
            "epsilon and the spacing"
        )


def _check_crashes(faults: FaultConfig, n: int, t_max: float) -> None:
    """Refuse crashes that cannot happen: of a robot the swarm does not have, or at or after
    the time limit (the mission is over by then)."""
    for c in faults.crashes:
        where = f"crash={c.robot}@{c.t:g}"
        if c.robot >= n:
            raise MissionSpecError(
                f"{where}: there is no robot {c.robot} in a swarm of {n} (ids 0..{n - 1})"
            )
        if c.t >= t_max:
            raise MissionSpecError(
                f"{where}: at or after the time limit t_max = {t_max:g} s, so robot {c.robot} "
                "would never crash; crash it earlier or raise --t-max"
            )


def policy_param(scenario: Scenario, name: str) -> Any:
    """The value policy parameter ``name`` takes in this scenario: its own, else the policy's
    default; None when the policy does not take it (e.g. ``alpha`` for a baseline)."""
    from agents.policies import get_policy

    if name in scenario.policy.params:
        return scenario.policy.params[name]
    info = get_policy(scenario.policy.name)
    return info.params.get(name) if info.takes(name) else None


def robot_config(spec: MissionSpec, robot: int) -> RobotConfig:
    """The plain values robot ``robot`` is configured with, taken from the scenario."""
    s = spec.scenario
    return RobotConfig(
        run=spec.run,
        robot=robot,
        n_robots=s.robots.count,
        start=s.robots.start_of(robot),
        arena=s.arena,
        motion=MotionSpec(
            speed_mps=s.robots.speed,
            sample_rate_hz=s.robots.sample_rate,
            spread_deg=s.robots.spread_deg,
            epsilon_m=s.mission.epsilon,
        ),
        first_horizon_s=s.mission.first_horizon,
        horizon_s=s.mission.horizon,
        decision_time_s=s.mission.decision_time_s,
        message_log=s.mission.message_log,
        seed=s.seed,
        faults=spec.faults,
        crash_at_s=spec.faults.crash_times().get(robot),
    )
