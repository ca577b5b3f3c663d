"""Analysis after the missions: mission figures (``plots``), sweep figures (``figures``) and the
results report (``report``). Object-oriented matplotlib only; nothing touches pyplot."""

from swarm.analysis.figures import plot_dir
from swarm.analysis.plots import animate_mission, plot_snapshot
from swarm.analysis.report import build_report, write_report

__all__ = ["animate_mission", "build_report", "plot_dir", "plot_snapshot", "write_report"]
