"""Files a mission writes with ``--out DIR``: result.json, scenario.toml, legs.csv, messages.csv,
decisions.csv, knowledge.npz, snapshots.json (with ``--snapshot-at``), figures.

A run folder holds one run: :func:`check_out_dir` refuses a non-empty folder (unless forced) and
one that cannot be written, before the mission starts; :func:`clear_out_dir` removes an earlier
run's files (only ours: :data:`OUR_FILES`) so that none of its figures stays beside the new
result.
"""

from __future__ import annotations

import csv
import fnmatch
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from swarm.errors import OutputError
from swarm.mission.result import MissionResult
from swarm.mission.runner import KNOWLEDGE_ROBOTS, MissionOutcome
from swarm.mission.spec import MissionSpec
from transport.faults import CAUSES
from transport.messages import DECISION_COLUMNS, EVENT_COLUMNS

__all__ = [
    "OUR_FILES",
    "check_out_dir",
    "clear_out_dir",
    "default_out_dir",
    "knowledge_frames",
    "mission_title",
    "snapshot_summary",
    "write_messages_csv",
    "write_outputs",
]

OUR_FILES = (
    "result.json",
    "scenario.toml",
    "legs.csv",
    "messages.csv",
    "decisions.csv",
    "knowledge.npz",
    "snapshots.json",
    "snapshot.png",
    "snapshot_t*.png",
    "mission.gif",
)
"""The names (glob patterns) of the files a mission writes into its folder."""


def default_out_dir(spec: MissionSpec, root: Path = Path("runs")) -> Path:
    """``runs/<scenario>-<policy>-n<robots>-seed<S>-<run suffix>``: unique per run.

    The suffix is the run id's last chunk (the random part of a generated id), so two runs of
    one setting never share a folder, and the name says what ran.
    """
    s = spec.scenario
    suffix = spec.run.rsplit("-", 1)[-1]
    policy = s.policy.name.replace(":", "_")  # an import path: no ':' in a folder name
    return root / f"{s.name}-{policy}-n{s.robots.count}-seed{s.seed}-{suffix}"


def _ours(name: str) -> bool:
    return any(fnmatch.fnmatchcase(name, pattern) for pattern in OUR_FILES)


def _probe(directory: Path, out: Path) -> None:
    try:
        fd, name = tempfile.mkstemp(dir=directory, prefix=".swarm-probe-")
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        raise OutputError(
            f"output directory {out}: cannot write in {directory} ({exc.strerror or exc})"
        ) from None


def check_out_dir(out: Path, *, force: bool = False) -> None:
    """Refuse an output folder the mission could not use, before it starts; changes nothing.

    Args:
        out: the folder (it may not exist yet).
        force: accept a non-empty folder (its files of an earlier run are replaced).

    Raises:
        OutputError: ``out`` is not a directory, is not empty (without ``force``), or cannot be
            created or written.
    """
    out = Path(out)
    if out.exists() or out.is_symlink():
        if not out.is_dir():
            raise OutputError(f"output directory {out} exists and is not a directory")
        if not force:
            names = sorted(p.name for p in out.iterdir())
            if names:
                shown = ", ".join(names[:4]) + (", ..." if len(names) > 4 else "")
                raise OutputError(
                    f"output directory {out} is not empty ({shown}); pass --force to replace "
                    "an earlier run's files there, or choose another --out"
                )
        _probe(out, out)
        return
    parent = out.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise OutputError(f"output directory {out} cannot be created: {parent} is not a directory")
    _probe(parent, out)


def clear_out_dir(out: Path) -> list[Path]:
    """Remove an earlier run's files from ``out`` (only :data:`OUR_FILES`); returns them."""
    out = Path(out)
    if not out.is_dir():
        return []
    removed = []
    for p in sorted(out.iterdir()):
        if _ours(p.name) and (p.is_file() or p.is_symlink()):
            p.unlink()
            removed.append(p)
    return removed


LEG_COLUMNS = ["robot", "leg", "t_start_s", "t_end_s", "x0_m", "y0_m", "x1_m", "y1_m"]
MESSAGE_COLUMNS = list(EVENT_COLUMNS)
DECISIONS_COLUMNS = ["robot", *DECISION_COLUMNS]


def write_outputs(
    out: MissionOutcome, result: MissionResult, out_dir: Path, *, plot: bool = False
) -> list[Path]:
    """Write the mission's files into ``out_dir`` (created); returns the paths written.

    Raises:
        OSError: a file could not be written (the caller still has ``result``).
    """
    from scenarios import dumps_scenario

    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    path = out_dir / "result.json"
    path.write_text(json.dumps(result.model_dump(mode="json"), indent=2) + "\n")
    written.append(path)

    try:
        scenario_text = dumps_scenario(out.spec.scenario)
    except TypeError:  # a fault value TOML cannot express (only from the Python API)
        scenario_text = None
    if scenario_text is not None:
        path = out_dir / "scenario.toml"
        path.write_text(scenario_text)
        written.append(path)

    path = out_dir / "legs.csv"
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(LEG_COLUMNS)
        for robot, track in sorted(out.simulator.tracks.items()):
            for k, (t0, t1, a, b) in enumerate(track.legs):
                w.writerow([robot, k, t0, t1, a[0], a[1], b[0], b[1]])
    written.append(path)

    path = out_dir / "messages.csv"
    write_messages_csv(path, [rep.events for rep in out.reports.values()])
    written.append(path)

    path = out_dir / "decisions.csv"
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(DECISIONS_COLUMNS)
        for robot, rep in sorted(out.reports.items()):
            for row in rep.decision_log.tolist():
                w.writerow([robot, *("" if math.isnan(v) else repr(v) for v in row)])
    written.append(path)

    frames = knowledge_frames(out)
    if frames:
        path = out_dir / "knowledge.npz"
        _write_knowledge(path, frames, out.spec.scenario.arena.bounds)
        written.append(path)

    if out.snapshots:
        path = out_dir / "snapshots.json"
        path.write_text(json.dumps(snapshot_summary(out), indent=2) + "\n")
        written.append(path)

    if plot:
        written.extend(_figures(out, out_dir))
    return written


def write_messages_csv(path: Path, logs: list[np.ndarray]) -> None:
    """messages.csv: the robots' message logs (``EVENT_COLUMNS`` arrays, in robot order) as rows
    of ``MessageEvent``, sorted by (t_send_s, sender, seq, receiver), ties in log order.

    The text the csv module writes for those rows (floats by repr, booleans as True/False, an
    undelivered message's t_deliver_s empty, CRLF line ends), written without building a row
    object per message: a 1000-robot mission logs millions of them.
    """
    events = np.concatenate([np.asarray(e).reshape(-1, len(EVENT_COLUMNS)) for e in logs] or
                            [np.empty((0, len(EVENT_COLUMNS)))])  # fmt: skip
    order = np.lexsort((events[:, 2], events[:, 3], events[:, 1], events[:, 0]))  # stable
    causes = ("", *CAUSES)
    with path.open("w", newline="") as fh:
        fh.write(",".join(MESSAGE_COLUMNS) + "\r\n")
        rows = events[order].tolist()
        for start in range(0, len(rows), 65536):
            fh.write("".join(
                f"{t!r},{int(snd)},{int(rcv)},{int(seq)},{int(size)},{bool(ok)},"
                f"{causes[int(cause)]},{repr(t_del) if ok else ''}\r\n"
                for t, snd, rcv, seq, size, ok, cause, t_del in rows[start : start + 65536]
            ))  # fmt: skip


def knowledge_frames(
    out: MissionOutcome, max_robots: int = KNOWLEDGE_ROBOTS
) -> list[tuple[float, int, np.ndarray, np.ndarray]]:
    """The robots' knowledge maps a mission has, as ``(t, robot, mean, std)`` in time order:
    each snapshot (``--snapshot-at``), then the end. Only the lowest ``max_robots`` ids and the
    finder are kept (what knowledge.npz and the viewer show)."""
    t_end = float(out.end.t_end) if out.end is not None else float(out.simulator.t_max)
    moments = [*sorted(out.snapshots.items()), (t_end, out.knowledge)]
    ids = sorted({i for _t, rs in moments for i, k in rs.items() if k.std is not None})
    keep = set(ids[:max_robots])
    if out.end is not None and out.end.robot is not None:
        keep.add(out.end.robot)
    return [
        (float(t), i, np.asarray(k.mean), np.asarray(k.std))
        for t, replies in moments
        for i, k in sorted(replies.items())
        if i in keep and k.std is not None
    ]


def _write_knowledge(path: Path, frames: list, bounds) -> None:
    """knowledge.npz: ``t`` and ``robot`` (one entry per map), ``mean`` and ``std`` (float32,
    (maps, ny, nx)) and the arena ``bounds`` the grids span (first and last nodes)."""
    np.savez_compressed(
        path,
        t=np.array([f[0] for f in frames], dtype=float),
        robot=np.array([f[1] for f in frames], dtype=np.int64),
        mean=np.stack([f[2] for f in frames]).astype(np.float32),
        std=np.stack([f[3] for f in frames]).astype(np.float32),
        bounds=np.asarray(bounds, dtype=float),
    )


def snapshot_summary(out: MissionOutcome) -> list[dict]:
    """Per snapshot time: each robot's mapping RMSE, their mean, and the data each model had."""
    sim = out.simulator
    rows = []
    for t, replies in sorted(out.snapshots.items()):
        rmse = {str(i): sim.mapping_rmse(k) for i, k in sorted(replies.items())}
        rows.append(
            {
                "t_s": t,
                "mapping_rmse_mean": sum(rmse.values()) / len(rmse) if rmse else None,
                "mapping_rmse": rmse,
                "n_obs": {str(i): k.n_obs for i, k in sorted(replies.items())},
                "decisions": {str(i): k.decisions for i, k in sorted(replies.items())},
            }
        )
    return rows


def mission_title(scenario) -> str:
    """``case2 · bayes-swarm α=auto · seed 1 · 5 robots`` (α only for a policy that takes it):
    the title of the figures and of the viewer's recording."""
    from swarm.mission.spec import policy_param

    alpha = policy_param(scenario, "alpha")
    policy = scenario.policy.name
    if isinstance(alpha, int | float) and not isinstance(alpha, bool):
        policy += f" α={alpha:g}"
    elif isinstance(alpha, str):  # "auto": the adaptive α
        policy += f" α={alpha}"
    return f"{scenario.name} · {policy} · seed {scenario.seed} · {scenario.robots.count} robots"


def _figures(out: MissionOutcome, out_dir: Path) -> list[Path]:
    from swarm.analysis.plots import animate_mission, plot_snapshot

    sim = out.simulator
    grid = sim.field.grid(100)
    legs = {i: sim.legs_travelled(i) for i in sim.tracks}  # cut at crashes and deaths
    t_end = float(out.end.t_end) if out.end is not None else float(sim.t_max)
    if not out.knowledge:
        return []
    focus = out.end.robot if out.end is not None and out.end.robot in out.knowledge else None
    if focus is None:
        focus = min(out.knowledge)
    name = mission_title(out.spec.scenario)
    # One σ colour scale for every map of the run, so timed snapshots compare.
    moments = [*sorted(out.snapshots.items()), (t_end, out.knowledge)]
    std_limit = max(
        float(np.max(k.std)) for _t, rs in moments for k in rs.values() if k.std is not None
    )

    def snapshot(path: Path, t: float, who: int, k) -> Path:
        return plot_snapshot(
            path,
            field=grid,
            knowledge_mean=k.mean,
            knowledge_std=k.std,
            legs=legs,
            t=t,
            source=tuple(sim.source),
            focus_robot=who,
            shared_until={i: _last_broadcast(legs[i], t) for i in legs},
            title=f"{name}: robot {who} at t = {t:.1f} s",
            std_limit=std_limit,
        )

    written = [snapshot(out_dir / "snapshot.png", t_end, focus, out.knowledge[focus])]
    written.append(
        animate_mission(
            out_dir / "mission.gif",
            field=grid,
            legs=legs,
            t_end=t_end,
            source=tuple(sim.source),
            knowledge=[(t, rs[focus].std) for t, rs in moments if focus in rs],
            focus_robot=focus,
            std_limit=std_limit,
            title=name,
        )
    )
    for t, replies in sorted(out.snapshots.items()):
        if replies:
            who = focus if focus in replies else min(replies)
            written.append(snapshot(out_dir / f"snapshot_t{t:g}.png", t, who, replies[who]))
    return written


def _last_broadcast(legs: list, t: float) -> float:
    """A robot broadcasts a leg's observations when it starts the next leg."""
    starts = [t0 for t0, _t1, _a, _b in legs if t0 <= t]
    return max(starts) if starts else 0.0
