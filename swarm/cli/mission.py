"""``swarm run``, ``sim``, ``agents``, ``hub`` (and ``certs``): one mission, here or across
machines.

Every mission command builds its spec and checks its output folder before any work starts
(``--dry-run`` stops there and prints the spec), records where its result comes from
(``provenance``), and prints the ``--json`` result even when writing the files fails.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from swarm.cli import security, view
from swarm.cli.argtypes import (
    ALPHA,
    ID_RANGE,
    NONNEG_INT,
    POSITIVE_FLOAT,
    POSITIVE_INT,
    TIMES,
    parse_params,
)
from swarm.errors import RunFailed, UsageError

__all__ = ["COMMANDS", "add_parsers", "mission_spec", "spec_summary"]


def _mission_options(p: argparse.ArgumentParser, *, count_flag: str = "--robots") -> None:
    p.add_argument("scenario", help="built-in name (see 'swarm scenarios') or a .toml path")
    p.add_argument(count_flag, dest="robots", type=POSITIVE_INT, help="swarm size")
    p.add_argument("--alpha", type=ALPHA, help="Bayes-Swarm exploitation weight: [0, 1] or auto")
    p.add_argument("--seed", type=NONNEG_INT, help="mission seed (default: the scenario's)")
    p.add_argument(
        "--policy",
        help="search policy: a name (see 'swarm policies') or an import path package.module:Class",
    )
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


def _out_options(p: argparse.ArgumentParser, plot_help: str = "") -> None:
    p.add_argument(
        "--out", type=Path, help="write result.json, scenario.toml, legs.csv, messages.csv here"
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="use a non-empty --out: an earlier run's files there are removed first",
    )
    p.add_argument("--plot", action="store_true", help=plot_help or "also write the figures")


def add_parsers(sub: Any) -> None:
    """Add ``run``, ``sim``, ``agents``, ``hub`` and ``certs`` to the CLI's subparsers."""
    run = sub.add_parser("run", help="run one mission")
    _mission_options(run)
    run.add_argument(
        "--processes", type=NONNEG_INT, default=0, help="worker processes (0: all in this one)"
    )
    _out_options(
        run,
        "also write snapshot.png and mission.gif (default --out: "
        "runs/<scenario>-<policy>-n<robots>-seed<S>-<run>)",
    )
    _snapshot_option(run)
    run.add_argument("--json", action="store_true", help="print the result as one JSON object")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    view.add_view_options(run)
    run.add_argument(
        "--dry-run",
        dest="dry_run",
        action="store_true",
        help="check everything a run checks (spec, --out, certificates), print the spec, stop",
    )
    security.add_tls_options(run)

    hub = sub.add_parser("hub", help="run a Zenoh hub (router) for missions across machines")
    hub.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="where to listen (repeatable; default tcp/127.0.0.1:7447, tls/... with --tls)",
    )
    security.add_hub_options(hub)

    sim = sub.add_parser("sim", help="simulator + clock coordinator of a mission across machines")
    _mission_options(sim)
    sim.add_argument("--connect", action="append", required=True, metavar="ENDPOINT")
    sim.add_argument("--run", dest="run_id", required=True, help="run id shared with the agents")
    _out_options(sim)
    _snapshot_option(sim)
    sim.add_argument("--json", action="store_true")
    security.add_client_options(sim, default_role="sim")

    agents = sub.add_parser("agents", help="host robots of a mission across machines")
    _mission_options(agents, count_flag="--swarm-size")
    agents.add_argument("--connect", action="append", required=True, metavar="ENDPOINT")
    agents.add_argument("--run", dest="run_id", required=True)
    agents.add_argument(
        "--robots", dest="ids", type=ID_RANGE, required=True, help="robot ids, e.g. 0-4"
    )
    security.add_client_options(agents, default_role=None)

    security.add_parsers(sub)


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


def _command(args: argparse.Namespace) -> list[str] | None:
    """This process's command line (``["swarm", "run", ...]``) if it was started as one (the
    console script or ``python -m swarm.cli``); None when ``main`` was called from Python."""
    program = Path(sys.argv[0])
    started = program.name == "swarm" or program.parts[-3:] == ("swarm", "cli", "__main__.py")
    if started and args.command in sys.argv[1:]:
        return ["swarm", *sys.argv[1:]]
    return None


def _prepare_out(args: argparse.Namespace, out_dir: Path | None) -> None:
    """Check ``out_dir`` before the mission (exit 2 if unusable); with ``--force`` and not
    ``--dry-run``, remove an earlier run's files from it."""
    from swarm.mission.outputs import check_out_dir, clear_out_dir

    if out_dir is None:
        if getattr(args, "force", False):
            raise UsageError("--force goes with --out (or --plot): there is no folder to replace")
        return
    check_out_dir(out_dir, force=args.force)
    if args.force and not getattr(args, "dry_run", False):
        for p in clear_out_dir(out_dir):
            print(f"removed {p}", file=sys.stderr)


def _finish(outcome, args: argparse.Namespace, out_dir: Path | None) -> int:
    from swarm.mission.outputs import write_outputs
    from swarm.mission.result import assemble_result, provenance

    result = assemble_result(outcome, provenance=provenance(outcome.spec, _command(args)))
    failure: OSError | None = None
    if out_dir is not None:
        try:
            for p in write_outputs(outcome, result, out_dir, plot=args.plot):
                print(f"wrote {p}", file=sys.stderr)
        except OSError as exc:
            failure = exc
    # The result is printed whatever happened to the files: the mission itself ran.
    if args.json:
        print(json.dumps(result.model_dump(mode="json")), flush=True)
    else:
        _summary(result)
    if failure is not None:
        reason = failure.strerror or str(failure)
        detail = f"{failure.filename}: {reason}" if failure.filename else reason
        raise RunFailed(
            f"the mission ran, but its files could not be written to {out_dir} ({detail}); "
            "the result was printed" + ("" if args.json else " above")
        )
    if result.status != "complete":
        where = f" in {out_dir}" if out_dir is not None else ""
        raise RunFailed(
            f"run {result.run_id} aborted at t = {result.t_end_s:g} s before the referee ended "
            f"it; the partial result was written{where} and printed"
        )
    return 0


def spec_summary(spec, *, processes: int = 0, out: Path | None = None) -> dict[str, Any]:
    """What a mission would run, as printed by ``swarm run --dry-run``: the spec's settings,
    the policy parameters in effect and the scenario's digest (as ``provenance`` records)."""
    from swarm.mission.result import provenance

    s = spec.scenario
    prov = provenance(spec)
    return {
        "run_id": spec.run,
        "scenario": s.name,
        "scenario_sha256": prov["scenario_sha256"],
        "policy": s.policy.name,
        "params": prov["params"],
        "robots": s.robots.count,
        "seed": s.seed,
        "t_max_s": s.mission.t_max,
        "clock": spec.clock,
        "speed": spec.speed,
        "faults": spec.faults.model_dump(mode="json", exclude_defaults=True),
        "snapshot_times": list(spec.snapshot_times),
        "processes": processes,
        "out": None if out is None else str(out),
        "version": prov["version"],
        "git_commit": prov["git_commit"],
    }


def _print_summary(summary: dict[str, Any], as_json: bool) -> None:
    if as_json:
        print(json.dumps(summary))
        return
    for k, v in summary.items():
        print(f"{k}: {json.dumps(v) if isinstance(v, dict | list) else v}")


def _run_client(coro, args: argparse.Namespace) -> Any:
    """:func:`run_async` for a client of a hub: an unreachable hub says what to check with TLS
    (a refused certificate looks the same to Zenoh as no hub at all)."""
    from transport.errors import HubUnreachable

    try:
        return run_async(coro)
    except HubUnreachable as exc:
        if getattr(args, "tls", None) is None:
            raise
        raise HubUnreachable(
            f"{exc}; with --tls also check that the hub runs with --tls, that this "
            f"certificate ({args.role}) comes from the hub's CA, and that the hub's "
            "certificate names the address dialled ('swarm certs init --host ADDRESS')"
        ) from exc


def cmd_run(args: argparse.Namespace) -> int:
    from swarm.mission.outputs import default_out_dir
    from swarm.mission.runner import run_mission

    spec = mission_spec(args)
    out_dir = args.out
    if args.plot and out_dir is None:
        out_dir = default_out_dir(spec)
    placement = security.run_placement(args, spec.scenario.robots.count)
    options = view.sink_options(args) if view.wants_view(args) else None  # checked first
    _prepare_out(args, out_dir)
    if args.dry_run:
        _print_summary(spec_summary(spec, processes=args.processes, out=out_dir), args.json)
        return 0
    where = placement if placement is not None else args.processes
    progress, update = _progress_bar(spec.scenario.mission.t_max, not args.quiet)
    if options is not None:
        return _run_viewed(spec, where, args, out_dir, options, progress, update)
    with progress:
        outcome = run_async(run_mission(spec, where, progress=update, on_start=_announce))
    return _finish(outcome, args, out_dir)


def _run_viewed(spec, where, args: argparse.Namespace, out_dir, options, progress, update) -> int:
    """``swarm run --view`` / ``--record``: the viewer fed from this process (docs/viewing.md)."""
    from swarm.view.session import run_viewed

    with progress:
        outcome, viewer = run_async(
            run_viewed(
                spec,
                where,
                sink_options=options,
                on_open=view.announce,
                progress=update,
                on_start=_announce,
            )
        )
    try:
        return _finish(outcome, args, out_dir)
    finally:
        view.keep_serving(viewer, args)


def cmd_sim(args: argparse.Namespace) -> int:
    from swarm.mission.placement import External
    from swarm.mission.runner import run_mission

    spec = mission_spec(args, run_id=args.run_id)
    role = args.role or "sim"
    args.role = role
    config = security.client_config(args, args.connect, role)
    _prepare_out(args, args.out)

    def announce(run_id: str, endpoints: list[str]) -> None:
        _announce(run_id, endpoints)
        print(f"simulator: waiting for {spec.scenario.robots.count} robots", file=sys.stderr)

    owners = None
    if args.tls is not None:
        from swarm.certs import load_roles

        owners = {**load_roles(args.tls).agents, role: (-1,)}
    outcome = _run_client(
        run_mission(spec, External(config, owners=owners), on_start=announce), args
    )
    return _finish(outcome, args, args.out)


def cmd_agents(args: argparse.Namespace) -> int:
    from swarm.mission.hosting import host_robots
    from transport.bus import Bus

    spec = mission_spec(args, run_id=args.run_id)
    n = spec.scenario.robots.count
    bad = [i for i in args.ids if i >= n]
    if bad:
        raise UsageError(f"--robots {bad} are not in a swarm of {n} (ids 0..{n - 1})")
    role = args.role
    if args.tls is not None:
        role = security.agents_role(args.tls, args.ids, args.role)
        args.role = role
    config = security.client_config(args, args.connect, role)

    async def main() -> None:
        async with await Bus.open(config) as bus:
            await host_robots(bus, spec, args.ids)

    _run_client(main(), args)
    return 0


def cmd_hub(args: argparse.Namespace) -> int:
    from transport.bus import Bus

    config = security.hub_config(args, args.listen)

    async def main() -> None:
        async with await Bus.open(config) as bus:
            print(f"hub listening on {', '.join(bus.locators)} (Ctrl-C to stop)", file=sys.stderr)
            if config.access_control is not None:
                print(f"hub: access control from {args.tls}/roles.json", file=sys.stderr)
            await asyncio.Event().wait()

    with contextlib.suppress(KeyboardInterrupt):
        run_async(main())
    return 0


def run_async(coro) -> Any:
    """Run ``coro`` to completion with one BLAS thread in this process."""
    from swarm.mission.runner import run_pinned

    return run_pinned(coro)


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "run": cmd_run,
    "sim": cmd_sim,
    "agents": cmd_agents,
    "hub": cmd_hub,
    **security.COMMANDS,
}
