"""The three ways to see a mission, as the CLI runs them.

- :func:`run_viewed`: run a mission and feed the viewer from the same process (``swarm run
  --view`` / ``--record``): a :class:`~swarm.view.sources.LiveSource` subscribes on the
  mission's own bus before anything runs there (the runner's ``on_bus`` hook), then the
  outcome adds what lives inside the robots.
- :func:`attach`: follow a mission running anywhere, over its hub (``swarm view --connect``).
- :func:`replay`: replay a finished run from its output folder (``swarm view DIR``).

Attaching never changes a result: the follower only subscribes and, after the end, queries
(``tests/swarm/test_view.py`` checks ``MissionResult.comparable()`` bit for bit).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from pathlib import Path
from typing import Any

from swarm.view.content import MissionView, blueprint
from swarm.view.sinks import Viewer, open_recording
from swarm.view.sources import (
    LiveSource,
    finish_from_outcome,
    finish_from_robots,
    load_run,
    replay_dir,
    view_setup,
)

__all__ = ["attach", "replay", "run_viewed"]


OnOpen = Callable[[Viewer], None]


def _open(
    setup: Any, focus: list[int], on_open: OnOpen | None, **sink_options: Any
) -> tuple[Viewer, MissionView]:
    bp = blueprint(setup.n_robots, focus, title=setup.title)
    viewer = open_recording(setup.run, blueprint=bp, **sink_options)
    if on_open is not None:
        on_open(viewer)
    viewer.rec.send_recording_name(setup.title)
    view = MissionView(viewer.rec, setup)
    view.start()
    return viewer, view


async def run_viewed(
    spec: Any,
    placement: Any = 0,
    *,
    sink_options: dict[str, Any],
    on_open: OnOpen | None = None,
    **run_kw: Any,
) -> tuple[Any, Viewer]:
    """Run ``spec`` with a viewer fed from this process; returns ``(outcome, viewer)``.

    Args:
        spec: the mission.
        placement: as for :func:`swarm.mission.runner.run_mission`.
        sink_options: :func:`swarm.view.sinks.open_recording`'s options (record, serve,
            native, ports).
        on_open: called with the viewer once it is open (to print its address).
        run_kw: passed to ``run_mission`` (progress, on_start, ...).
    """
    from swarm.mission.runner import run_mission

    setup = view_setup(spec.scenario, spec.run)
    viewer, view = _open(setup, [], on_open, **sink_options)
    sources: list[LiveSource] = []
    tasks: list[asyncio.Future] = []

    def follow(bus: Any) -> None:
        source = LiveSource(view, bus, spec.run)
        sources.append(source)
        tasks.append(asyncio.ensure_future(source.run()))

    try:
        outcome = await run_mission(spec, placement, on_bus=follow, **run_kw)
        if tasks:
            # The MissionEnd was published before the robots were asked for their reports.
            await asyncio.wait_for(tasks[0], 30)
    finally:
        for s in sources:
            s.close()
        for t in tasks:
            t.cancel()
    if outcome.end is None:
        view.end(view.t_seen, "aborted", None)
    finish_from_outcome(view, outcome)
    return outcome, viewer


async def attach(
    endpoints: list[str],
    run: str,
    scenario: Any,
    *,
    sink_options: dict[str, Any],
    bus_config: Any = None,
    ask_robots: bool = True,
    on_open: OnOpen | None = None,
) -> tuple[Viewer, dict[str, int]]:
    """Follow run ``run`` through a hub until its end, then ask its robots for their reports
    and knowledge; returns ``(viewer, counts seen)``.

    Args:
        endpoints: the hub's endpoints (``tcp/HOST:7447``).
        run: the run id, printed by ``swarm run`` / ``swarm sim``.
        scenario: the mission's scenario (arena, truth, robots): the wire does not carry it.
        sink_options: where the recording goes.
        bus_config: a ready client configuration (TLS), else a plain client of ``endpoints``.
        ask_robots: query the robots after the end (their decisions, drops, knowledge).
        on_open: called with the viewer once it is open.
    """
    from transport.bus import Bus, BusConfig

    setup = view_setup(scenario, run)
    viewer, view = _open(setup, [], on_open, **sink_options)
    async with await Bus.open(bus_config or BusConfig.client(endpoints)) as bus:
        source = LiveSource(view, bus, run)
        try:
            end = await source.run()
        finally:
            source.close()
        seen = dict(source.seen)
        if ask_robots:
            seen["reports"] = await finish_from_robots(view, bus, run, setup.n_robots, end)
    if end is None:
        view.end(view.t_seen, "aborted", None)
    return viewer, seen


def replay(
    folder: Path, *, sink_options: dict[str, Any], on_open: OnOpen | None = None
) -> tuple[Viewer, dict[str, int]]:
    """Replay the run in ``folder``; returns ``(viewer, counts logged)``.

    Raises:
        UsageError: not a run folder, or one without ``scenario.toml``.
    """
    scenario, result = load_run(folder)
    setup = view_setup(scenario, str(result.get("run_id") or scenario.name))
    focus = [result["found_by"]] if result.get("found_by") is not None else []
    viewer, view = _open(setup, focus, on_open, **sink_options)
    counts = replay_dir(view, folder)
    return viewer, counts
