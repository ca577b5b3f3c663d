"""The ``swarm`` command line: ``main(argv) -> exit status``.

Commands live by subject: :mod:`swarm.cli.mission` (run, sim, agents, hub), :mod:`swarm.cli.info`
(scenarios, policies, bench), :mod:`swarm.cli.sweep` (sweep, report, plot); :mod:`swarm.cli.app`
builds the parser and turns every expected failure into one ``error:`` line.
"""

from swarm.cli.app import main

__all__ = ["main"]
