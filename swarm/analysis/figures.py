"""Study figures from a sweep's ``results.csv``: median and quartiles across seeds, PNG.

``plot_dir(DIR)`` finds which studies the sweep holds (``sweep.json``'s ``study``, else from the
varying columns) and draws each into ``DIR/figures/``:

- ``alpha_<scenario>.png`` (Study 1): completion time and mapping RMSE against alpha, one line per
  swarm size;
- ``scalability_<scenario>.png`` (Study 2): completion time, decisions per robot, mapping RMSE and
  knowledge gain per robot against swarm size, one line per alpha;
- ``comparison.png`` and ``comparison_speedup.png`` (Study 3): success rate and completion time per
  policy per case (log scale), and the speed-up against exhaustive search;
- ``observability_range.png``, ``observability_loss.png``: success and completion time against
  radio range and message loss;
- ``families.png`` (generated fields): success rate and completion time over the straight-line
  bound per policy and family;
- ``noise.png``: success rate and time over bound against measurement noise;
- ``variants.png``: the same per policy setting (e.g. the GP noise floor).

Bayes-Swarm's adaptive α (``alpha = "auto"``) is drawn as a dashed line across the α axis.

Completion time of a mission that did not find the source is taken as its time limit (right-
censored), so medians and quartiles stay defined and never flatter a policy; the figures say so.
Failed (crashed) rows are left out. Everything draws on a :class:`~matplotlib.figure.Figure` with
the Agg canvas: no pyplot, no global state.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from swarm.sweep.table import load_results, read_meta

__all__ = [
    "DRAWERS",
    "alpha_key",
    "detect_studies",
    "family",
    "fault_value",
    "plot_dir",
    "policy_label",
    "policy_order",
    "quartiles",
    "time_over_bound",
    "time_to_find",
]

Row = dict[str, Any]
DPI = 100
CENSORED = "not found: counted at t_max"


def time_to_find(row: Row) -> float:
    """Completion time, or the time limit if the source was not found (right-censored)."""
    if row.get("success"):
        return float(row["completion_time_s"])
    return float(row["t_max_s"])


def time_over_bound(row: Row) -> float | None:
    """Completion time (not found: the time limit) over the straight-line bound
    (|source - start| - ε)/V, the physical limit; None when the row has no bound."""
    bound = row.get("bound_s")
    if not bound:
        return None
    return time_to_find(row) / float(bound)


def alpha_key(alpha: Any) -> tuple[int, float]:
    """Sort key of alphas: numbers ascending, then ``"auto"``, then None."""
    if isinstance(alpha, int | float) and not isinstance(alpha, bool):
        return (0, float(alpha))
    return (1, 0.0) if alpha == "auto" else (2, 0.0)


def family(scenario: str) -> str:
    """A generated field's family (``gen-large-7`` or ``gen:large:7`` -> ``large``;
    ``gen-small-3-a12`` or ``gen:small:3:12`` -> ``small 12 m``); any other scenario's name."""
    text = str(scenario)
    if text.startswith("gen:"):
        parts = text.split(":")
        return parts[1] + (f" {parts[3]} m" if len(parts) > 3 else "")
    parts = text.split("-")
    if parts[0] != "gen" or len(parts) < 3:
        return text
    return parts[1] + (f" {parts[3][1:]} m" if len(parts) > 3 and parts[3][:1] == "a" else "")


def quartiles(values: Iterable[float]) -> tuple[float, float, float]:
    """(median, 25th, 75th percentile); NaNs if there are no values."""
    v = np.asarray([x for x in values if x is not None], dtype=float)
    if v.size == 0:
        return (math.nan, math.nan, math.nan)
    q1, med, q3 = np.percentile(v, [25, 50, 75])
    return float(med), float(q1), float(q3)


def fault_value(row: Row, key: str) -> float | None:
    """The value of fault ``key`` (``range``, ``loss``, ...) in a row's ``spec_faults``.

    ``range=none`` gives ``inf``; a key not given gives None.
    """
    value = None
    for item in row.get("spec_faults") or []:
        k, _, v = item.partition("=")
        if k.strip() == key:
            v = v.strip().lower()
            value = math.inf if v in ("none", "off", "inf") else float(v)
    return value


def policy_label(row: Row) -> str:
    """The policy's name, with the values of the parameters that tell its runs apart (the
    registry's ``label_params``): ``bayes-swarm α=0.4``, ``random-walk``."""
    from agents.policies import POLICIES

    info = POLICIES.get(str(row["policy"]))
    if info is None:  # a policy not installed here: its name
        return str(row["policy"])
    # a result column (alpha), else the run's own parameters (exhaustive's lane_spacing_m)
    given = row.get("spec_params") or {}
    shown = {p: row[p] if p in row else given.get(p) for p in info.label_params}
    return info.run_label(shown).replace(info.label, info.name, 1)


def policy_order(name: str) -> tuple[int, str]:
    """Where a policy goes in tables and figures (the registry's order, then the name)."""
    from agents.policies import POLICIES

    info = POLICIES.get(name)
    return (info.order if info is not None else 1000, name)


def _ok(rows: Iterable[Row]) -> list[Row]:
    return [r for r in rows if r.get("status") == "ok"]


def _group(rows: Iterable[Row], key: Callable[[Row], Any]) -> dict[Any, list[Row]]:
    out: dict[Any, list[Row]] = defaultdict(list)
    for r in rows:
        out[key(r)].append(r)
    return dict(out)


def _distinct(rows: Iterable[Row], col: str) -> list[Any]:
    values = {r[col] for r in rows if r.get(col) is not None}
    return sorted(values, key=alpha_key if col == "alpha" else None)


def detect_studies(rows: Sequence[Row], meta: dict[str, Any] | None = None) -> list[str]:
    """Which studies' figures fit these rows: ``sweep.json``'s study, else the varying columns."""
    if meta and meta.get("study") in DRAWERS:
        return [meta["study"]]
    ok = _ok(rows)
    if not ok:
        return []
    found = []
    if len(_distinct(ok, "policy")) > 1:
        found.append("comparison")
    bs = [r for r in ok if r["policy"] == "bayes-swarm"]
    if len(_distinct(bs, "alpha")) > 2:
        found.append("alpha")
    if len(_distinct(ok, "robots")) > 2:
        found.append("scalability")
    if any(fault_value(r, k) is not None for r in ok for k in ("range", "loss")):
        found.append("observability")
    return found or ["comparison"]


def _plain_log_x(ax, xs: Sequence[float], inf_at: float | None = None) -> None:
    """Log x axis labelled with the plain values themselves (2, 5, 20), not 2×10⁰; the value
    ``inf_at`` (where "unlimited" is drawn) is labelled ∞."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullLocator

    ax.set_xscale("log")
    ax.xaxis.set_major_locator(FixedLocator(sorted(set(xs))))
    ax.xaxis.set_minor_locator(NullLocator())
    ax.xaxis.set_major_formatter(
        FuncFormatter(lambda v, _pos: "∞" if inf_at is not None and v == inf_at else f"{v:g}")
    )


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=DPI)
    return path


def _band(ax, xs, groups: Sequence[Sequence[float]], label: str, **kw) -> None:
    stats = np.array([quartiles(g) for g in groups])
    (line,) = ax.plot(xs, stats[:, 0], marker="o", markersize=3.5, label=label, **kw)
    ax.fill_between(xs, stats[:, 1], stats[:, 2], color=line.get_color(), alpha=0.2, linewidth=0)


def _seeds_note(rows: Sequence[Row]) -> str:
    per = _group(
        rows, lambda r: "|".join(p for p in r["run_key"].split("|") if p != f"s{r['seed']}")
    )
    counts = sorted({len(v) for v in per.values()})
    n = f"{counts[0]}" if len(counts) == 1 else f"{counts[0]}–{counts[-1]}"
    return f"median and quartiles over {n} seeds"


# -- Study 1 ---------------------------------------------------------------------------------


def draw_alpha(rows: Sequence[Row], out_dir: Path) -> list[Path]:
    """Completion time and mapping RMSE against alpha, one line per swarm size, per scenario;
    the adaptive α (``auto``) as a dashed line of the same colour."""
    paths = []
    bs = [r for r in _ok(rows) if r["policy"] == "bayes-swarm"]
    for scenario, srows in sorted(_group(bs, lambda r: r["scenario"]).items()):
        fig = Figure(figsize=(10, 4), layout="constrained")
        ax_t, ax_e = fig.subplots(1, 2)
        for n, nrows in sorted(_group(srows, lambda r: r["robots"]).items()):
            groups = _group(nrows, lambda r: r["alpha"])
            by_a = sorted(
                ((a, g) for a, g in groups.items() if alpha_key(a)[0] == 0),
                key=lambda item: item[0],
            )
            xs = [a for a, _ in by_a]
            auto = groups.get("auto", [])
            for ax, fn in ((ax_t, time_to_find), (ax_e, lambda r: r["mapping_rmse"])):
                if xs:
                    _band(ax, xs, [[fn(r) for r in g] for _, g in by_a], f"{n} robots")
                if auto:
                    color = ax.lines[-1].get_color() if xs else None
                    med = quartiles(fn(r) for r in auto)[0]
                    ax.axhline(med, color=color, linestyle="--", linewidth=1,
                               label=f"{n} robots, α=auto")  # fmt: skip
        t_max = max(r["t_max_s"] for r in srows)
        ax_t.axhline(t_max, color="0.5", linestyle=":", linewidth=1, label=f"t_max {t_max:g} s")
        ax_t.set(xlabel="α (exploitation weight)", ylabel="completion time (s)")
        ax_t.set_title(f"completion time ({CENSORED})", fontsize=9)
        ax_e.set(xlabel="α (exploitation weight)", ylabel="mapping RMSE (signal units)")
        ax_e.set_title("knowledge model error at mission end", fontsize=9)
        for ax in (ax_t, ax_e):
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
        fig.suptitle(f"Study 1, {scenario}: Bayes-Swarm against α ({_seeds_note(srows)})")
        paths.append(_save(fig, out_dir / f"alpha_{scenario}.png"))
    return paths


# -- Study 2 ---------------------------------------------------------------------------------


def _gain(r: Row) -> float | None:
    # Mean over robots of the knowledge-gain term g of their chosen waypoints (None when the
    # policy has no g, e.g. baselines, or the CSV predates the column): quartiles skips None,
    # so one seed without it does not hide the point.
    g = r.get("knowledge_gain_mean")
    return None if g is None else float(g)


def draw_scalability(rows: Sequence[Row], out_dir: Path) -> list[Path]:
    """Completion time, decisions/robot, mapping RMSE, knowledge gain/robot against swarm size."""
    panels = [
        ("completion time (s)", time_to_find, f"completion time ({CENSORED})"),
        ("decisions per robot", lambda r: r["decisions_per_robot"], "decisions per robot"),
        ("mapping RMSE (signal units)", lambda r: r["mapping_rmse"], "mapping error"),
        ("mean knowledge gain ḡ per robot", _gain, "knowledge gain per robot (paper: ḡ)"),
    ]
    paths = []
    for scenario, srows in sorted(_group(_ok(rows), lambda r: r["scenario"]).items()):
        fig = Figure(figsize=(10, 7), layout="constrained")
        axes = fig.subplots(2, 2).ravel()
        for label, lrows in sorted(_group(srows, policy_label).items()):
            by_n = sorted(_group(lrows, lambda r: r["robots"]).items())
            xs = [n for n, _ in by_n]
            for ax, (_, fn, _) in zip(axes, panels, strict=True):
                _band(ax, xs, [[fn(r) for r in g] for _, g in by_n], label)
        sizes = [r["robots"] for r in srows]
        for ax, (ylabel, _, title) in zip(axes, panels, strict=True):
            ax.set(xlabel="swarm size (robots)", ylabel=ylabel)
            _plain_log_x(ax, sizes)
            ax.set_title(title, fontsize=9)
            ax.grid(alpha=0.3, which="both")
            ax.legend(fontsize=8)
        fig.suptitle(f"Study 2, {scenario}: scalability ({_seeds_note(srows)})")
        paths.append(_save(fig, out_dir / f"scalability_{scenario}.png"))
    return paths


# -- Study 3 ---------------------------------------------------------------------------------


def _label_order(labels: Iterable[str]) -> list[str]:
    return sorted(set(labels), key=lambda s: (policy_order(s.split(" ", 1)[0]), s))


def censored_median(rows: Sequence[Row]) -> bool:
    """Whether the median time to find of ``rows`` is a censored value: at least half the seeds
    did not find the source, so the median is the time limit (a lower bound), not a time."""
    return bool(rows) and 2 * sum(1 for r in rows if not r.get("success")) >= len(rows)


def _mark_censored(ax, bars, groups: Sequence[Sequence[Row]], color: str) -> None:
    """Hatch the bars whose median is censored, open them, and write "≥ t" above them."""
    for bar, rows in zip(bars, groups, strict=True):
        if not censored_median(rows):
            continue
        bar.set(hatch="///", facecolor="white", edgecolor=color, linewidth=1.2,
                gid="censored")  # fmt: skip
        ax.annotate(
            f"≥{bar.get_height():g}", (bar.get_x() + bar.get_width() / 2, bar.get_height()),
            xytext=(0, 3), textcoords="offset points", ha="center", va="bottom", fontsize=7,
            color=color, gid="censored-label",
        )  # fmt: skip


def _mark_zero_success(ax, pos, succ: Sequence[float], width: float) -> None:
    """A zero success rate is a measured 0, not a missing bar: mark it with a × and "0"."""
    for p, v in zip(pos, succ, strict=True):
        if v == 0:
            ax.plot([p], [0.0], marker="x", ms=7, mew=1.8, color="tab:red", clip_on=False,
                    gid="zero-success", zorder=5)  # fmt: skip
            ax.annotate("0", (p, 0.0), xytext=(0, 6), textcoords="offset points", ha="center",
                        va="bottom", fontsize=7, color="tab:red")  # fmt: skip


def draw_comparison(rows: Sequence[Row], out_dir: Path) -> list[Path]:
    """Success rate and completion time per policy per case; speed-up against exhaustive."""
    ok = _ok(rows)
    if not ok:
        return []
    cases = _distinct(ok, "scenario")
    labels = _label_order(policy_label(r) for r in ok)
    cell = _group(ok, lambda r: (r["scenario"], policy_label(r)))
    color = {label: f"C{k % 10}" for k, label in enumerate(labels)}  # same in both figures
    width = 0.8 / len(labels)
    x = np.arange(len(cases))
    fig = Figure(figsize=(10, 7.5), layout="constrained")
    ax_s, ax_t = fig.subplots(2, 1, sharex=True)
    for k, label in enumerate(labels):
        pos = x - 0.4 + width * (k + 0.5)
        succ = [np.mean([bool(r["success"]) for r in cell.get((c, label), [])] or [np.nan])
                for c in cases]  # fmt: skip
        stats = np.array([quartiles(time_to_find(r) for r in cell.get((c, label), []))
                          for c in cases])  # fmt: skip
        ax_s.bar(pos, succ, width, label=label, color=color[label])
        _mark_zero_success(ax_s, pos, succ, width)
        err = np.vstack([stats[:, 0] - stats[:, 1], stats[:, 2] - stats[:, 0]])
        bars = ax_t.bar(pos, stats[:, 0], width, yerr=err, capsize=2, label=label,
                        color=color[label])  # fmt: skip
        _mark_censored(ax_t, bars, [cell.get((c, label), []) for c in cases], color[label])
    ax_s.set(ylabel="success rate", ylim=(0, 1.05))
    ax_s.set_title(
        "fraction of seeds that found the source within t_max (× 0: none did)", fontsize=9
    )
    ax_t.set(ylabel="completion time (s, log)", yscale="log")
    ax_t.set_title(
        f"median completion time, bars: quartiles ({CENSORED}; hatched, ≥: the median is "
        "censored, most seeds failed)",
        fontsize=9,
    )
    ax_t.set_xticks(x, cases)
    ax_t.set_xlabel("case study")
    for ax in (ax_s, ax_t):
        ax.grid(alpha=0.3, axis="y", which="both")
    fig.legend(*ax_s.get_legend_handles_labels(), loc="outside lower center", fontsize=8,
               ncols=min(len(labels), 6))  # fmt: skip
    robots = ", ".join(map(str, _distinct(ok, "robots")))
    fig.suptitle(f"Study 3: comparison, {robots} robots ({_seeds_note(ok)})")
    paths = [_save(fig, out_dir / "comparison.png")]

    exh = {c: quartiles(time_to_find(r) for r in cell.get((c, "exhaustive"), []))[0] for c in cases}
    if any(math.isfinite(v) for v in exh.values()):
        others = [lab for lab in labels if lab != "exhaustive"]
        fig = Figure(figsize=(10, 4.5), layout="constrained")
        ax = fig.subplots()
        w = 0.8 / max(1, len(others))
        for k, label in enumerate(others):
            pos = x - 0.4 + w * (k + 0.5)
            ratio = [exh[c] / quartiles(time_to_find(r) for r in cell.get((c, label), []))[0]
                     for c in cases]  # fmt: skip
            ax.bar(pos, ratio, w, label=label, color=color[label])
        ax.axhline(1.0, color="0.3", linewidth=0.8)
        ax.axhline(5.0, color="tab:red", linestyle=":", linewidth=1, label="5x (paper's claim)")
        ax.set(ylabel="speed-up vs exhaustive (×, log)", yscale="log", xlabel="case study")
        ax.set_xticks(x, cases)
        ax.set_title(
            "median exhaustive completion time / median completion time of the policy "
            "(an upper bound where the policy mostly failed)",
            fontsize=9,
        )
        ax.grid(alpha=0.3, axis="y", which="both")
        fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", fontsize=8,
                   ncols=min(len(others) + 1, 6))  # fmt: skip
        paths.append(_save(fig, out_dir / "comparison_speedup.png"))
    return paths


# -- observability ---------------------------------------------------------------------------


def draw_observability(rows: Sequence[Row], out_dir: Path) -> list[Path]:
    """Success rate and completion time against radio range and against message loss."""
    paths = []
    ok = _ok(rows)
    axes_spec = [
        ("range", "radio range (m, log; ∞ = unlimited)", True),
        ("loss", "message loss probability", False),
    ]
    for key, xlabel, logx in axes_spec:
        krows = [r for r in ok if fault_value(r, key) is not None]
        if not krows:
            continue
        fig = Figure(figsize=(10, 4), layout="constrained")
        ax_s, ax_t = fig.subplots(1, 2)
        finite = [v for r in krows if math.isfinite(v := fault_value(r, key))]
        top = max(finite) * 2 if finite else 1.0  # where "unlimited" is drawn
        all_x: list[float] = []
        lines = _group(krows, lambda r: (r["scenario"], policy_label(r)))
        for label, lrows in sorted(lines.items()):
            by_v = sorted(_group(lrows, lambda r, k=key: fault_value(r, k)).items())
            xs = [v if math.isfinite(v) else top for v, _ in by_v]
            all_x += xs
            name = f"{label[0]}, {label[1]}"
            ax_s.plot(xs, [np.mean([bool(r["success"]) for r in g]) for _, g in by_v],
                      marker="o", label=name)  # fmt: skip
            _band(ax_t, xs, [[time_to_find(r) for r in g] for _, g in by_v], name)
        ax_s.set(xlabel=xlabel, ylabel="success rate", ylim=(-0.02, 1.05))
        ax_t.set(xlabel=xlabel, ylabel="completion time (s)")
        ax_t.set_title(f"median and quartiles ({CENSORED})", fontsize=9)
        for ax in (ax_s, ax_t):
            if logx:
                _plain_log_x(ax, all_x, inf_at=top)
            ax.grid(alpha=0.3, which="both")
            ax.legend(fontsize=8)
        fig.suptitle(f"Partial observability: {key} ({_seeds_note(krows)})")
        paths.append(_save(fig, out_dir / f"observability_{key}.png"))
    return paths


# -- generated fields, noise, variants -------------------------------------------------------


def _setting_label(r: Row) -> str:
    """The policy's label plus its other given parameters (``bayes-swarm α=auto
    noise_var_min=0.0001``)."""
    extra = {k: v for k, v in (r.get("spec_params") or {}).items() if k != "lane_spacing_m"}
    return " ".join([policy_label(r), *(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                                        for k, v in sorted(extra.items()))])  # fmt: skip


def _bars(rows: Sequence[Row], group: Callable[[Row], Any], title: str, path: Path) -> Path:
    """Success rate and time over bound (median, quartile bars) per label and group."""
    ok = [r for r in _ok(rows) if time_over_bound(r) is not None]
    groups = sorted({group(r) for r in ok}, key=str)
    labels = sorted({_setting_label(r) for r in ok},
                    key=lambda s: (policy_order(s.split(" ", 1)[0]), s))  # fmt: skip
    cell = _group(ok, lambda r: (group(r), _setting_label(r)))
    width = 0.8 / max(1, len(labels))
    x = np.arange(len(groups))
    fig = Figure(figsize=(10, 7), layout="constrained")
    ax_s, ax_t = fig.subplots(2, 1, sharex=True)
    for k, label in enumerate(labels):
        pos = x - 0.4 + width * (k + 0.5)
        succ = [np.mean([bool(r["success"]) for r in cell.get((g, label), [])] or [np.nan])
                for g in groups]  # fmt: skip
        stats = np.array([quartiles(time_over_bound(r) for r in cell.get((g, label), []))
                          for g in groups])  # fmt: skip
        ax_s.bar(pos, succ, width, label=label, color=f"C{k % 10}")
        _mark_zero_success(ax_s, pos, succ, width)
        err = np.vstack([stats[:, 0] - stats[:, 1], stats[:, 2] - stats[:, 0]])
        ax_t.bar(pos, stats[:, 0], width, yerr=err, capsize=2, color=f"C{k % 10}")
    ax_s.set(ylabel="success rate", ylim=(0, 1.05))
    ax_t.axhline(1.0, color="0.3", linewidth=0.8)
    ax_t.set(ylabel="completion time / straight-line bound")
    ax_t.set_title(f"median, bars: quartiles ({CENSORED})", fontsize=9)
    ax_t.set_xticks(x, [str(g) for g in groups])
    for ax in (ax_s, ax_t):
        ax.grid(alpha=0.3, axis="y")
    fig.legend(*ax_s.get_legend_handles_labels(), loc="outside lower center", fontsize=8,
               ncols=min(len(labels), 4))  # fmt: skip
    fig.suptitle(title)
    return _save(fig, path)


def draw_families(rows: Sequence[Row], out_dir: Path) -> list[Path]:
    """Generated fields: success and time over bound per policy, per family and swarm size."""
    ok = _ok(rows)
    if not ok:
        return []
    title = "Generated fields: Bayes-Swarm's α per family"
    return [_bars(ok, lambda r: f"{family(r['scenario'])}, {r['robots']} robots", title,
                  out_dir / "families.png")]  # fmt: skip


def draw_noise(rows: Sequence[Row], out_dir: Path) -> list[Path]:
    """Success and time over bound per policy against measurement noise, per scenario family."""
    ok = _ok(rows)
    if not ok:
        return []
    return [_bars(ok, lambda r: f"{family(r['scenario'])}, noise {r.get('noise_std') or 0:g}",
                  "Measurement noise", out_dir / "noise.png")]  # fmt: skip


def draw_variants(rows: Sequence[Row], out_dir: Path) -> list[Path]:
    """Success and time over bound per policy setting (its parameters), per scenario family."""
    ok = _ok(rows)
    if not ok:
        return []
    return [_bars(ok, lambda r: family(r["scenario"]), "Policy settings",
                  out_dir / "variants.png")]  # fmt: skip


DRAWERS: dict[str, Callable[[Sequence[Row], Path], list[Path]]] = {
    "alpha": draw_alpha,
    "scalability": draw_scalability,
    "comparison": draw_comparison,
    "observability": draw_observability,
    "families": draw_families,
    "noise": draw_noise,
    "variants": draw_variants,
}


def plot_dir(path: Path) -> list[Path]:
    """Draw the figures of the sweep in ``path`` into ``path/figures/``; return the files.

    Raises:
        SweepError: no ``results.csv`` in ``path``.
    """
    path = Path(path)
    rows = load_results(path)
    studies = detect_studies(rows, read_meta(path))
    out = path / "figures"
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for name in studies:
        written += DRAWERS[name](rows, out)
    return written
