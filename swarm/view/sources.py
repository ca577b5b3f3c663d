"""Sources that feed a :class:`~swarm.view.content.MissionView`.

- :class:`LiveSource` follows a run through :class:`transport.observe.MissionObserver` on a bus
  (the mission's own bus in one process, or a client of its hub): what the radio and the referee
  carry — positions and legs, planned segments, the robots' broadcast observations, the end. It
  never publishes.
- After the end, what lives inside the robots — their decision logs (x̄*, g, h, α), message
  logs (drops per cause) and knowledge maps — comes from the runner's outcome when the viewer
  shares its process (:func:`finish_from_outcome`), or from read-only queries of the robots'
  ``robot/<id>/report`` and ``robot/<id>/knowledge`` queryables (:func:`finish_from_robots`).
- :func:`replay_dir` replays a finished run from its output folder (``scenario.toml``,
  ``result.json``, ``legs.csv``, ``messages.csv``, ``decisions.csv``, ``knowledge.npz``).
"""

from __future__ import annotations

import asyncio
import csv
import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

from swarm.errors import UsageError
from swarm.view.content import MissionView, ViewSetup, drop_events

__all__ = [
    "LiveSource",
    "finish_from_outcome",
    "finish_from_robots",
    "replay_dir",
    "view_setup",
]

log = logging.getLogger(__name__)


def view_setup(scenario: Any, run: str, grid: int = 100) -> ViewSetup:
    """The static description of a mission of ``scenario`` (arena, truth, source, starts)."""
    from scenarios.fields import GaussianMixtureField
    from swarm.mission.outputs import mission_title

    field = GaussianMixtureField.from_scenario(scenario)
    source, _value = field.global_source()
    n = scenario.robots.count
    return ViewSetup(
        run=run,
        title=mission_title(scenario),
        bounds=scenario.arena.bounds,
        n_robots=n,
        starts=[tuple(scenario.robots.start_of(i)) for i in range(n)],
        field_values=field.grid(grid).values,
        source=tuple(float(v) for v in source),
        epsilon_m=float(scenario.mission.epsilon),
        sample_rate_hz=float(scenario.robots.sample_rate),
    )


class LiveSource:
    """Follow a run on ``bus`` and log what it carries to ``view``, read-only.

    Create it before the robots start (an observer sees only what is published after its
    subscription exists), then ``await run()``: it returns the ``MissionEnd`` (None if the
    observer was closed first).

    Args:
        view: where to log.
        bus: a bus on the mission's network.
        run: the run id.
    """

    def __init__(self, view: MissionView, bus: Any, run: str) -> None:
        from transport.observe import MissionObserver

        self.view = view
        # Every robot is asked for what the observer missed before the end is shown.
        robots = range(view.setup.n_robots)
        self.observer = MissionObserver(bus, run, maxlen=1_000_000, senders=robots)
        self.seen = {"plans": 0, "legs": 0, "ends": 0}

    def handle(self, item: Any) -> None:
        """Log one counted message (a ``Plan``, a ``Leg`` or the ``MissionEnd``)."""
        from transport.messages import Leg, MissionEnd, Plan

        msg, v = item.message, self.view
        if isinstance(msg, Plan):
            self.seen["plans"] += 1
            v.observations(msg.sender, msg.t, msg.obs_X, msg.obs_y)
            v.plan(msg.sender, msg.t, msg.position, msg.waypoint)
        elif isinstance(msg, Leg):
            self.seen["legs"] += 1
            v.leg(msg.sender, msg.t_start, msg.t_end, msg.start, msg.end)
        elif isinstance(msg, MissionEnd):
            self.seen["ends"] += 1
            v.end(msg.t_end, msg.reason, msg.robot)

    async def run(self) -> Any:
        """Log every message until the mission's end; returns the ``MissionEnd``."""
        async for item in self.observer:
            self.handle(item)
        self.view.flush()
        return self.observer.end

    def close(self) -> None:
        """Stop following."""
        self.observer.close()


def _focus(end: Any, n: int) -> list[int]:
    first = [end.robot] if end is not None and end.robot is not None else []
    return list(dict.fromkeys([*first, *range(n)]))


def finish_from_outcome(view: MissionView, outcome: Any) -> None:
    """What the runner collected after the end (in the viewer's process): every robot's
    decision log and message log, and the knowledge maps (snapshots and the end)."""
    from swarm.mission.outputs import knowledge_frames

    for robot, rep in sorted(outcome.reports.items()):
        view.decisions(robot, rep.decision_log)
    view.messages(
        drop_events(e._asdict() for rep in outcome.reports.values() for e in rep.message_events())
    )
    view.knowledge(knowledge_frames(outcome))
    view.flush()


async def finish_from_robots(
    view: MissionView, bus: Any, run: str, n_robots: int, end: Any, *, timeout_s: float = 10.0
) -> int:
    """Ask each robot for its report and its knowledge (read-only queries; a robot's answer
    changes nothing in it) right after the end, while the robots are still up; returns how
    many answered. Robots that do not answer are left out."""
    from transport import keys
    from transport.codec import Codec
    from transport.errors import DecodeError
    from transport.messages import KnowledgeQuery, KnowledgeReply, RobotReport

    s = view.setup
    codec = Codec(s.bounds, compact=True)
    t_end = float(end.t_end) if end is not None else view.t_seen
    frames, events, answered = [], [], 0

    async def one(i: int) -> None:
        nonlocal answered
        for r in await bus.query(keys.report(run, i), b"", timeout_s=timeout_s):
            rep = codec.decode(r.payload, RobotReport) if r.ok else None
            if isinstance(rep, RobotReport) and rep.sender == i:
                answered += 1
                view.decisions(i, rep.decision_log)
                events.extend(e._asdict() for e in rep.message_events())
                break
        q = KnowledgeQuery(run=run, sender=keys.SIM_ID, seq=i, t=t_end, bounds=s.bounds,
                           nx=100, ny=100)  # fmt: skip
        for r in await bus.query(keys.knowledge(run, i), codec.encode(q), timeout_s=timeout_s):
            k = codec.decode(r.payload, KnowledgeReply) if r.ok else None
            if isinstance(k, KnowledgeReply) and not isinstance(k, DecodeError):
                frames.append((t_end, i, np.asarray(k.mean), np.asarray(k.std)))
                break

    from swarm.mission.runner import KNOWLEDGE_ROBOTS

    for i in range(n_robots):
        await one(i)
    keep = set(_focus(end, n_robots)[: KNOWLEDGE_ROBOTS + 1])
    view.messages(drop_events(events))
    view.knowledge([f for f in frames if f[1] in keep])
    view.flush()
    return answered


# -- replay ------------------------------------------------------------------------------------


def _rows(path: Path) -> list[dict[str, str]]:
    if not path.exists():
        return []
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def _f(v: str) -> float:
    return math.nan if v in ("", None) else float(v)


def load_run(folder: Path) -> tuple[Any, dict[str, Any]]:
    """The scenario and the result of a run folder.

    Raises:
        UsageError: not a run folder (no ``result.json``) or no ``scenario.toml``.
    """
    from scenarios import load_scenario

    folder = Path(folder)
    if not (folder / "result.json").is_file():
        raise UsageError(
            f"{folder} is not a run folder (no result.json): pass the --out folder of "
            "'swarm run' (or 'swarm sim')"
        )
    if not (folder / "scenario.toml").is_file():
        raise UsageError(
            f"{folder} has no scenario.toml (written by 'swarm run --out' since the viewer "
            "came); run the mission again with --out"
        )
    result = json.loads((folder / "result.json").read_text())
    return load_scenario(folder / "scenario.toml"), result


def replay_dir(view: MissionView, folder: Path) -> dict[str, int]:
    """Log a finished run from its folder: legs (paths, positions, planned segments), the
    observations each leg sensed (the referee's noisy readings, recomputed from the scenario's
    seed exactly as the simulator drew them), decisions, drops, knowledge maps, the end.
    Returns counts of what was logged (legs, plans, observations, decisions, maps)."""
    from transport.faults import FaultConfig
    from transport.geometry import leg_samples

    folder = Path(folder)
    scenario, result = load_run(folder)
    t_end = float(result["t_end_s"])
    crashes = FaultConfig.from_args([], base=scenario.faults or None).crash_times()
    legs = sorted(
        (
            (_f(r["t_start_s"]), int(r["robot"]), int(r["leg"]), r)
            for r in _rows(folder / "legs.csv")
        ),
        key=lambda e: (e[0], e[1], e[2]),
    )
    sensor = _Sensor(scenario)
    counts = {"legs": 0, "plans": 0, "observations": 0, "decisions": 0, "maps": 0}
    for t0, robot, _k, r in legs:
        t1 = _f(r["t_end_s"])
        a, b = (_f(r["x0_m"]), _f(r["y0_m"])), (_f(r["x1_m"]), _f(r["y1_m"]))
        view.plan(robot, t0, a, b)  # a leg starts where its Plan was broadcast
        view.leg(robot, t0, t1, a, b)
        counts["legs"] += 1
        counts["plans"] += 1
        _, pts = leg_samples(np.asarray(a), np.asarray(b), t0, t1, scenario.robots.sample_rate)
        values = sensor.read(robot, pts)  # drawn in leg order, as the robot asked
        if t1 <= min(t_end, crashes.get(robot, math.inf)) and len(pts):
            view.observations(robot, t1, pts, values)
            counts["observations"] += len(pts)
    for robot, rows in _decision_rows(folder / "decisions.csv").items():
        view.decisions(robot, rows)
        counts["decisions"] += len(rows)
    view.messages(drop_events(_rows(folder / "messages.csv")))
    frames = _knowledge(folder / "knowledge.npz")
    view.knowledge(frames)
    counts["maps"] = len(frames)
    view.end(t_end, str(result["reason"]), result.get("found_by"))
    view.flush()
    return counts


class _Sensor:
    """The simulator's readings, recomputed: the noise-free field plus noise keyed by (seed,
    robot, sample index) — ``scenarios.simulator.Simulator.sense`` with the same keys."""

    def __init__(self, scenario: Any) -> None:
        from scenarios.fields import GaussianMixtureField

        self.field = GaussianMixtureField.from_scenario(scenario)
        self.seed = scenario.seed
        self.noise_std = float(scenario.field.noise_std)
        self.index: dict[int, int] = {}

    def read(self, robot: int, points: np.ndarray) -> np.ndarray:
        from transport.rng import keyed_rng

        first = self.index.get(robot, 0)
        self.index[robot] = first + len(points)
        if not len(points):
            return np.empty(0)
        values = self.field.value(points)
        if self.noise_std > 0.0:
            noise = [
                keyed_rng(self.seed, "noise", robot, first + i).standard_normal()
                for i in range(len(points))
            ]
            values = values + self.noise_std * np.asarray(noise)
        return values


def _decision_rows(path: Path) -> dict[int, np.ndarray]:
    from transport.messages import DECISION_COLUMNS

    out: dict[int, list[list[float]]] = {}
    for r in _rows(path):
        out.setdefault(int(r["robot"]), []).append([_f(r[c]) for c in DECISION_COLUMNS])
    return {k: np.asarray(v, dtype=float) for k, v in sorted(out.items())}


def _knowledge(path: Path) -> list[tuple[float, int, np.ndarray, np.ndarray]]:
    if not path.exists():
        return []
    with np.load(path) as z:
        return [
            (float(t), int(r), z["mean"][k], z["std"][k])
            for k, (t, r) in enumerate(zip(z["t"], z["robot"], strict=True))
        ]


async def follow_in_process(view: MissionView, bus: Any, run: str) -> LiveSource:
    """A :class:`LiveSource` on the mission's own bus with its task started (for the runner's
    ``on_bus`` hook); ``await source.task`` after the mission."""
    source = LiveSource(view, bus, run)
    source.task = asyncio.ensure_future(source.run())  # type: ignore[attr-defined]
    return source
