"""Mission figures: the paper-style snapshot (Fig. 4 of Ghassemi & Chowdhury, IDETC 2019) and a GIF.

The snapshot has two panels side by side: (a) the focus robot's uncertainty map σ(x) with the
robots' positions, on a colour scale that can be fixed for every snapshot of a run
(``std_limit``); (b) the true field (gray solid contours), the focus robot's knowledge mean (gray
dashed), and every robot's path in the robot's own colour (``robot_color``): solid where the
observations along it were already shared, dotted where travelled but not yet shared, dashed where
planned but not yet travelled (the paper's blue/red become line styles, so robots stay apart).

Everything draws on a :class:`matplotlib.figure.Figure` with the Agg canvas, so importing or calling
this module never touches pyplot or the global backend.

Legs are the referee's :class:`transport.geometry.Segment` values (or plain ``(t0, t1, a, b)``
tuples): the robot moves in a straight line from ``a`` at ``t0`` to ``b`` at ``t1``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import patheffects
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle

from scenarios.fields import FieldGrid
from transport.geometry import Track

__all__ = [
    "animate_mission",
    "build_snapshot",
    "plot_snapshot",
    "position_at",
    "robot_color",
    "split_path",
]

LegT = tuple[float, float, Any, Any]
Legs = Mapping[int, Sequence[LegT]]

SHARED = dict(linestyle="-", linewidth=2.0)
UNSHARED = dict(linestyle=":", linewidth=2.2)
PLANNED = dict(linestyle="--", linewidth=1.4)
KINDS = ("shared", "unshared", "planned")
LEGEND_GRAY = "0.25"
TRUTH_COLOR = "0.45"
SNAPSHOT_PX = (1600, 700)
SNAPSHOT_DPI = 110


def robot_color(robot: int) -> str:
    """The robot's colour in every figure and in the viewer: matplotlib's ``C<i>`` cycle."""
    return f"C{robot % 10}"


def _track(legs_of_robot: Sequence[LegT]) -> Track:
    return legs_of_robot if isinstance(legs_of_robot, Track) else Track(legs_of_robot)


def position_at(legs_of_robot: Sequence[LegT], t: float) -> np.ndarray:
    """Where a robot is at time ``t`` (:meth:`transport.geometry.Track.position_at`).

    Raises:
        ValueError: ``legs_of_robot`` is empty.
    """
    return _track(legs_of_robot).position_at(t)


def split_path(
    legs_of_robot: Sequence[LegT], t: float, shared_until: float | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One robot's path at time ``t``, split the way the paper's snapshot colours it.

    A robot broadcasts a leg's observations when it reaches the leg's end, so by default every leg
    finished by ``t`` counts as shared.

    Args:
        legs_of_robot: the robot's ``(t0, t1, a, b)`` legs in time order.
        t: the snapshot time, s.
        shared_until: the robot's last broadcast time; legs with ``t1 <= shared_until`` are
            shared, later finished legs are travelled but not shared (default ``t``).

    Returns:
        ``(shared, unshared, planned)`` polylines, each shape (k, 2) (k = 0 when empty): the shared
        path, then the travelled but unshared path up to the position at ``t`` (it starts where
        ``shared`` ends), then the remainder of the current leg.
    """
    cut = t if shared_until is None else min(t, shared_until)
    shared: list[np.ndarray] = []
    unshared: list[np.ndarray] = []
    planned: list[np.ndarray] = []
    for seg in _track(legs_of_robot):
        t0, t1, a, b = seg
        if t0 > t:
            break  # not started yet
        if t1 <= t:
            target = shared if t1 <= cut else unshared
            target += [a, b] if not target else [b]
            continue
        # The current leg: travelled up to t, planned from there.
        here = seg.position_at(t)
        if t > t0:
            unshared += [a, here] if not unshared else [here]
        planned = [here, b]
        break
    if shared and unshared:
        unshared.insert(0, shared[-1])  # joined, even if the legs were not contiguous
    return _line(shared), _line(unshared), _line(planned)


def _line(points: list[np.ndarray]) -> np.ndarray:
    # A lone point is no line.
    return np.array(points, dtype=float) if len(points) > 1 else np.empty((0, 2))


def _bounds(field: FieldGrid) -> tuple[float, float, float, float]:
    return float(field.x[0]), float(field.x[-1]), float(field.y[0]), float(field.y[-1])


def _coords(field: FieldGrid, grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Node coordinates for ``grid`` (ny, nx) spanning the arena of ``field``."""
    x0, x1, y0, y1 = _bounds(field)
    ny, nx = np.shape(grid)
    return np.linspace(x0, x1, nx), np.linspace(y0, y1, ny)


def _levels(values: np.ndarray, n: int = 9) -> np.ndarray | None:
    lo, hi = float(np.nanmin(values)), float(np.nanmax(values))
    if not np.isfinite(lo) or not np.isfinite(hi) or hi - lo < 1e-12:
        return None
    return np.linspace(lo, hi, n + 2)[1:-1]


def _frame(ax, field: FieldGrid, title: str) -> None:
    x0, x1, y0, y1 = _bounds(field)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)


def _label_offset(ax, p) -> tuple[tuple[float, float], str, str]:
    """Where a robot's label goes: up-right of the marker, but below it near the top of the axes
    and left of it near the right edge, so labels stay inside the panel (never over its title)."""
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    fx = (p[0] - x0) / (x1 - x0) if x1 != x0 else 0.0
    fy = (p[1] - y0) / (y1 - y0) if y1 != y0 else 0.0
    dx, ha = (-6, "right") if fx > 0.92 else (6, "left")
    dy, va = (-6, "top") if fy > 0.9 else (6, "bottom")
    return (dx, dy), ha, va


def _tag(ax, robot: int, p, color: str, **kw):
    """The robot's id next to its marker, outlined in white to stay legible over lines, kept
    inside the axes."""
    offset, ha, va = _label_offset(ax, p)
    return ax.annotate(
        str(robot), tuple(p), xytext=offset, textcoords="offset points", fontsize=10,
        fontweight="bold", color=color, gid=f"label:{robot}", zorder=6, ha=ha, va=va,
        annotation_clip=True, path_effects=[patheffects.withStroke(linewidth=2.5,
        foreground="white")], **kw,
    )  # fmt: skip


def _robot_markers(ax, positions: Mapping[int, np.ndarray], face: str | None) -> None:
    """Each robot as a marker in its colour (``face`` None: filled with it) and its id."""
    for robot, p in sorted(positions.items()):
        c = robot_color(robot)
        ax.plot(*p, "o", ms=7, mfc=face or c, mec="black" if face is None else c, mew=1.5,
                gid=f"robot:{robot}", zorder=5)  # fmt: skip
        _tag(ax, robot, p, c)


def build_snapshot(
    *,
    field: FieldGrid,
    knowledge_mean: np.ndarray,
    knowledge_std: np.ndarray,
    legs: Legs,
    t: float,
    source: Sequence[float],
    focus_robot: int,
    shared_until: Mapping[int, float] | None = None,
    title: str = "",
    epsilon_m: float | None = None,
    std_limit: float | None = None,
) -> Figure:
    """The snapshot figure (see :func:`plot_snapshot`), not yet saved.

    Lines carry a ``gid`` naming what they show: ``shared:<robot>``, ``unshared:<robot>``,
    ``planned:<robot>``, ``robot:<robot>`` (the marker), ``source``; robot labels are texts
    with gid ``label:<robot>``.
    """
    mean, std = np.asarray(knowledge_mean, float), np.asarray(knowledge_std, float)
    if mean.shape != std.shape:
        raise ValueError(f"knowledge_mean {mean.shape} and knowledge_std {std.shape} must match")
    w, h = SNAPSHOT_PX
    size = (w / SNAPSHOT_DPI, h / SNAPSHOT_DPI)
    fig = Figure(figsize=size, dpi=SNAPSHOT_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    ax_u, ax_k = fig.subplots(1, 2)
    x0, x1, y0, y1 = _bounds(field)
    positions = {r: position_at(lg, t) for r, lg in legs.items() if lg}
    src = np.asarray(source, dtype=float)

    # (a) Uncertainty map σ(x) of the focus robot, on a fixed scale when one is given.
    vmax = float(std_limit) if std_limit else max(float(np.nanmax(std)), 1e-12)
    im = ax_u.imshow(
        std, origin="lower", extent=(x0, x1, y0, y1), cmap="viridis", interpolation="bilinear",
        aspect="equal", vmin=0.0, vmax=vmax,
    )  # fmt: skip
    scale = "fixed for this run's snapshots" if std_limit else "this map's range"
    fig.colorbar(im, ax=ax_u, shrink=0.9, label=f"σ(x), signal units (0–{vmax:.3g}: {scale})")
    _frame(ax_u, field, f"(a) Uncertainty map of robot {focus_robot} at t = {t:.1f} s")
    _robot_markers(ax_u, positions, face="white")

    # (b) Robots and knowledge.
    kx, ky = _coords(field, mean)
    lv = _levels(field.values)
    if lv is not None:
        ax_k.contour(field.X, field.Y, field.values, levels=lv, colors=TRUTH_COLOR,
                     linestyles="solid", linewidths=1.0)  # fmt: skip
    lv = _levels(mean)
    if lv is not None:
        ax_k.contour(kx, ky, mean, levels=lv, colors=TRUTH_COLOR, linestyles="dashed",
                     linewidths=1.0)  # fmt: skip
    _frame(ax_k, field, f"(b) Robots and knowledge of robot {focus_robot} at t = {t:.1f} s")
    for robot, lg in sorted(legs.items()):
        until = None if shared_until is None else shared_until.get(robot)
        parts = split_path(lg, t, until)
        for kind, path, style in zip(KINDS, parts, (SHARED, UNSHARED, PLANNED), strict=True):
            if len(path):
                ax_k.plot(path[:, 0], path[:, 1], gid=f"{kind}:{robot}", zorder=3,
                          color=robot_color(robot), **style)  # fmt: skip
    _robot_markers(ax_k, positions, face=None)
    ax_k.plot(*src, "*", ms=14, color="red", mec="darkred", gid="source", zorder=7)
    if epsilon_m:
        ax_k.add_patch(Circle(src, epsilon_m, fill=False, ec="red", lw=1.0, ls=":", zorder=7))
    handles = [
        Line2D([], [], color=TRUTH_COLOR, ls="-", label="true field"),
        Line2D([], [], color=TRUTH_COLOR, ls="--", label=f"knowledge (robot {focus_robot})"),
        Line2D([], [], color=LEGEND_GRAY, label="travelled, shared", **SHARED),
        Line2D([], [], color=LEGEND_GRAY, label="travelled, not shared", **UNSHARED),
        Line2D([], [], color=LEGEND_GRAY, label="planned", **PLANNED),
        Line2D([], [], ls="", marker="*", ms=12, color="red", mec="darkred", label="source"),
        *(
            Line2D([], [], ls="", marker="o", color=robot_color(r), mec="black", label=f"robot {r}")
            for r in sorted(legs)[:10]
        ),
    ]
    fig.legend(handles=handles, loc="outside right center", fontsize=9, frameon=False)
    if title:
        fig.suptitle(title)
    return fig


def plot_snapshot(
    path: str | Path,
    *,
    field: FieldGrid,
    knowledge_mean: np.ndarray,
    knowledge_std: np.ndarray,
    legs: Legs,
    t: float,
    source: Sequence[float],
    focus_robot: int,
    shared_until: Mapping[int, float] | None = None,
    title: str = "",
    epsilon_m: float | None = None,
    std_limit: float | None = None,
) -> Path:
    """Save the paper-style snapshot of a mission at time ``t`` as a 1600 x 700 px PNG.

    Args:
        path: the PNG to write (parent folders are created).
        field: the true field on a grid (its first and last nodes are the arena bounds).
        knowledge_mean: the focus robot's GP mean, (ny, nx) on the arena grid.
        knowledge_std: the focus robot's GP standard deviation, same shape.
        legs: each robot's ``(t0, t1, a, b)`` legs in time order.
        t: the snapshot time, s.
        source: the source position ``(x, y)``, m.
        focus_robot: whose knowledge is drawn.
        shared_until: each robot's last broadcast time; legs ending later are drawn as travelled
            but not shared (default: every finished leg is shared).
        title: an optional title over both panels.
        epsilon_m: when given, the detection circle around the source.
        std_limit: the top of the σ colour scale (0..std_limit); give every snapshot of a run
            the same one so they compare (default: this map's maximum).

    Returns:
        The path written.

    Raises:
        ValueError: knowledge_mean and knowledge_std differ in shape.
    """
    fig = build_snapshot(
        field=field, knowledge_mean=knowledge_mean, knowledge_std=knowledge_std, legs=legs, t=t,
        source=source, focus_robot=focus_robot, shared_until=shared_until, title=title,
        epsilon_m=epsilon_m, std_limit=std_limit,
    )  # fmt: skip
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=SNAPSHOT_DPI)
    return out


def _trail(legs_of_robot: Sequence[LegT], t: float) -> np.ndarray:
    """The path travelled up to ``t``: leg starts reached, then the position at ``t``."""
    track = _track(legs_of_robot)
    pts = [seg.start for seg in track if seg.t0 < t]
    pts.append(track.position_at(t))
    return np.array(pts)


def animate_mission(
    path: str | Path,
    *,
    field: FieldGrid,
    legs: Legs,
    t_end: float,
    source: Sequence[float],
    frames: int = 60,
    fps: int = 10,
    knowledge: Sequence[tuple[float, np.ndarray]] = (),
    focus_robot: int | None = None,
    std_limit: float | None = None,
    title: str = "",
) -> Path:
    """Save a GIF of the robots moving over the true field's contours, from t = 0 to ``t_end``,
    with a legend (robots by colour, the source, the true field) and, given ``knowledge``, a
    second panel: the focus robot's σ map, the latest one taken at or before each frame's time,
    on one fixed colour scale.

    Args:
        path: the GIF to write (parent folders are created).
        field: the true field on a grid.
        legs: each robot's ``(t0, t1, a, b)`` legs in time order.
        t_end: the last frame's time, s.
        source: the source position ``(x, y)``, m.
        frames: number of frames, >= 1.
        fps: frames per second, >= 1.
        knowledge: ``(t, std)`` maps of the focus robot (its snapshots and the end).
        focus_robot: whose maps ``knowledge`` holds (for the panel's title).
        std_limit: top of the σ colour scale (default: the largest σ of ``knowledge``).
        title: a title over the figure.

    Returns:
        The path written.

    Raises:
        ValueError: frames or fps below 1.
    """
    from PIL import Image

    if frames < 1 or fps < 1:
        raise ValueError(f"frames and fps must be >= 1 (got frames={frames}, fps={fps})")
    maps = sorted(((float(t), np.asarray(m, float)) for t, m in knowledge), key=lambda e: e[0])
    wide = bool(maps)
    fig = Figure(figsize=(11.6 if wide else 7.6, 6.0), dpi=80, layout="constrained")
    canvas = FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2) if wide else [fig.subplots()]
    ax = axes[0]
    x0, x1, y0, y1 = _bounds(field)
    lv = _levels(field.values)
    if lv is not None:
        ax.contour(field.X, field.Y, field.values, levels=lv, colors=TRUTH_COLOR, linewidths=0.9)
    src = np.asarray(source, dtype=float)
    for a in axes:
        a.plot(*src, "*", ms=13, color="red", mec="darkred", zorder=7)
    _frame(ax, field, " ")  # room for the clock, drawn over it each frame
    robots = [r for r, lg in sorted(legs.items()) if lg]
    colors = [robot_color(r) for r in robots]
    trails = [ax.plot([], [], "-", lw=1.8, color=c, animated=True)[0] for c in colors]
    dots = [ax.plot([], [], "o", ms=8, color=c, mec="black", zorder=5, animated=True)[0]
            for c in colors]  # fmt: skip
    tags = [_tag(ax, r, (x0, y0), robot_color(r), animated=True) for r in robots]
    clock = ax.text(0.5, 1.01, "", transform=ax.transAxes, ha="center", va="bottom",
                    fontsize=12, animated=True)  # fmt: skip
    image, marks = None, []
    if wide:
        ax_u = axes[1]
        vmax = float(std_limit) if std_limit else max(float(np.max(m)) for _t, m in maps)
        image = ax_u.imshow(
            np.full_like(maps[0][1], np.nan), origin="lower", extent=(x0, x1, y0, y1),
            cmap="viridis", vmin=0.0, vmax=max(vmax, 1e-12), aspect="equal", animated=True,
        )  # fmt: skip
        fig.colorbar(image, ax=ax_u, shrink=0.85, label=f"σ(x), signal units (0–{vmax:.3g})")
        who = "" if focus_robot is None else f" of robot {focus_robot}"
        _frame(ax_u, field, f"knowledge{who}: σ (latest map)")
        marks = [ax_u.plot([], [], "o", ms=6, mfc="white", mec=c, mew=1.5, animated=True)[0]
                 for c in colors]  # fmt: skip
    handles = [
        Line2D([], [], color=TRUTH_COLOR, label="true field"),
        Line2D([], [], ls="", marker="*", ms=12, color="red", mec="darkred", label="source"),
        *(
            Line2D([], [], color=c, marker="o", mec="black", label=f"robot {r}")
            for r, c in list(zip(robots, colors, strict=True))[:10]
        ),
    ]
    fig.legend(handles=handles, loc="outside right center", fontsize=9, frameon=False)
    if title:
        fig.suptitle(title, fontsize=11)
    # Blitting: draw the contours once, then only the moving artists on a copy of them.
    canvas.draw()
    fig.set_layout_engine("none")
    background = canvas.copy_from_bbox(fig.bbox)
    images, shown, firsts = [], None, []
    for i, t in enumerate(np.linspace(0.0, float(t_end), frames)):
        canvas.restore_region(background)
        for robot, trail, dot, tag in zip(robots, trails, dots, tags, strict=True):
            pts = _trail(legs[robot], t)
            trail.set_data(pts[:, 0], pts[:, 1])
            dot.set_data(pts[-1:, 0], pts[-1:, 1])
            tag.xy = tuple(pts[-1])
            offset, ha, va = _label_offset(ax, pts[-1])
            tag.xyann = offset
            tag.set(ha=ha, va=va)
        clock.set_text(f"t = {t:.1f} s")
        moving = [*trails, *dots, *tags, clock]
        if image is not None:
            taken = [m for tm, m in maps if tm <= t + 1e-9]
            image.set_data(taken[-1] if taken else np.full_like(maps[0][1], np.nan))
            if len(taken) != shown:  # a new σ map: its colours must be in the palette
                shown = len(taken)
                firsts.append(i)
            for robot, mark in zip(robots, marks, strict=True):
                mark.set_data(*(_trail(legs[robot], t)[-1:].T))
            moving = [image, *marks, *moving]
        for artist in moving:
            artist.axes.draw_artist(artist)
        rgba = Image.frombuffer("RGBA", canvas.get_width_height(), canvas.buffer_rgba())
        images.append(rgba.convert("RGB"))
    images = _on_one_palette(images, firsts)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(
        out, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0,
        disposal=1, optimize=False,
    )  # fmt: skip
    return out


def _on_one_palette(frames: list[Any], also: Sequence[int] = (), colors: int = 96) -> list[Any]:
    """The RGB ``frames`` as palette images sharing one median-cut palette.

    The palette is cut once from a strip of a few frames (six evenly spaced, and up to ten of
    those listed in ``also``), then every frame is mapped onto it without dithering: ten times
    faster than a median cut per frame, and a colour that stays put in the picture keeps its
    index, so the GIF does not flicker between frames.
    """
    from PIL import Image

    also = list(also)
    if len(also) > 10:  # many snapshots: ten of their first frames, spread over the mission
        also = [also[i] for i in np.linspace(0, len(also) - 1, 10).round().astype(int)]
    picks = sorted({*np.linspace(0, len(frames) - 1, min(6, len(frames))).round().astype(int),
                    *also})  # fmt: skip
    w, h = frames[0].size
    strip = Image.new("RGB", (w, h * len(picks)))
    for k, i in enumerate(picks):
        strip.paste(frames[i], (0, h * k))
    palette = strip.quantize(colors=colors, method=Image.Quantize.MEDIANCUT)
    return [f.quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]
