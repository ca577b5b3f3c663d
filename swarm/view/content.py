"""The mapping layer: pieces of a mission → Rerun log calls under one fixed entity tree.

Every source (a live run followed through the observer API, a finished run's folder) feeds the
same :class:`MissionView` with plain values: legs, plans, observations, the end, the robots'
decision logs, message logs and knowledge maps. Everything is logged on the ``mission_time``
timeline (mission seconds, a duration: virtual time under the virtual clock), so a recording of
a mission that finished in two seconds of wall time scrubs like one that took ten minutes.

The entity tree (arena metres; every 2-D entity is drawn with y up)::

    arena                          the arena's boundary (static)
    referee/field                  the true field as an image (static): the referee's view
    referee/source                 the global source and its ε circle (static)
    referee/end                    where and when the mission ended (the finder's position)
    robots/<id>/position           the robot, one colour per robot, labelled with its id
    robots/<id>/path               the legs it drove so far (the referee's Leg telemetry)
    robots/<id>/plan               its planned segment: position → waypoint of its last Plan
    robots/<id>/x_star             its x̄*, the expected source of its last decision
    robots/<id>/observations       its own observations so far, coloured by value
    robots/<id>/knowledge/mean     its GP mean (an image on the true field's value range)
    robots/<id>/knowledge/std      its GP σ (an image; one fixed scale for the whole run)
    robots/<id>/series/<name>      decisions (count), g, h, alpha: one point per decision
    radio/sent                     Plans broadcast so far (count)
    radio/dropped/<cause>          messages dropped so far, per cause (count)
    log                            text events (start, end)

Rerun's 2-D views put y down (image convention); every top-level spatial entity carries a
static transform that flips y about the arena's centre line, so the arena reads as in the
figures and hovering shows arena coordinates.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from transport.faults import CAUSES

__all__ = [
    "ENTITY_TREE",
    "MissionView",
    "ViewSetup",
    "blueprint",
    "drop_events",
    "robot_rgb",
]

ENTITY_TREE = (
    "arena",
    "referee/field",
    "referee/source",
    "referee/end",
    "robots/<id>/position",
    "robots/<id>/path",
    "robots/<id>/plan",
    "robots/<id>/x_star",
    "robots/<id>/observations",
    "robots/<id>/knowledge/mean",
    "robots/<id>/knowledge/std",
    "robots/<id>/series/decisions",
    "robots/<id>/series/g",
    "robots/<id>/series/h",
    "robots/<id>/series/alpha",
    "radio/sent",
    "radio/dropped/<cause>",
    "log",
)
"""The entity paths a recording holds (``<id>``: robot id, ``<cause>``: a drop cause)."""
TIMELINE = "mission_time"
SERIES = ("g", "h", "alpha")
FOCUS_ROBOTS = 4
OBSERVATIONS_SHOWN = 20_000
"""Observations shown at once over the whole swarm (each robot its latest share, >= 200)."""
"""Knowledge views the blueprint lays out (the finder and the lowest ids)."""


def robot_rgb(robot: int) -> tuple[int, int, int]:
    """The robot's colour (matplotlib's ``C<i>`` cycle, as in the static figures), 0-255."""
    from matplotlib.colors import to_rgb

    r, g, b = to_rgb(f"C{robot % 10}")
    return (round(255 * r), round(255 * g), round(255 * b))


def _colormap(values: np.ndarray, lo: float, hi: float, name: str = "viridis") -> np.ndarray:
    """RGB (0-255) of ``values`` on the fixed scale ``lo..hi``."""
    from matplotlib import colormaps

    span = hi - lo if hi > lo else 1.0
    u = np.clip((np.asarray(values, dtype=float) - lo) / span, 0.0, 1.0)
    return (255 * colormaps[name](u)[..., :3]).round().astype(np.uint8)


@dataclass(frozen=True)
class ViewSetup:
    """What a view needs to know about a mission before its first message.

    Attributes:
        run: the run id (the recording id).
        title: one line naming the mission (scenario, policy, α, seed, robots).
        bounds: the arena ``((xmin, xmax), (ymin, ymax))``, m.
        n_robots: the swarm size.
        starts: each robot's start position (robots appear there at t = 0).
        field_values: the true field on a grid spanning the arena (ny, nx), or None.
        source: the global source, or None if unknown.
        epsilon_m: the success radius around the source.
        sample_rate_hz: positions are logged this often along the legs.
    """

    run: str
    title: str
    bounds: tuple[tuple[float, float], tuple[float, float]]
    n_robots: int
    starts: Sequence[Sequence[float]] = ()
    field_values: np.ndarray | None = None
    source: Sequence[float] | None = None
    epsilon_m: float = 0.05
    sample_rate_hz: float = 1.0

    @property
    def value_range(self) -> tuple[float, float]:
        """The colour scale of observations and GP means: the true field's range (0..1 when
        the field is unknown)."""
        if self.field_values is None:
            return (0.0, 1.0)
        return (float(np.min(self.field_values)), float(np.max(self.field_values)))


@dataclass
class _Robot:
    legs: list[tuple[float, float, np.ndarray, np.ndarray]] = field(default_factory=list)
    obs_X: list[np.ndarray] = field(default_factory=list)
    obs_y: list[np.ndarray] = field(default_factory=list)
    n_obs: int = 0


class MissionView:
    """Log a mission's pieces to a Rerun recording under :data:`ENTITY_TREE`.

    The methods take plain values and may be called in any order of time (Rerun orders by the
    ``mission_time`` timeline); positions along legs are logged at the sample rate up to the
    latest time seen (:meth:`advance`), so a robot never appears where it has not been yet.

    Args:
        rec: the recording to log to (its sinks decide where it goes: a file, a viewer).
        setup: the mission's static description.
    """

    def __init__(self, rec: Any, setup: ViewSetup) -> None:
        import rerun as rr

        self.rr = rr
        self.rec = rec
        self.setup = setup
        self.robots: dict[int, _Robot] = {}
        self.t_seen = 0.0
        self._t_positions = -math.inf
        self._sent = 0
        self._ended = False
        n = max(1, setup.n_robots)
        # One position per sample period, but no more than ~2e5 position logs per mission.
        self._dt = max(1.0 / setup.sample_rate_hz, n / 200.0)

    # -- helpers -----------------------------------------------------------------------------

    def _at(self, t: float) -> None:
        self.rec.set_time(TIMELINE, duration=float(t))

    def _flip(self, entity: str) -> None:
        (_x0, _x1), (y0, y1) = self.setup.bounds
        self.rec.log(
            entity,
            self.rr.Transform3D(translation=[0.0, y0 + y1, 0.0], scale=[1.0, -1.0, 1.0]),
            static=True,
        )

    def _grid_transform(self, entity: str, shape: tuple[int, int]) -> None:
        """Place an (ny, nx) grid whose first and last nodes are the arena's corners."""
        (x0, x1), (y0, y1) = self.setup.bounds
        ny, nx = shape
        dx, dy = (x1 - x0) / max(1, nx - 1), (y1 - y0) / max(1, ny - 1)
        self.rec.log(
            entity,
            self.rr.Transform3D(translation=[x0 - dx / 2, y0 - dy / 2, 0.0], scale=[dx, dy, 1.0]),
            static=True,
        )

    def _robot(self, robot: int) -> _Robot:
        return self.robots.setdefault(int(robot), _Robot())

    # -- static content ----------------------------------------------------------------------

    def start(self) -> None:
        """The arena, the referee's view (true field, source), the robots' starts, the title."""
        rr, s = self.rr, self.setup
        (x0, x1), (y0, y1) = s.bounds
        for top in ("arena", "referee", "robots"):
            self._flip(top)
        box = [[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]
        width = 0.004 * max(x1 - x0, y1 - y0)
        self.rec.log(
            "arena", rr.LineStrips2D([box], radii=width, colors=[(60, 60, 60)]), static=True
        )
        if s.field_values is not None:
            values = np.asarray(s.field_values, dtype=float)
            self._grid_transform("referee/field", values.shape)
            lo, hi = s.value_range
            # Light greys, darker towards the source: robots and paths stay legible over it.
            img = _colormap(values, lo, hi + 0.6 * (hi - lo), "Greys")
            # Image row 0 is y = ymin; the flip above draws it at the bottom.
            self.rec.log(
                "referee/field", rr.Image(img, opacity=0.55, draw_order=-10.0), static=True
            )
        if s.source is not None:
            sx, sy = (float(v) for v in s.source)
            ring = [
                [sx + s.epsilon_m * math.cos(a), sy + s.epsilon_m * math.sin(a)]
                for a in np.linspace(0, 2 * math.pi, 33)
            ]
            self.rec.log(
                "referee/source",
                rr.Points2D(
                    [[sx, sy]],
                    radii=2.5 * width,
                    colors=[(220, 20, 20)],
                    labels=["source"],
                    draw_order=30.0,
                ),
                static=True,
            )
            self.rec.log(
                "referee/source/epsilon",
                rr.LineStrips2D([ring], radii=width / 2, colors=[(220, 20, 20)]),
                static=True,
            )
        self._at(0.0)
        self.rec.log("log", rr.TextLog(f"start: {s.title}", level="INFO"))
        for robot, p in enumerate(s.starts):
            self._robot(robot)
            self._position(robot, np.asarray(p, dtype=float), 0.0)
        self._at(0.0)
        self.rec.log("radio/sent", rr.Scalars([0.0]))

    def _position(self, robot: int, p: np.ndarray, t: float) -> None:
        self._at(t)
        width = 0.004 * max(np.ptp(self.setup.bounds, axis=1))
        self.rec.log(
            f"robots/{robot}/position",
            self.rr.Points2D(
                [p],
                radii=3.0 * width,
                colors=[robot_rgb(robot)],
                labels=[str(robot)],
                show_labels=True,
                draw_order=40.0,
            ),
        )

    # -- what the radio and the referee carry ------------------------------------------------

    def leg(
        self, robot: int, t0: float, t1: float, start: Sequence[float], end: Sequence[float]
    ) -> None:
        """A leg the robot announced (the referee's ``Leg``): its path grows at ``t0``."""
        r = self._robot(robot)
        a, b = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
        r.legs.append((float(t0), float(t1), a, b))
        pts = [r.legs[0][2], *(leg[3] for leg in r.legs[:-1])]
        self._at(t0)
        width = 0.004 * max(np.ptp(self.setup.bounds, axis=1))
        if len(pts) > 1:
            self.rec.log(
                f"robots/{robot}/path",
                self.rr.LineStrips2D(
                    [np.array(pts)], radii=width, colors=[robot_rgb(robot)], draw_order=20.0
                ),
            )
        self.advance(t0)

    def plan(
        self, robot: int, t: float, position: Sequence[float], waypoint: Sequence[float]
    ) -> None:
        """A Plan broadcast: the planned segment from its position to its next waypoint."""
        self._sent += 1
        self._at(t)
        rgb = robot_rgb(robot)
        width = 0.004 * max(np.ptp(self.setup.bounds, axis=1))
        self.rec.log(
            f"robots/{robot}/plan",
            self.rr.LineStrips2D(
                [[list(position), list(waypoint)]],
                radii=width / 2,
                colors=[(*rgb, 150)],
                draw_order=21.0,
            ),
        )
        self.rec.log("radio/sent", self.rr.Scalars([float(self._sent)]))
        self.advance(t)

    def observations(self, robot: int, t: float, X: np.ndarray, y: np.ndarray) -> None:
        """A robot's own new observations (a Plan's, or a leg's samples): shown from ``t`` on
        with its earlier ones (its latest ``OBSERVATIONS_SHOWN / n_robots``, at least 200),
        coloured on the true field's scale."""
        X, y = np.asarray(X, dtype=float).reshape(-1, 2), np.asarray(y, dtype=float).ravel()
        if not len(y):
            return
        r = self._robot(robot)
        r.obs_X.append(X)
        r.obs_y.append(y)
        r.n_obs += len(y)
        lo, hi = self.setup.value_range
        # Each log repeats the robot's earlier observations (Rerun shows the latest value of
        # an entity); past the cap only the most recent are shown, so big swarms stay cheap.
        allX, ally = np.concatenate(r.obs_X), np.concatenate(r.obs_y)
        cap = max(200, OBSERVATIONS_SHOWN // max(1, self.setup.n_robots))
        if len(ally) > cap:
            allX, ally = allX[-cap:], ally[-cap:]
            r.obs_X, r.obs_y = [allX], [ally]
        self._at(t)
        width = 0.004 * max(np.ptp(self.setup.bounds, axis=1))
        self.rec.log(
            f"robots/{robot}/observations",
            self.rr.Points2D(
                allX, radii=1.2 * width, colors=_colormap(ally, lo, hi), draw_order=25.0
            ),
        )

    def advance(self, t: float) -> None:
        """Log every robot's position at each sample time up to ``t`` (interpolated on its
        legs, held after the last one)."""
        from transport.geometry import Track

        t = float(t)
        self.t_seen = max(self.t_seen, t)
        k0 = math.floor(self._t_positions / self._dt) + 1 if self._t_positions > -math.inf else 1
        k1 = math.floor(t / self._dt + 1e-9)
        if k1 < k0:
            return
        tracks = {i: Track(r.legs) for i, r in self.robots.items() if r.legs}
        for k in range(k0, k1 + 1):
            tk = k * self._dt
            for i, track in sorted(tracks.items()):
                if track.legs[0][0] <= tk:
                    self._position(i, track.position_at(tk), tk)
        self._t_positions = k1 * self._dt

    def end(self, t_end: float, reason: str, robot: int | None) -> None:
        """The mission's end: final positions, where the finder was, a text event."""
        from transport.geometry import Track

        t_end = float(t_end)
        self.advance(t_end)
        for i, r in sorted(self.robots.items()):
            if r.legs:
                self._position(i, Track(r.legs).position_at(t_end), t_end)
        self._at(t_end)
        who = f" by robot {robot}" if robot is not None else ""
        self.rec.log(
            "log", self.rr.TextLog(f"end at t = {t_end:.1f} s: {reason}{who}", level="INFO")
        )
        r = self.robots.get(robot) if robot is not None else None
        if r is not None and r.legs:
            p = Track(r.legs).position_at(t_end)
            self.rec.log(
                "referee/end",
                self.rr.Points2D(
                    [p],
                    labels=[f"{reason}{who}"],
                    colors=[(220, 20, 20)],
                    radii=0.02 * max(np.ptp(self.setup.bounds, axis=1)),
                    show_labels=True,
                    draw_order=50.0,
                ),
            )
        self._ended = True

    # -- what is inside the robots (their reports, their knowledge) --------------------------

    def decisions(self, robot: int, rows: np.ndarray) -> None:
        """A robot's decision log (``transport.messages.DECISION_COLUMNS`` rows): x̄* and the
        series decisions, g, h and α at each decision time."""
        rows = np.asarray(rows, dtype=float).reshape(-1, 11)
        width = 0.004 * max(np.ptp(self.setup.bounds, axis=1))
        rgb = robot_rgb(robot)
        for name in ("decisions", *SERIES):  # each robot's series in its colour
            self.rec.log(
                f"robots/{robot}/series/{name}",
                self.rr.SeriesLines(colors=[rgb], names=[f"robot {robot}"]),
                static=True,
            )
        for n, row in enumerate(rows, start=1):
            t, _k, _x, _y, _wx, _wy, sx, sy, g, h, alpha = row.tolist()
            self._at(t)
            self.rec.log(f"robots/{robot}/series/decisions", self.rr.Scalars([float(n)]))
            for name, v in zip(SERIES, (g, h, alpha), strict=True):
                if not math.isnan(v):
                    self.rec.log(f"robots/{robot}/series/{name}", self.rr.Scalars([v]))
            if not (math.isnan(sx) or math.isnan(sy)):
                self.rec.log(
                    f"robots/{robot}/x_star",
                    self.rr.Points2D(
                        [[sx, sy]],
                        radii=2.0 * width,
                        colors=[(*rgb, 120)],
                        draw_order=35.0,
                    ),
                )

    def messages(self, events: Iterable[tuple[float, str]]) -> None:
        """The receivers' verdicts ``(t_send, cause)``, ``cause`` empty when delivered: the
        count dropped so far, per cause, at each drop's send time."""
        counts = dict.fromkeys(CAUSES, 0)
        for t, cause in sorted(e for e in events if e[1]):
            counts[cause] = counts.get(cause, 0) + 1
            self._at(t)
            self.rec.log(f"radio/dropped/{cause}", self.rr.Scalars([float(counts[cause])]))

    def knowledge(self, frames: Sequence[tuple[float, int, np.ndarray, np.ndarray]]) -> float:
        """Robots' knowledge maps ``(t, robot, mean, std)``: images at those times, the mean on
        the true field's scale and σ on one scale for all of them (0..the largest σ); returns
        that largest σ."""
        if not frames:
            return 0.0
        sigma_max = max(float(np.max(f[3])) for f in frames) or 1.0
        lo, hi = self.setup.value_range
        placed: set[int] = set()
        for t, robot, mean, std in sorted(frames, key=lambda f: (f[0], f[1])):
            if robot not in placed:
                self._grid_transform(f"robots/{robot}/knowledge", np.shape(mean))
                placed.add(robot)
            self._at(t)
            base = f"robots/{robot}/knowledge"
            self.rec.log(
                f"{base}/mean",
                self.rr.DepthImage(
                    np.asarray(mean, np.float32), colormap="plasma", depth_range=[lo, hi]
                ),
            )
            self.rec.log(
                f"{base}/std",
                self.rr.DepthImage(
                    np.asarray(std, np.float32), colormap="viridis", depth_range=[0.0, sigma_max]
                ),
            )
        self.rec.log(
            "log",
            self.rr.TextLog(
                f"knowledge σ scale: 0 to {sigma_max:.3g} (signal "
                "units, the largest σ of these maps)"
            ),
        )
        return sigma_max

    def flush(self) -> None:
        """Hand everything logged so far to the sinks."""
        self.rec.flush()


def blueprint(n_robots: int, focus: Sequence[int] = (), title: str = "swarm") -> Any:
    """The layout: the arena with robots, paths, plans, observations and the referee on the
    left; on the right the knowledge (σ and mean) of up to :data:`FOCUS_ROBOTS` robots, the
    per-robot series and the radio counters."""
    import rerun.blueprint as rrb

    ids = list(dict.fromkeys([*focus, *range(n_robots)]))[:FOCUS_ROBOTS]
    robots = range(n_robots)
    # Rerun's entity filters take a trailing /** only, no * inside a path: name each robot.
    main = rrb.Spatial2DView(
        name=title,
        origin="/",
        contents=[
            "+ /arena/**",
            "+ /referee/**",
            "+ /robots/**",
            *(f"- /robots/{i}/knowledge/**" for i in robots),
            *(f"- /robots/{i}/series/**" for i in robots),
        ],
    )

    def maps(kind: str, label: str) -> Any:
        return rrb.Tabs(
            *[
                rrb.Spatial2DView(
                    name=f"{label} robot {i}",
                    origin="/",
                    contents=[
                        "+ /arena/**",
                        f"+ /robots/{i}/knowledge/{kind}",
                        *(f"+ /robots/{j}/position" for j in robots),
                        "+ /referee/source",
                    ],
                )
                for i in ids
            ]
        )

    series = rrb.Tabs(
        *[
            rrb.TimeSeriesView(
                name=name, origin="/", contents=[f"+ /robots/{i}/series/{name}" for i in robots]
            )
            for name in ("g", "h", "alpha", "decisions")
        ],
        rrb.TimeSeriesView(name="radio", origin="/radio"),
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            main,
            rrb.Vertical(maps("std", "σ"), maps("mean", "mean"), series, row_shares=[2, 2, 2]),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(state="expanded"),
        collapse_panels=False,
    )


def drop_events(rows: Iterable[Mapping[str, Any]]) -> list[tuple[float, str]]:
    """``(t_send, cause)`` of message-log rows (``messages.csv`` dicts or ``MessageEvent``)."""
    out = []
    for r in rows:
        get = r.get if isinstance(r, Mapping) else lambda k, r=r: getattr(r, k)
        out.append((float(get("t_send_s")), str(get("cause") or "")))
    return out
