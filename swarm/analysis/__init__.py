"""Analysis after the missions: mission figures (``plots``), sweep figures (``figures``) and the
results report (``report``). Object-oriented matplotlib only; nothing touches pyplot."""

from __future__ import annotations

from transport.lazy import lazy_exports as _lazy_exports

_EXPORTS: dict[str, str] = {
    "animate_mission": "swarm.analysis.plots",
    "build_report": "swarm.analysis.report",
    "plot_dir": "swarm.analysis.figures",
    "plot_snapshot": "swarm.analysis.plots",
    "write_report": "swarm.analysis.report",
}

__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = _lazy_exports(__name__, _EXPORTS, globals())
