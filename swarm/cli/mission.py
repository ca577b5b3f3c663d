"""``swarm run``, ``sim``, ``agents`` and ``hub``: one mission, here or across machines."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from swarm.cli.argtypes import (
    ALPHA,
    ID_RANGE,
    NONNEG_INT,
    POSITIVE_FLOAT,
    POSITIVE_INT,
    TIMES,
    parse_params,
)
from swarm.errors import UsageError

__all__ = ["COMMANDS", "add_parsers", "mission_spec"]


def _mission_options(p: argparse.ArgumentParser, *, count_flag: str = "--robots") -> None:
    p.add_argument("scenario", help="built-in name (see 'swarm scenarios') or a .toml path")
    p.add_argument(count_flag, dest="robots", type=POSITIVE_INT, help="swarm size")
    p.add_argument("--alpha", type=ALPHA, help="Bayes-Swarm exploitation weight: [0, 1] or auto")
    p.add_argument("--seed", type=NONNEG_INT, help="mission seed (default: the scenario's)")
    p.add_argument("--policy", help="search policy (see 'swarm policies')")
    p.add_argument("--t-max", dest="t_max", type=POSITIVE_FLOAT, help="mission time limit, s")
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="policy parameter (repeatable), e.g. --param refit_every=2",
    )
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="radio fault (repeatable): loss=0.1, range=5, latency=0.2, crash=2@150, ...",
    )
    p.add_argument("--clock", choices=["virtual", "wall"], default="virtual")
    p.add_argument("--speed", type=POSITIVE_FLOAT, default=1.0, help="wall-clock speed-up")


def _snapshot_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--snapshot-at",
        dest="snapshot_at",
        type=TIMES,
        default=(),
        metavar="T1,T2,...",
        help="also record every robot's knowledge at these mission times (s): snapshots.json "
        "with --out, snapshot_t<T>.png with --plot",
    )


def add_parsers(sub: Any) -> None:
    """Add ``run``, ``sim``, ``agents`` and ``hub`` to the CLI's subparsers."""
    run = sub.add_parser("run", help="run one mission")
    _mission_options(run)
    run.add_argument(
        "--processes", type=NONNEG_INT, default=0, help="worker processes (0: all in this one)"
    )
    run.add_argument("--out", type=Path, help="write result.json, legs.csv, messages.csv here")
    run.add_argument("--plot", action="store_true", help="also write snapshot.png and mission.gif")
    _snapshot_option(run)
    run.add_argument("--json", action="store_true", help="print the result as one JSON object")
    run.add_argument("--quiet", action="store_true", help="no progress bar")

    hub = sub.add_parser("hub", help="run a Zenoh hub (router) for missions across machines")
    hub.add_argument("--listen", action="append", default=[], metavar="ENDPOINT")

    sim = sub.add_parser("sim", help="simulator + clock coordinator of a mission across machines")
    _mission_options(sim)
    sim.add_argument("--connect", action="append", required=True, metavar="ENDPOINT")
    sim.add_argument("--run", dest="run_id", required=True, help="run id shared with the agents")
    sim.add_argument("--out", type=Path)
    sim.add_argument("--plot", action="store_true")
    _snapshot_option(sim)
    sim.add_argument("--json", action="store_true")

    agents = sub.add_parser("agents", help="host robots of a mission across machines")
    _mission_options(agents, count_flag="--swarm-size")
    agents.add_argument("--connect", action="append", required=True, metavar="ENDPOINT")
    agents.add_argument("--run", dest="run_id", required=True)
    agents.add_argument(
        "--robots", dest="ids", type=ID_RANGE, required=True, help="robot ids, e.g. 0-4"
    )


def mission_spec(args: argparse.Namespace, run_id: str | None = None):
    """The mission spec of a mission command's arguments (see ``build_mission_spec``)."""
    from swarm.mission.spec import build_mission_spec

    return build_mission_spec(
        args.scenario,
        robots=args.robots,
        alpha=args.alpha,
        policy=args.policy,
        seed=args.seed,
        t_max=args.t_max,
        params=parse_params(args.param) or None,
        faults=args.fault,
        clock=args.clock,
        speed=args.speed,
        snapshot_times=tuple(getattr(args, "snapshot_at", ()) or ()),
        run_id=run_id,
    )


def _progress_bar(total: float, enabled: bool):
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    progress = Progress(
        TextColumn("[bold]sim t[/] {task.completed:7.1f}/{task.total:.0f} s"),
        BarColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        console=Console(stderr=True),
        disable=not enabled,
        transient=True,
    )
    task = progress.add_task("mission", total=total, info="")

    def update(t: float, counters: dict[str, Any]) -> None:
        progress.update(
            task,
            completed=min(t, total),
            info=f"events {counters.get('events', 0)}  legs {counters.get('legs', 0)}",
        )

    return progress, update


def _announce(run_id: str, endpoints: list[str]) -> None:
    where = f" on {', '.join(endpoints)}" if endpoints else " (in this process, no network)"
    print(f"run {run_id}{where}", file=sys.stderr)


def _summary(result) -> None:
    from rich.console import Console
    from rich.table import Table

    r = result
    table = Table(title=f"{r.scenario} · {r.policy} · {r.robots} robots · seed {r.seed}")
    table.add_column("metric")
    table.add_column("value", justify="right")
    done = f"{r.completion_time_s:.1f} s (robot {r.found_by})" if r.success else "—"
    rows = [
        ("success", "yes" if r.success else f"no ({r.reason})"),
        ("completion time", done),
        ("t_max", f"{r.t_max_s:.0f} s"),
        ("mapping RMSE", "—" if r.mapping_rmse is None else f"{r.mapping_rmse:.4f}"),
        ("decisions / robot", f"{r.decisions_per_robot:.1f}"),
        ("distance", f"{r.distance_m:.1f} m"),
        (
            "radio: sent / delivered / dropped",
            f"{r.messages_sent} / {r.messages_delivered} / {r.messages_dropped}",
        ),
        (
            "bytes / observation (all-in, codec)",
            f"{r.bytes_per_observation:.1f}, {r.bytes_per_observation_codec:.1f}",
        ),
        ("lost robots", ", ".join(map(str, r.lost_robots)) or "none"),
        (
            "decision p50 / p95",
            "—"
            if r.decision_ms_p50 is None
            else f"{r.decision_ms_p50:.1f} / {r.decision_ms_p95:.1f} ms",
        ),
        ("wall time", f"{r.wall_time_s:.2f} s"),
    ]
    for k, v in rows:
        table.add_row(k, v)
    Console().print(table)


def _finish(outcome, args: argparse.Namespace, out_dir: Path | None) -> int:
    from swarm.mission.outputs import write_outputs
    from swarm.mission.result import assemble_result

    result = assemble_result(outcome)
    if out_dir is not None:
        for p in write_outputs(outcome, result, out_dir, plot=args.plot):
            print(f"wrote {p}", file=sys.stderr)
    if args.json:
        print(json.dumps(result.model_dump(mode="json")))
    else:
        _summary(result)
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from swarm.mission.runner import run_mission

    spec = mission_spec(args)
    out_dir = args.out
    if args.plot and out_dir is None:
        out_dir = Path("runs") / f"{spec.scenario.name}-seed{spec.scenario.seed}"
    progress, update = _progress_bar(spec.scenario.mission.t_max, not args.quiet)
    with progress:
        outcome = run_async(run_mission(spec, args.processes, progress=update, on_start=_announce))
    return _finish(outcome, args, out_dir)


def cmd_sim(args: argparse.Namespace) -> int:
    from swarm.mission.placement import External
    from swarm.mission.runner import run_mission
    from transport.bus import BusConfig

    spec = mission_spec(args, run_id=args.run_id)

    def announce(run_id: str, endpoints: list[str]) -> None:
        _announce(run_id, endpoints)
        print(f"simulator: waiting for {spec.scenario.robots.count} robots", file=sys.stderr)

    outcome = run_async(
        run_mission(spec, External(BusConfig.client(args.connect)), on_start=announce)
    )
    return _finish(outcome, args, args.out)


def cmd_agents(args: argparse.Namespace) -> int:
    from swarm.mission.hosting import host_robots
    from transport.bus import Bus, BusConfig

    spec = mission_spec(args, run_id=args.run_id)
    n = spec.scenario.robots.count
    bad = [i for i in args.ids if i >= n]
    if bad:
        raise UsageError(f"--robots {bad} are not in a swarm of {n} (ids 0..{n - 1})")

    async def main() -> None:
        async with await Bus.open(BusConfig.client(args.connect)) as bus:
            await host_robots(bus, spec, args.ids)

    run_async(main())
    return 0


def cmd_hub(args: argparse.Namespace) -> int:
    from transport.bus import Bus, BusConfig

    listen = args.listen or ["tcp/127.0.0.1:7447"]

    async def main() -> None:
        async with await Bus.open(BusConfig.hub(listen)) as bus:
            print(f"hub listening on {', '.join(bus.locators)} (Ctrl-C to stop)", file=sys.stderr)
            await asyncio.Event().wait()

    with contextlib.suppress(KeyboardInterrupt):
        run_async(main())
    return 0


def run_async(coro) -> Any:
    """Run ``coro`` to completion with one BLAS thread in this process."""
    from agents.blas import pin_one_blas_thread

    pin_one_blas_thread()
    return asyncio.run(coro)


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "run": cmd_run,
    "sim": cmd_sim,
    "agents": cmd_agents,
    "hub": cmd_hub,
}
