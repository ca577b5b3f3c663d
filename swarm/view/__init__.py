"""Seeing a mission in Rerun: live, attached over a hub, or replayed from its folder.

:mod:`swarm.view.content` maps a mission's pieces to Rerun log calls under one entity tree,
:mod:`swarm.view.sources` feeds it (a read-only follower of a run, a run folder),
:mod:`swarm.view.sinks` sends the recording to a file or a viewer and :mod:`swarm.view.session`
puts them together for ``swarm run --view``, ``swarm view --connect`` and ``swarm view DIR``.
Needs the ``[view]`` extra (``rerun-sdk``); see ``docs/viewing.md``.
"""

from __future__ import annotations

from transport.lazy import lazy_exports as _lazy_exports

_EXPORTS: dict[str, str] = {
    "ENTITY_TREE": "swarm.view.content",
    "LiveSource": "swarm.view.sources",
    "MissionView": "swarm.view.content",
    "ViewSetup": "swarm.view.content",
    "Viewer": "swarm.view.sinks",
    "attach": "swarm.view.session",
    "blueprint": "swarm.view.content",
    "open_recording": "swarm.view.sinks",
    "replay": "swarm.view.session",
    "replay_dir": "swarm.view.sources",
    "run_viewed": "swarm.view.session",
    "view_setup": "swarm.view.sources",
}

__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = _lazy_exports(__name__, _EXPORTS, globals())
