"""``swarm scenarios``, ``policies``, ``bench`` and ``diff``: what is installed, how fast it runs,
and whether two missions computed the same."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from swarm.cli.argtypes import NONNEG_INT, POSITIVE_FLOAT, POSITIVE_INT
from swarm.errors import UsageError

__all__ = ["COMMANDS", "add_parsers"]


def add_parsers(sub: Any) -> None:
    """Add ``scenarios``, ``policies``, ``bench`` and ``diff`` to the CLI's subparsers."""
    sc = sub.add_parser(
        "scenarios",
        help="list the built-in scenarios, show one, or generate a field",
        description="list | show NAME | generate FAMILY --seed K [--arena SIZE] [--out FILE]. "
        "NAME may be a generated field, gen:FAMILY:SEED[:ARENA]; families: small (2.4 m), "
        "medium (12 m), large (48 m).",
    )
    sc.add_argument("action", nargs="?", choices=["list", "show", "generate"], default="list")
    sc.add_argument("name", nargs="?", help="a scenario (show) or a family (generate)")
    sc.add_argument("--json", action="store_true")
    sc.add_argument("--seed", type=NONNEG_INT, default=0, help="generate: the field's seed")
    sc.add_argument("--arena", type=POSITIVE_FLOAT, help="generate: arena side in m")
    sc.add_argument("--out", type=Path, help="generate: write the TOML here (default stdout)")

    pol = sub.add_parser("policies", help="list the search policies and their parameters")
    pol.add_argument("--json", action="store_true")

    bench = sub.add_parser("bench", help="performance figures as JSON")
    bench.add_argument("what", choices=["decision", "transport", "mission", "scale", "all"])
    bench.add_argument(
        "--robots",
        type=POSITIVE_INT,
        nargs="+",
        default=[100, 1000],
        help="scale: swarm sizes (case4 up to 200 robots, 'large' above; default 100 1000)",
    )
    bench.add_argument("--json", action="store_true", help="(always JSON; accepted for clarity)")
    bench.add_argument("--repeats", type=POSITIVE_INT, default=30)
    bench.add_argument(
        "--passes",
        type=POSITIVE_INT,
        default=1,
        help="scale: run everything this many times, one pass after the other; timings are "
        "medians with every pass listed (default 1)",
    )
    bench.add_argument(
        "--parallel-robots",
        type=POSITIVE_INT,
        default=100,
        metavar="N",
        help="scale: the swarm size of the parallel-speed-up pair (--processes 1 against 2, "
        "latency 0.1 s), run when N is among --robots (default 100)",
    )

    diff = sub.add_parser(
        "diff",
        help="compare two mission folders (--out): same result, traces and maps?",
        description="Exit status 0 when the two missions computed the same (the result's "
        "wall-time and run-identity fields aside), 1 when they differ (each difference on "
        "stdout), 2 for a folder that is not a mission's.",
    )
    diff.add_argument("a", type=Path, help="a mission folder (swarm run --out A)")
    diff.add_argument("b", type=Path, help="the other one")
    diff.add_argument(
        "--ignore",
        action="append",
        default=[],
        metavar="FIELD",
        help="a result field (or dotted path) to leave out; repeatable",
    )
    diff.add_argument("--json", action="store_true", help="one JSON object on stdout")


def cmd_diff(args: argparse.Namespace) -> int:
    from swarm.testing.compare import RUN_DATA_FILES, run_diff

    try:
        lines = run_diff(args.a, args.b, ignore=args.ignore)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    compared = [n for n in RUN_DATA_FILES if (args.a / n).exists() or (args.b / n).exists()]
    if args.json:
        print(json.dumps({"same": not lines, "compared": compared, "differences": lines}))
    elif lines:
        print("\n".join(lines))
    else:
        print(f"same: {', '.join(compared)}", file=sys.stderr)
    return 1 if lines else 0


def cmd_scenarios(args: argparse.Namespace) -> int:
    from scenarios import GaussianMixtureField, builtin_names, load_scenario
    from swarm.sweep.studies import default_alpha

    if args.action == "list":
        rows = []
        for name in builtin_names():
            s = load_scenario(name)
            rows.append((name, s.description, s.robots.count, s.mission.t_max, default_alpha(name)))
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
            a = "—" if r[4] is None else r[4] if isinstance(r[4], str) else f"{r[4]:g}"
            t.add_row(r[0], r[1], str(r[2]), f"{r[3]:g}", a)
        Console().print(t)
        return 0
    if args.action == "generate":
        return _generate(args)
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
    params = ", ".join(f"{k} = {v}" for k, v in sorted(s.policy.params.items()))
    t.add_row("policy", f"{s.policy.name}" + (f" ({params})" if params else ""))
    Console().print(t)
    return 0


def _generate(args: argparse.Namespace) -> int:
    """``swarm scenarios generate FAMILY --seed K [--arena SIZE] [--out FILE]``: the TOML."""
    from agents.blas import pin_one_blas_thread
    from scenarios import dumps_scenario
    from scenarios.generate import FAMILIES, generate

    if not args.name:
        raise UsageError(
            f"'swarm scenarios generate' needs a family ({', '.join(sorted(FAMILIES))})"
        )
    if args.name not in FAMILIES:
        raise UsageError(
            f"unknown family {args.name!r} (expected one of {', '.join(sorted(FAMILIES))})"
        )
    pin_one_blas_thread()  # the rules' maximisations are ~30x slower with a BLAS pool
    text = (
        f"# swarm scenarios generate {args.name} --seed {args.seed}"
        + (f" --arena {args.arena:g}" if args.arena is not None else "")
        + f"; also loadable as gen:{args.name}:{args.seed}"
        + (f":{args.arena:g}" if args.arena is not None else "")
        + "\n"
        + dumps_scenario(generate(args.name, args.seed, args.arena))
    )
    if args.out is None:
        sys.stdout.write(text)
    else:
        args.out.write_text(text)
        print(f"wrote {args.out}", file=sys.stderr)
    return 0


def cmd_policies(args: argparse.Namespace) -> int:
    from agents.policies import all_policies

    infos, broken = all_policies()
    if args.json:
        rows = [
            {
                "name": i.name,
                "label": i.label,
                "description": i.description,
                "class": f"{i.cls.__module__}:{i.cls.__qualname__}",
                "knowledge_model": i.knowledge,
                "params": i.params,
                "origin": i.origin,
                "third_party": i.third_party,
            }
            for i in infos
        ]
        listed = {i.name for i in infos}  # a shadowed entry point is only warned about
        rows += [
            {"name": name, "origin": "entry-point", "third_party": True, "error": str(exc)}
            for name, exc in broken.items()
            if name not in listed
        ]
        print(json.dumps(rows, default=str))
    else:
        from rich.console import Console
        from rich.table import Table

        t = Table(title="search policies (parameters go under \\[policy.params] or --param)")
        for col in ("name", "description", "knowledge model", "parameters (default)"):
            t.add_column(col)
        for i in infos:
            params = ", ".join(f"{k}={v}" for k, v in i.params.items())
            name = f"{i.name} [dim](third-party: {i.origin})[/]" if i.third_party else i.name
            t.add_row(name, i.description, i.knowledge, params or "—")
        Console(width=160).print(t)
    for name, exc in broken.items():
        print(f"warning: policy {name!r} not available: {exc}", file=sys.stderr)
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    if args.what == "scale":
        from swarm.bench_scale import bench_scale

        out = bench_scale(args.robots, passes=args.passes, parallel_robots=args.parallel_robots)
        print(json.dumps(out))
        return 0
    from swarm.bench import run_bench

    print(json.dumps(run_bench(args.what, repeats=args.repeats)))
    return 0


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "scenarios": cmd_scenarios,
    "policies": cmd_policies,
    "bench": cmd_bench,
    "diff": cmd_diff,
}
