"""``swarm view``: see a mission in Rerun — replay a run folder, or attach to a mission running
anywhere through its hub — and the viewing options of ``swarm run`` (``--view``, ``--record``).

See ``docs/viewing.md``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from swarm.cli.argtypes import POSITIVE_FLOAT, POSITIVE_INT
from swarm.errors import UsageError

__all__ = ["COMMANDS", "add_parsers", "add_view_options", "sink_options", "wants_view"]


def add_view_options(p: argparse.ArgumentParser) -> None:
    """``--view``, ``--viewer``, ``--record``, ``--view-for`` and the ports."""
    p.add_argument(
        "--view",
        action="store_true",
        help="show the mission in Rerun: serve the web viewer on localhost (its URL is printed) "
        "or, with --viewer native, open the native viewer",
    )
    p.add_argument("--viewer", choices=["web", "native"], default="web", help="with --view")
    p.add_argument(
        "--record", type=Path, metavar="FILE.rrd", help="save the Rerun recording to FILE.rrd"
    )
    p.add_argument(
        "--view-for",
        dest="view_for",
        type=POSITIVE_FLOAT,
        metavar="SECONDS",
        help="with --view: keep serving this long after the mission (default: until Ctrl-C)",
    )
    p.add_argument("--web-port", dest="web_port", type=POSITIVE_INT, default=9090)
    p.add_argument("--grpc-port", dest="grpc_port", type=POSITIVE_INT, default=9876)


def wants_view(args: argparse.Namespace) -> bool:
    """Whether the command line asks for a viewer or a recording (or gives a viewing option,
    which :func:`sink_options` then checks)."""
    return bool(
        getattr(args, "view", False)
        or getattr(args, "record", None)
        or getattr(args, "view_for", None) is not None
        or getattr(args, "viewer", "web") != "web"
    )


def sink_options(args: argparse.Namespace) -> dict[str, Any]:
    """The options of :func:`swarm.view.sinks.open_recording` from the arguments.

    Raises:
        UsageError: ``--view-for`` or ``--viewer native`` without ``--view``; ``--record`` not
            an ``.rrd`` file; Rerun not installed.
    """
    from swarm.view.sinks import require_rerun

    if not args.view and (args.view_for is not None or args.viewer != "web"):
        raise UsageError("--view-for and --viewer go with --view")
    if args.record is not None and args.record.suffix != ".rrd":
        raise UsageError(f"--record must name an .rrd file (got {str(args.record)!r})")
    require_rerun()
    return {
        "record": args.record,
        "serve": bool(args.view),
        "native": args.view and args.viewer == "native",
        "web_port": args.web_port,
        "grpc_port": args.grpc_port,
    }


def announce(viewer: Any) -> None:
    """Say where the recording goes and where to look."""
    if viewer.record is not None:
        print(f"recording to {viewer.record}", file=sys.stderr)
    if viewer.url is not None:
        print(f"viewer: open {viewer.url} (Ctrl-C to stop serving)", file=sys.stderr, flush=True)
    elif viewer.grpc_url == "native":
        print("viewer: the native Rerun viewer was started", file=sys.stderr)


def keep_serving(viewer: Any, args: argparse.Namespace) -> None:
    """Serve until ``--view-for`` runs out or Ctrl-C; then flush the sinks."""
    if viewer.url is not None:
        viewer.serve_for_sync(args.view_for)
    viewer.close()


def add_parsers(sub: Any) -> None:
    """Add ``view`` to the CLI's subparsers."""
    from swarm.cli import security

    p = sub.add_parser(
        "view",
        help="see a mission in Rerun: replay a run folder, or attach to a running mission",
        description="Replay a finished run from its --out folder (swarm view DIR), or follow a "
        "mission running anywhere through its hub (swarm view --connect ENDPOINT --run RUN_ID "
        "--scenario NAME), read-only. Serves the web viewer unless --record alone is given.",
    )
    p.add_argument("folder", nargs="?", type=Path, help="a run folder (swarm run --out DIR)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("--run", dest="run_id", help="with --connect: the run id to follow")
    p.add_argument(
        "--scenario", help="with --connect: the mission's scenario (built-in name or .toml)"
    )
    p.add_argument("--robots", type=POSITIVE_INT, help="with --connect: the swarm size")
    p.add_argument(
        "--no-ask",
        dest="ask",
        action="store_false",
        help="with --connect: do not ask the robots for their reports and knowledge at the end",
    )
    add_view_options(p)
    security.add_client_options(p, default_role="viewer-0")


def cmd_view(args: argparse.Namespace) -> int:
    from swarm.cli.mission import run_async

    if args.folder is None and not args.connect:
        raise UsageError("give a run folder (swarm view DIR) or --connect ENDPOINT --run RUN_ID")
    if args.folder is not None and args.connect:
        raise UsageError("give either a run folder or --connect, not both")
    if args.record is None:
        args.view = True  # nothing else to do with what is seen
    options = sink_options(args)
    if args.folder is not None:
        from swarm.view.session import replay

        viewer, counts = replay(args.folder, sink_options=options, on_open=announce)
        shown = ", ".join(f"{v} {k}" for k, v in counts.items())
        print(f"replayed {args.folder}: {shown}", file=sys.stderr)
        keep_serving(viewer, args)
        return 0
    if not args.run_id or not args.scenario:
        raise UsageError("--connect needs --run RUN_ID and --scenario (the wire has no arena)")
    from scenarios import load_scenario
    from swarm.cli import security
    from swarm.view.session import attach

    scenario = load_scenario(args.scenario)
    if args.robots is not None:
        scenario = scenario.with_overrides(robots=args.robots)
    # A viewer's certificate is a read-only role (swarm certs init --viewers N).
    role = args.role or ("viewer-0" if args.tls is not None else None)
    config = security.client_config(args, args.connect, role)
    print(f"following run {args.run_id} on {', '.join(args.connect)}", file=sys.stderr)

    async def follow() -> tuple[Any, dict[str, int]]:
        return await attach(
            args.connect, args.run_id, scenario, sink_options=options, bus_config=config,
            ask_robots=args.ask, on_open=announce,
        )  # fmt: skip

    viewer, seen = run_async(follow())
    print("seen: " + ", ".join(f"{v} {k}" for k, v in seen.items()), file=sys.stderr)
    keep_serving(viewer, args)
    return 0


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {"view": cmd_view}
