"""Files a mission writes with ``--out DIR``: result.json, legs.csv, messages.csv, snapshots.json
(with ``--snapshot-at``), figures."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from swarm.mission.result import MissionResult
from swarm.mission.runner import MissionOutcome
from transport.messages import EVENT_COLUMNS

__all__ = ["snapshot_summary", "write_outputs"]

LEG_COLUMNS = ["robot", "leg", "t_start_s", "t_end_s", "x0_m", "y0_m", "x1_m", "y1_m"]
MESSAGE_COLUMNS = list(EVENT_COLUMNS)


def write_outputs(
    out: MissionOutcome, result: MissionResult, out_dir: Path, *, plot: bool = False
) -> list[Path]:
    """Write the mission's files into ``out_dir`` (created); returns the paths written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    path = out_dir / "result.json"
    path.write_text(json.dumps(result.model_dump(mode="json"), indent=2) + "\n")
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
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(MESSAGE_COLUMNS)
        rows = [row for rep in out.reports.values() for row in rep.message_events()]
        rows.sort(key=lambda r: (r.t_send_s, r.sender, r.seq, r.receiver))
        for row in rows:
            w.writerow(["" if v is None else v for v in row])
    written.append(path)

    if out.snapshots:
        path = out_dir / "snapshots.json"
        path.write_text(json.dumps(snapshot_summary(out), indent=2) + "\n")
        written.append(path)

    if plot:
        written.extend(_figures(out, out_dir))
    return written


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
            title=f"{out.spec.scenario.name}: robot {who} at t = {t:.1f} s",
        )

    written = [snapshot(out_dir / "snapshot.png", t_end, focus, out.knowledge[focus])]
    written.append(
        animate_mission(
            out_dir / "mission.gif", field=grid, legs=legs, t_end=t_end, source=tuple(sim.source)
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
