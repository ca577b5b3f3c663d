"""The ``swarm`` command line: the parser, and one place that turns failures into exit statuses.

Every expected failure is one line ``error: ...`` on stderr, never a traceback: exit status 2 for
bad input found before any work starts (scenario, option values, sweep grids, output folders),
1 for a run that failed (an unreachable hub, a lost part, an aborted mission), 130 when
interrupted, 141 when stdout was closed early. ``--json`` prints exactly one JSON object on
stdout; progress and logs go to stderr.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from typing import NoReturn

from swarm.cli import info, mission, sweep, view

__all__ = ["EXIT_BAD_INPUT", "EXIT_RUN_FAILED", "build_parser", "main"]

log = logging.getLogger("swarm")

EXIT_RUN_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130
EXIT_BROKEN_PIPE = 141

COMMANDS = {**mission.COMMANDS, **info.COMMANDS, **sweep.COMMANDS, **view.COMMANDS}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        # One clear line instead of argparse's usage dump; `--help` still shows the usage.
        self.exit(EXIT_BAD_INPUT, f"error: {self.prog}: {message} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="swarm", description="Decentralized swarm robotic search over Zenoh")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    mission.add_parsers(sub)
    info.add_parsers(sub)
    sweep.add_parsers(sub)
    view.add_parsers(sub)
    return parser


def _exit_status(exc: BaseException) -> int | None:
    """The exit status of an expected failure, or None for a bug (which keeps its traceback)."""
    from agents.errors import AgentError
    from scenarios.errors import ScenarioError
    from swarm.errors import BadInput, RunFailed
    from transport.errors import ConfigError, TransportError

    if isinstance(exc, BadInput | ScenarioError | ConfigError | AgentError):
        return EXIT_BAD_INPUT
    if isinstance(exc, RunFailed | TransportError):
        return EXIT_RUN_FAILED
    return None


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``swarm`` console script; returns the exit status."""
    from agents.blas import pin_one_blas_thread

    # One BLAS thread per process (parallelism is across robots and processes): spawned
    # workers and sweep jobs inherit the environment this sets.
    pin_one_blas_thread()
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
    handler = COMMANDS[args.command]
    try:
        return handler(args)
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        # stdout closed early (`swarm run --json | head`): stop quietly, as Unix tools do, and
        # keep Python from complaining again when it flushes stdout at exit.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_BROKEN_PIPE
    except Exception as exc:
        status = _exit_status(exc)
        if status is None:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return status
