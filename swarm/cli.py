"""The ``swarm`` command line.

Domain errors are caught at the top: one line ``error: ...`` on stderr and exit status 2 for bad
input (scenario, option values), 1 for a failed run. ``--json`` prints exactly one JSON object on
stdout; progress and logs go to stderr.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import os
import sys
from pathlib import Path
from typing import Any, NoReturn

from swarm.argtypes import FRACTION, NONNEG_INT, POSITIVE_FLOAT, POSITIVE_INT, TIMES

__all__ = ["main"]

log = logging.getLogger("swarm")

EXIT_BAD_INPUT = 2


class UsageError(Exception):
    """Bad command-line input; printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        # One clear line instead of argparse's usage dump; `--help` still shows the usage.
        self.exit(EXIT_BAD_INPUT, f"error: {self.prog}: {message} (see '{self.prog} --help')\n")


def _id_range(text: str) -> list[int]:
    """``0-9`` or ``0,2,5-7``."""
    out: list[int] = []
    try:
        for part in text.split(","):
            lo, _, hi = part.partition("-")
            a, b = int(lo), int(hi) if hi else int(lo)
            if a < 0 or b < a:
                raise ValueError
            out.extend(range(a, b + 1))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"must be robot ids like 0-9 or 0,2,5-7 (got {text!r})"
        ) from None
    return sorted(set(out))


# -- parsers ---------------------------------------------------------------------------------


def _mission_options(p: argparse.ArgumentParser, *, count_flag: str = "--robots") -> None:
    p.add_argument("scenario", help="built-in name (see 'swarm scenarios') or a .toml path")
    p.add_argument(count_flag, dest="robots", type=POSITIVE_INT, help="swarm size")
    p.add_argument("--alpha", type=FRACTION, help="Bayes-Swarm exploitation weight in [0, 1]")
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


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="swarm", description="Decentralized swarm robotic search over Zenoh")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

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

    sc = sub.add_parser("scenarios", help="list the built-in scenarios, or show one")
    sc.add_argument("action", nargs="?", choices=["list", "show"], default="list")
    sc.add_argument("name", nargs="?")
    sc.add_argument("--json", action="store_true")

    sub.add_parser("policies", help="list the search policies")

    bench = sub.add_parser("bench", help="performance figures as JSON")
    bench.add_argument("what", choices=["decision", "transport", "mission", "all"])
    bench.add_argument("--json", action="store_true", help="(always JSON; accepted for clarity)")
    bench.add_argument("--repeats", type=POSITIVE_INT, default=30)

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
        "--robots", dest="ids", type=_id_range, required=True, help="robot ids, e.g. 0-4"
    )

    from swarm import sweep_cli as _sweep

    _sweep.add_parser(sub)
    plot = sub.add_parser("plot", help="redraw a sweep's figures from its CSV")
    plot.add_argument("dir", type=Path)
    return parser


# -- commands --------------------------------------------------------------------------------


def _parse_params(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise UsageError(f"--param must be KEY=VALUE (got {item!r})")
        value: Any = text
        for conv in (int, float):
            try:
                value = conv(text)
                break
            except ValueError:
                continue
        if text.lower() in ("true", "false"):
            value = text.lower() == "true"
        out[key] = value
    return out


def mission_spec(args: argparse.Namespace, run_id: str | None = None):
    """Scenario + overrides + faults -> MissionSpec (raises ScenarioError / ConfigError)."""
    from scenarios import load_scenario
    from swarm.mission import MissionSpec, robot_policy
    from transport.errors import ConfigError
    from transport.faults import FaultConfig

    scenario = load_scenario(args.scenario)
    params = _parse_params(args.param)
    scenario = scenario.with_overrides(
        robots=args.robots,
        alpha=args.alpha,
        policy=args.policy,
        seed=args.seed,
        t_max=args.t_max,
        params=params or None,
    )
    faults = FaultConfig.from_args(args.fault, base=scenario.faults or None)
    snapshots = tuple(getattr(args, "snapshot_at", ()) or ())
    t_max = scenario.mission.t_max
    if snapshots and args.clock != "virtual":
        raise ConfigError(
            "--snapshot-at needs the virtual clock (on the wall clock the robots move on while "
            "the referee asks them, so a snapshot would be neither at its time nor harmless)"
        )
    if any(t >= t_max for t in snapshots):
        late = ", ".join(f"{t:g}" for t in snapshots if t >= t_max)
        raise ConfigError(f"--snapshot-at: {late} not before the time limit t_max = {t_max:g} s")
    spec = MissionSpec(
        scenario=scenario,
        run=run_id or MissionSpec.new_run_id(scenario),
        clock=args.clock,
        speed=args.speed,
        faults=faults,
        snapshot_times=snapshots,
    )
    robot_policy(spec, 0)  # an unknown policy or parameter fails here, before any process starts
    return spec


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


def cmd_run(args: argparse.Namespace) -> int:
    from swarm.mission import run_mission
    from swarm.outputs import write_outputs
    from swarm.results import assemble_result

    spec = mission_spec(args)
    out_dir = args.out
    if args.plot and out_dir is None:
        out_dir = Path("runs") / f"{spec.scenario.name}-seed{spec.scenario.seed}"
    progress, update = _progress_bar(spec.scenario.mission.t_max, not args.quiet)
    with progress:
        outcome = _run_async(run_mission(spec, args.processes, progress=update))
    result = assemble_result(outcome, args.processes)
    if out_dir is not None:
        paths = write_outputs(outcome, result, out_dir, plot=args.plot)
        for p in paths:
            print(f"wrote {p}", file=sys.stderr)
    if args.json:
        print(json.dumps(result.model_dump(mode="json")))
    else:
        _summary(result)
    return 0


def cmd_sim(args: argparse.Namespace) -> int:
    from swarm.mission import run_mission
    from swarm.outputs import write_outputs
    from swarm.results import assemble_result
    from transport.bus import BusConfig

    spec = mission_spec(args, run_id=args.run_id)
    print(
        f"simulator for run {spec.run}: waiting for {spec.scenario.robots.count} robots",
        file=sys.stderr,
    )
    outcome = _run_async(
        run_mission(spec, 0, bus_config=BusConfig.client(args.connect), external=True)
    )
    result = assemble_result(outcome, 0)
    if args.out is not None:
        write_outputs(outcome, result, args.out, plot=args.plot)
    if args.json:
        print(json.dumps(result.model_dump(mode="json")))
    else:
        _summary(result)
    return 0


def cmd_agents(args: argparse.Namespace) -> int:
    from swarm.mission import host_robots
    from transport.bus import Bus, BusConfig

    spec = mission_spec(args, run_id=args.run_id)
    n = spec.scenario.robots.count
    bad = [i for i in args.ids if i >= n]
    if bad:
        raise UsageError(f"--robots {bad} are not in a swarm of {n} (ids 0..{n - 1})")

    async def main() -> None:
        async with await Bus.open(BusConfig.client(args.connect)) as bus:
            await host_robots(bus, spec, args.ids)

    _run_async(main())
    return 0


def cmd_hub(args: argparse.Namespace) -> int:
    from transport.bus import Bus, BusConfig

    listen = args.listen or ["tcp/127.0.0.1:7447"]

    async def main() -> None:
        async with await Bus.open(BusConfig.hub(listen)) as bus:
            print(f"hub listening on {', '.join(bus.locators)} (Ctrl-C to stop)", file=sys.stderr)
            await asyncio.Event().wait()

    with contextlib.suppress(KeyboardInterrupt):
        _run_async(main())
    return 0


def cmd_scenarios(args: argparse.Namespace) -> int:
    from scenarios import GaussianMixtureField, builtin_names, load_scenario

    if args.action == "list":
        rows = []
        for name in builtin_names():
            s = load_scenario(name)
            rows.append((name, s.description, s.robots.count, s.mission.t_max, s.policy.alpha))
        if args.json:
            print(
                json.dumps(
                    [
                        dict(
                            zip(
                                ["name", "description", "robots", "t_max_s", "alpha"],
                                r,
                                strict=True,
                            )
                        )
                        for r in rows
                    ]
                )
            )
            return 0
        from rich.console import Console
        from rich.table import Table

        t = Table(title="built-in scenarios")
        for col in ("name", "description", "robots", "t_max (s)", "default α"):
            t.add_column(col)
        for r in rows:
            t.add_row(r[0], r[1], str(r[2]), f"{r[3]:g}", f"{r[4]:g}")
        Console().print(t)
        return 0
    if not args.name:
        raise UsageError("'swarm scenarios show' needs a scenario name or path")
    s = load_scenario(args.name)
    f = GaussianMixtureField.from_scenario(s)
    src, val = f.global_source()
    maxima = [(list(map(float, loc)), float(v)) for loc, v in f.local_maxima()]
    info = {
        "name": s.name,
        "description": s.description,
        "arena": [list(b) for b in s.arena.bounds],
        "source": {"location": [float(src[0]), float(src[1])], "value": float(val)},
        "local_maxima": [{"location": loc, "value": v} for loc, v in maxima[1:]],
        "robots": s.robots.model_dump(),
        "mission": s.mission.model_dump(),
        "policy": s.policy.model_dump(),
        "faults": s.faults,
        "seed": s.seed,
    }
    if args.json:
        print(json.dumps(info))
        return 0
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"{s.name}: {s.description}", show_header=False)
    t.add_row("arena (m)", str(info["arena"]))
    t.add_row("global source", f"({src[0]:.4f}, {src[1]:.4f}), f = {val:.5f}")
    for k, m in enumerate(info["local_maxima"], 1):
        loc = m["location"]
        t.add_row(f"local max {k}", f"({loc[0]:.3f}, {loc[1]:.3f}), f = {m['value']:.4f}")
    r = s.robots
    t.add_row(
        "robots",
        f"{r.count} from {tuple(r.start)}, V = {r.speed} m/s, "
        f"{r.sample_rate} Hz, spread {r.spread_deg:g}°",
    )
    m = s.mission
    t.add_row(
        "mission",
        f"ε = {m.epsilon} m, t_max = {m.t_max:g} s, horizons "
        f"{m.first_horizon:g} s then {m.horizon:g} s",
    )
    t.add_row("policy", f"{s.policy.name}, α = {s.policy.alpha:g}, n_max = {s.policy.n_max}")
    Console().print(t)
    return 0


def cmd_policies(_args: argparse.Namespace) -> int:
    from agents.policies import policy_names

    for name in policy_names():
        print(name)
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from swarm.bench import run_bench

    print(json.dumps(run_bench(args.what, repeats=args.repeats)))
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from swarm.figures import plot_dir

    for p in plot_dir(args.dir):
        print(f"wrote {p}", file=sys.stderr)
    return 0


def _run_async(coro) -> Any:
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        return asyncio.run(coro)


COMMANDS = {
    "run": cmd_run,
    "scenarios": cmd_scenarios,
    "policies": cmd_policies,
    "bench": cmd_bench,
    "hub": cmd_hub,
    "sim": cmd_sim,
    "agents": cmd_agents,
    "plot": cmd_plot,
}


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``swarm`` console script; returns the exit status."""
    # One BLAS thread per process (parallelism is across robots and processes): spawned
    # workers and sweep jobs inherit these; in this process threadpoolctl pins it (robot.py).
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a usage error (2), already printed
        return int(exc.code or 0)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    from agents.policies import PolicyError
    from scenarios import ScenarioError
    from swarm.grid import SweepError
    from transport.errors import ConfigError

    handler = COMMANDS.get(args.command)
    if handler is None:
        from swarm import sweep_cli

        handler = sweep_cli.COMMANDS[args.command]
    try:
        return handler(args)
    except (ScenarioError, ConfigError, PolicyError, UsageError, SweepError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # stdout closed early (`swarm run --json | head`): stop quietly, as Unix tools do, and
        # keep Python from complaining again when it flushes stdout at exit.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
