"""``swarm report``: the markdown results report (``docs/results.md``) from sweep directories.

The rows of every sweep directory of one study (``sweep.json``'s ``study``, else detected) are
merged into that study's section; Study 1 and Study 2 also take the Bayes-Swarm rows of
comparison sweeps that extend their own grids (the same scenario and policy label at another
swarm size or α), so no mission is run twice. Each section's figures are drawn from its merged
rows next to the report (``figures/<study>_<name>.png``). Tables: success rates, median and
quartiles of completion time (not found = counted at t_max), completion time over the
straight-line bound (|source - start| - ε)/V, the speed-up against exhaustive search, the paper's
Table 3 numbers side by side, the acceptance checks of the adaptive α (issue 12), and the
measured wall times of the sweep sessions. The discussion paragraphs are fixed text in this
module; the numbers in the tables come from the rows.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from swarm.analysis.figures import (
    DRAWERS,
    _group,
    _label_order,
    _ok,
    _setting_label,
    alpha_key,
    detect_studies,
    family,
    fault_value,
    policy_label,
    quartiles,
    time_over_bound,
    time_to_find,
)
from swarm.sweep.table import load_results, read_meta

__all__ = ["PAPER_SCALABILITY_CHANGE", "PAPER_TABLE", "build_report", "write_report"]

Row = dict[str, Any]

PAPER_TABLE: dict[str, dict[str, tuple[float | None, str]]] = {
    "case1": {
        "bayes-swarm": (246.1, "1/1"),
        "random-walk": (20_394.0, "1/5"),
        "exhaustive": (22_174.0, "1/1"),
    },
    "case2": {
        "bayes-swarm": (42.5, "1/1"),
        "random-walk": (227.6, "5/5"),
        "exhaustive": (225.3, "1/1"),
    },
    "case3": {
        "bayes-swarm": (260.1, "1/1"),
        "random-walk": (None, "0/5"),
        "exhaustive": (22_174.0, "1/1"),
    },
    "case4": {
        "bayes-swarm": (373.2, "1/1"),
        "random-walk": (None, "0/5"),
        "exhaustive": (9_163.0, "1/1"),
    },
}
"""Table 3 of Ghassemi & Chowdhury (IDETC 2019): 5 robots, alpha 0.4; (total time s, success).
Random walk: best of 5 runs. Exhaustive in case 4: the arena split into four quarters."""


def _t(x: float) -> str:
    if x is None or not math.isfinite(x):
        return "—"
    return f"{x:,.0f}" if x >= 1000 else f"{x:.1f}"


def _censored(rows: Sequence[Row]) -> bool:
    """True if the median completion time is a time limit (at least half the seeds not found)."""
    return bool(rows) and 2 * sum(not r["success"] for r in rows) >= len(rows)


def _med_iqr(rows: Sequence[Row]) -> str:
    med, q1, q3 = quartiles(time_to_find(r) for r in rows)
    if not math.isfinite(med):
        return "—"
    return f"{'≥ ' if _censored(rows) else ''}{_t(med)} [{_t(q1)}–{_t(q3)}]"


def _speedup(exh: Sequence[Row], rows: Sequence[Row]) -> str:
    """Median exhaustive time / median time; ≤ or ≥ where a median is only a bound."""
    e = quartiles(time_to_find(r) for r in exh)[0]
    m = quartiles(time_to_find(r) for r in rows)[0]
    if not (exh and rows and math.isfinite(e) and math.isfinite(m) and m > 0):
        return "—"
    lo, hi = _censored(exh), _censored(rows)  # exhaustive time a lower bound / policy's too
    if lo and hi:
        return "—"
    ratio = e / m
    text = f"{ratio:.1f}" if ratio >= 0.1 else f"{ratio:.2g}"  # 0.034, not 0.0
    return f"{'≥ ' if lo else '≤ ' if hi else ''}{text}×"


def _success(rows: Sequence[Row]) -> str:
    return f"{sum(bool(r['success']) for r in rows)}/{len(rows)}"


def _tob(rows: Sequence[Row]) -> str:
    """Median [quartiles] of completion time over the straight-line bound (``≥``: censored)."""
    med, q1, q3 = quartiles(time_over_bound(r) for r in rows)
    if not math.isfinite(med):
        return "—"
    return f"{'≥ ' if _censored(rows) else ''}{med:.2f} [{q1:.2f}–{q3:.2f}]"


def _median_time(rows: Sequence[Row]) -> float:
    return quartiles(time_to_find(r) for r in rows)[0]


FIXED_ALPHAS = (0.02, 0.05, 0.1, 0.2, 0.4)
"""The fixed alphas the adaptive one is held against (issue 12's acceptance)."""
AUTO_SLOWDOWN = 1.15
"""Issue 12: auto's median completion time at most this × the best fixed alpha's."""
AUTO_SUCCESS = 0.95
"""Issue 12: auto's success rate over generated fields at least this."""


def _default_alpha(scenario: str) -> float | None:
    from swarm.sweep.studies import default_alpha

    try:
        return default_alpha(scenario)
    except Exception:  # a scenario file that is gone: no default to mark
        return None


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


# -- sections --------------------------------------------------------------------------------


def _comparison(rows: Sequence[Row]) -> list[str]:
    ok = _ok(rows)
    cases = sorted({r["scenario"] for r in ok})
    cell = _group(ok, lambda r: (r["scenario"], policy_label(r)))
    labels = _label_order(policy_label(r) for r in ok)
    lines = ["## Study 3: comparison against the baselines", ""]
    n_robots = sorted({r["robots"] for r in ok})
    t_limits = _group(ok, lambda r: (r["scenario"], r["policy"] == "bayes-swarm"))
    lines += [
        f"{', '.join(map(str, n_robots))} robots. Completion time: median [quartiles] over seeds, "
        "in seconds of mission time; a mission that did not find the source counts as its time "
        "limit, so a median at the limit means most seeds failed. Speed-up = median of "
        "exhaustive search / median of the policy. Paper: Table 3 of the IDETC 2019 paper "
        "(alpha 0.4, one run; random walk: best of 5).",
        "",
    ]
    limits = []
    for c in cases:
        bs = {r["t_max_s"] for r in t_limits.get((c, True), [])}
        base = {r["t_max_s"] for r in t_limits.get((c, False), [])}
        bounds = {round(r["bound_s"], 1) for r in ok if r["scenario"] == c and r.get("bound_s")}
        limits.append(
            f"{c}: bound {', '.join(_t(x) for x in sorted(bounds)) or '—'} s, "
            f"Bayes-Swarm {', '.join(_t(x) for x in sorted(bs)) or '—'} s, "
            f"baselines {', '.join(_t(x) for x in sorted(base)) or '—'} s"
        )
    lines += [
        "Straight-line bound (|source − start| − ε)/V: the earliest any robot can reach the "
        "source; time / bound is the completion time over it (median [quartiles]). Exhaustive "
        "search sweeps lanes 2ε apart unless labelled `lanes=ε` (0.05 m). Time limits: "
        + "; ".join(limits)
        + ".",
        "",
    ]
    table = []
    checks = []
    for c in cases:
        exh = cell.get((c, "exhaustive"), [])
        default = _default_alpha(c)
        for label in labels:
            group = cell.get((c, label), [])
            if not group:
                continue
            speed_text = "1.0×" if label == "exhaustive" else _speedup(exh, group)
            policy = group[0]["policy"]
            alpha = group[0]["alpha"]
            name = label
            if policy == "bayes-swarm" and default is not None and alpha == default:
                name += " (default)"
            paper = PAPER_TABLE.get(c, {}).get(policy)
            if policy == "bayes-swarm" and alpha != 0.4:
                paper = None
            paper_exh = PAPER_TABLE.get(c, {}).get("exhaustive", (None, ""))[0]
            paper_speed = (
                f"{paper_exh / paper[0]:.1f}×"
                if paper is not None and paper[0] and paper_exh and policy != "exhaustive"
                else ""
            )
            table.append(
                [
                    c,
                    name,
                    _success(group),
                    _med_iqr(group),
                    _tob(group),
                    speed_text,
                    "" if paper is None else _t(paper[0]) if paper[0] else "—",
                    "" if paper is None else paper[1],
                    paper_speed,
                ]
            )
            if policy == "bayes-swarm" and default is not None and alpha == default:
                checks.append((c, group))
    lines += _table(
        [
            "case",
            "policy",
            "success",
            "completion time (s)",
            "time / bound",
            "speed-up vs exhaustive",
            "paper time (s)",
            "paper success",
            "paper speed-up",
        ],
        table,
    )
    if checks:
        lines += [
            "",
            "**Completion time over the straight-line bound, Bayes-Swarm at its default α** "
            '(the paper\'s "≥ 5× faster than exhaustive search" is retired: it tests the lane '
            "layout, not the algorithm — halving the lane spacing doubles the exhaustive time):",
            "",
        ]
        lines += [f"- {c}: {_tob(group)} (completion {_med_iqr(group)} s)" for c, group in checks]
    lines += _auto_acceptance(cell, cases)
    return lines


def _auto_acceptance(cell: dict[Any, list[Row]], cases: Sequence[str]) -> list[str]:
    """Issue 12: with no α given (auto), every seed finds the source and the median completion
    time is at most 1.15× that of the best fixed α of :data:`FIXED_ALPHAS` for that case."""
    out = []
    for c in cases:
        auto = cell.get((c, "bayes-swarm α=auto"), [])
        fixed = {a: cell.get((c, f"bayes-swarm α={a:g}"), []) for a in FIXED_ALPHAS}
        fixed = {a: g for a, g in fixed.items() if g}
        if not auto or not fixed:
            continue
        best = min(fixed, key=lambda a: (_median_time(fixed[a]), -sum(r["success"] for r in
                                                                      fixed[a])))  # fmt: skip
        ratio = _median_time(auto) / _median_time(fixed[best])
        all_found = all(r["success"] for r in auto)
        ok = all_found and ratio <= AUTO_SLOWDOWN
        out.append(
            f"- {c}: auto {_success(auto)}, {_med_iqr(auto)} s; best fixed α = {best:g} "
            f"({_success(fixed[best])}, {_med_iqr(fixed[best])} s); ratio {ratio:.2f} — "
            + ("yes" if ok else "**no**")
        )
    if not out:
        return []
    return [
        "",
        f"**Acceptance (issue 12): with no α given (auto), every seed finds the source and the "
        f"median completion time is at most {AUTO_SLOWDOWN:g}× that of the best fixed α "
        f"({', '.join(f'{a:g}' for a in FIXED_ALPHAS)}) for the case.**",
        "",
        *out,
    ]


def _alpha(rows: Sequence[Row]) -> list[str]:
    bs = [r for r in _ok(rows) if r["policy"] == "bayes-swarm"]
    lines = ["## Study 1: the exploitation weight alpha", ""]
    lines += [
        "Median completion time in seconds (not found = t_max) and successes, per alpha (rows) "
        "and swarm size (columns); mapping RMSE median in the figure.",
        "",
    ]
    for scenario, srows in sorted(_group(bs, lambda r: r["scenario"]).items()):
        sizes = sorted({r["robots"] for r in srows})
        cells = _group(srows, lambda r: (r["alpha"], r["robots"]))
        alphas = sorted({r["alpha"] for r in srows}, key=alpha_key)
        body = []
        for a in alphas:
            row = [a if isinstance(a, str) else f"{a:g}"]
            for n in sizes:
                g = cells.get((a, n), [])
                med = quartiles(time_to_find(r) for r in g)[0]
                row.append(f"{_t(med)} ({_success(g)})" if g else "")
            body.append(row)
        lines += [f"### {scenario}", ""]
        lines += _table(["α"] + [f"{n} robots" for n in sizes], body)
        lines.append("")
        reliable = []
        numbers = [a for a in alphas if not isinstance(a, str)]
        for n in sizes:
            good = [a for a in numbers if _all_found(cells.get((a, n), []))]
            auto = cells.get(("auto", n), [])
            note = f" (auto: {_success(auto)})" if auto else ""
            reliable.append(f"{n} robots: {_alpha_set(good, numbers)}{note}")
        lines += [f"Every seed found the source for α in — {'; '.join(reliable)}.", ""]
        if scenario in PAPER_ALPHA:
            lines += [f"Paper: {PAPER_ALPHA[scenario]}", ""]
    return lines


PAPER_ALPHA = {
    "case4": "with 10 robots and T_max = 700 s, α > 0.04 does not find the source and the best "
    "performance needs α < 0.02 (Study 1 text).",
}
"""What the paper reports of its Study 1, per case, beside our alpha table."""


def _all_found(rows: Sequence[Row]) -> bool:
    return bool(rows) and all(r["success"] for r in rows)


def _alpha_set(alphas: Sequence[float], grid: Sequence[float]) -> str:
    """``[0.02, 0.04, 0.06, 0.3]`` on the grid 0, 0.02, ... -> ``0.02–0.06, 0.3``: runs of
    consecutive grid values."""
    if not alphas:
        return "none"
    index = {a: i for i, a in enumerate(grid)}
    runs: list[list[float]] = []
    for a in alphas:
        if runs and index[a] == index[runs[-1][-1]] + 1:
            runs[-1].append(a)
        else:
            runs.append([a])
    return ", ".join(f"{r[0]:g}" if len(r) == 1 else f"{r[0]:g}–{r[-1]:g}" for r in runs)


def _scalability(rows: Sequence[Row]) -> list[str]:
    lines = ["## Study 2: scalability", ""]
    body = []
    for (scenario, label, n), g in sorted(
        _group(_ok(rows), lambda r: (r["scenario"], policy_label(r), r["robots"])).items()
    ):
        rmse = quartiles(r["mapping_rmse"] for r in g)[0]
        gain = quartiles(r.get("knowledge_gain_mean") for r in g)[0]
        body.append(
            [
                scenario,
                label,
                str(n),
                _success(g),
                _med_iqr(g),
                f"{quartiles(r['decisions_per_robot'] for r in g)[0]:.1f}",
                "—" if not math.isfinite(rmse) else f"{rmse:.4f}",
                "—" if not math.isfinite(gain) else f"{gain:.4f}",
                f"{quartiles(r['wall_time_s'] for r in g)[0]:.1f}",
            ]
        )
    lines += _table(
        [
            "case",
            "policy",
            "robots",
            "success",
            "completion time (s)",
            "decisions / robot",
            "mapping RMSE",
            "knowledge gain ḡ",
            "wall time / mission (s)",
        ],
        body,
    )
    lines += [
        "",
        "Knowledge gain ḡ: per robot, the mean of the knowledge-gain term g (normalised path-mean "
        "σ, in [0, 1]) at its chosen waypoints after the first decision, then the mean over "
        "robots (`knowledge_gain_mean`); median over seeds.",
    ]
    lines += _scalability_trend(rows)
    return lines


PAPER_SCALABILITY_CHANGE = {
    "completion time": -41.3,
    "decisions / robot": -64.0,
    "knowledge gain ḡ": -83.3,
    "mapping RMSE": -16.6,
}
"""Study 2 of the paper (case 4, alpha 0.4): change in percent from 2 to 100 robots."""

_TREND_FIELDS = {
    "completion time": None,  # time_to_find: not found counts as t_max
    "decisions / robot": "decisions_per_robot",
    "knowledge gain ḡ": "knowledge_gain_mean",
    "mapping RMSE": "mapping_rmse",
}


def _scalability_trend(rows: Sequence[Row]) -> list[str]:
    """The change of each Study-2 median from the smallest to the largest swarm, beside the
    paper's (which reports it from 2 to 100 robots at alpha 0.4)."""
    body = []
    for (scenario, label), g in sorted(
        _group(_ok(rows), lambda r: (r["scenario"], policy_label(r))).items()
    ):
        sizes = sorted({r["robots"] for r in g})
        if len(sizes) < 2:
            continue
        lo = [r for r in g if r["robots"] == sizes[0]]
        hi = [r for r in g if r["robots"] == sizes[-1]]
        cells = [scenario, label, f"{sizes[0]} → {sizes[-1]}"]
        for column in _TREND_FIELDS.values():
            if column is None:
                a, b = (quartiles(time_to_find(r) for r in part)[0] for part in (lo, hi))
            else:
                a, b = (quartiles(r.get(column) for r in part)[0] for part in (lo, hi))
            ok = math.isfinite(a) and math.isfinite(b) and a != 0
            cells.append(f"{100.0 * (b - a) / a:+.1f}%" if ok else "—")
        body.append(cells)
    if not body:
        return []
    paper = [f"{v:+.1f}%" for v in PAPER_SCALABILITY_CHANGE.values()]
    body.append(["case4 (paper)", "bayes-swarm α=0.4", "2 → 100", *paper])
    return [
        "",
        "Change of the medians from the smallest to the largest swarm (completion time counts a "
        "mission that did not find the source at its time limit, so a change between two "
        "censored medians is 0):",
        "",
        *_table(["case", "policy", "robots", *_TREND_FIELDS], body),
    ]


def _observability(rows: Sequence[Row]) -> list[str]:
    lines = ["## Beyond the paper: partial observability", ""]
    for key, unit in (("range", "radio range (m)"), ("loss", "message loss")):
        krows = [r for r in _ok(rows) if fault_value(r, key) is not None]
        if not krows:
            continue
        body = []
        for (scenario, n, label, v), g in sorted(
            _group(
                krows,
                lambda r, k=key: (r["scenario"], r["robots"], policy_label(r), fault_value(r, k)),
            ).items()
        ):
            dropped = quartiles(
                r["messages_dropped"] / r["messages_received"] if r["messages_received"] else 0.0
                for r in g
            )[0]
            body.append(
                [
                    scenario,
                    str(n),
                    label,
                    "∞" if math.isinf(v) else f"{v:g}",
                    _success(g),
                    _med_iqr(g),
                    f"{dropped:.0%}",
                ]
            )
        lines += _table(
            [
                "case",
                "robots",
                "policy",
                unit,
                "success",
                "completion time (s)",
                "radio messages dropped",
            ],
            body,
        )
        lines.append("")
    return lines


def _families(rows: Sequence[Row]) -> list[str]:
    """Generated fields: success and time over bound per family, swarm size and policy, with
    issue 12's acceptance (auto's success >= 95 % and >= every fixed α's on the same fields)."""
    ok = [r for r in _ok(rows) if r.get("bound_s")]
    lines = ["## Generated fields: one α for every field", ""]
    lines += [
        "Fields from `scenarios/generate.py` (one source, 2-5 decoys, one of them on the way; "
        "start at the centre or a corner; t_max = 3 × the straight-line bound), loaded by name "
        "(`gen:FAMILY:SEED`), one mission per field (mission seed 0), so the spread is over "
        "fields. Time / bound: completion time (not found: t_max) over the straight-line bound; "
        "median [quartiles]. These seeds were never used while the adaptive α was developed "
        "(development used seeds 100-109, `docs/studies/alpha-dev*.toml`).",
        "",
    ]
    body, checks = [], []
    for (fam, n), grows in sorted(
        _group(ok, lambda r: (family(r["scenario"]), r["robots"])).items()
    ):
        by_label = _group(grows, policy_label)
        labels = sorted(by_label, key=lambda s: (s != "bayes-swarm α=auto", s))
        for label in labels:
            g = by_label[label]
            rate = sum(r["success"] for r in g) / len(g)
            body.append([fam, str(n), label, str(len({r["scenario"] for r in g})),
                         f"{_success(g)} ({rate:.0%})", _tob(g), _med_iqr(g)])  # fmt: skip
        auto = by_label.get("bayes-swarm α=auto")
        if auto:
            fields = {r["scenario"] for r in auto}
            rate = sum(r["success"] for r in auto) / len(auto)
            worse = []
            for label, g in by_label.items():
                same = [r for r in g if r["scenario"] in fields]
                if label != "bayes-swarm α=auto" and same:
                    other = sum(r["success"] for r in same) / len(same)
                    if other > rate:
                        worse.append(f"{label} {other:.0%}")
            good = rate >= AUTO_SUCCESS and not worse
            checks.append(
                f"- {fam}, {n} robots: auto {_success(auto)} ({rate:.0%})"
                + (f"; below: {', '.join(worse)}" if worse else "; no fixed α does better")
                + f" — {'yes' if good else '**no**'}"
            )
    lines += _table(
        ["family", "robots", "policy", "fields", "success", "time / bound",
         "completion time (s)"],
        body,
    )  # fmt: skip
    if checks:
        lines += [
            "",
            f"**Acceptance (issue 12): auto's success ≥ {AUTO_SUCCESS:.0%} and ≥ every fixed α's "
            "success over the same fields.**",
            "",
            *checks,
        ]
    return lines


def _settings_table(
    rows: Sequence[Row],
    head: list[str],
    setting: str,
    order: Callable[[tuple], Any] | None = None,
) -> list[str]:
    """``head`` (title and text), then success, time over bound and completion time per
    scenario family, swarm size, noise std and policy setting (column ``setting``)."""
    ok = [r for r in _ok(rows) if r.get("bound_s")]
    cells = _group(
        ok,
        lambda r: (family(r["scenario"]), r["robots"], r.get("noise_std") or 0.0,
                   _setting_label(r)),
    )  # fmt: skip
    body = []
    for fam, n, noise, label in sorted(cells, key=order):
        g = cells[(fam, n, noise, label)]
        body.append([fam, str(n), f"{noise:g}", label, _success(g), _tob(g), _med_iqr(g)])
    return head + _table(
        ["scenario", "robots", "noise std", setting, "success", "time / bound",
         "completion time (s)"],
        body,
    )  # fmt: skip


def _noise(rows: Sequence[Row]) -> list[str]:
    """Measurement noise as a study factor: success and time over bound per noise level."""
    head = [
        "## Measurement noise",
        "",
        "`field.noise_std` overridden per run (a sweep grid's `noise_std`); readings are the "
        "field plus Gaussian noise of that std (the source's amplitude is 1). Generated "
        "families pool their fields, the cases their seeds.",
        "",
    ]
    return _settings_table(
        rows, head, "policy", order=lambda k: (k[0], k[1], k[2], k[3] != "bayes-swarm α=auto", k[3])
    )


def _variants(rows: Sequence[Row]) -> list[str]:
    """Policy settings side by side (e.g. the GP noise floor ``noise_var_min``), paired seeds."""
    head = [
        "## The GP noise floor",
        "",
        "Bayes-Swarm's `noise_var_min`: the lower bound of the fitted noise variance σ_n² in "
        "normalised units. 1e-6 is the default; 1e-4 is MATLAB fitrgp's floor "
        "(σ_n ≥ 1e-2·std(y)), which the paper's equations follow. Same seeds and fields for "
        "both (paired).",
        "",
    ]
    return _settings_table(rows, head, "policy and setting")


SECTIONS = {
    "comparison": _comparison,
    "alpha": _alpha,
    "scalability": _scalability,
    "families": _families,
    "noise": _noise,
    "variants": _variants,
    "observability": _observability,
}
ORDER = ["comparison", "alpha", "scalability", "families", "noise", "variants", "observability"]
COMPLEMENTED = ("alpha", "scalability")
"""Studies whose sections also take the Bayes-Swarm rows of comparison sweeps that extend their
grids (same scenario and label at another swarm size or α)."""

DISCUSSION = """## Discussion: where our numbers differ from the paper's, and why

- **Cases 1 and 3 are reconstructions.** The paper's case figures are not in its text; our fields
  are consistent with its description and numbers (docs/scenarios.md), not copies. Compare ratios
  (speed-up against exhaustive search), not absolute seconds, for these two cases.
- **Alpha does not transfer between arena sizes.** The paper's Table uses alpha 0.4 everywhere,
  yet its own Study 1 finds that case 4 needs a small alpha. With our acquisition terms (h in
  metres, g normalised), alpha 0.4 on the 48 m arena of case 4 tends to trap the swarm on a local
  peak, and a fixed alpha sets a capture radius around x̄* that depends on the arena
  (docs/policies.md). The default is therefore the adaptive alpha (`auto`, issue 12), reported
  next to every fixed one; before it, case 4 ran at a tuned 0.1.
  The window of alphas that always find the source on case 4 (Study 1) is wider and higher than
  the paper's (α < 0.02 there): the two terms' relative scale is not the authors' (their code's
  h and g were not reproduced, see docs/policies.md), so only the shape of the trade-off is
  comparable: too little exploration traps the swarm on a local peak, none at all never homes in.
- **Study 2 at the paper's alpha 0.4 does not reproduce its trend.** The paper runs Study 2 at
  alpha 0.4, which its own Study 1 finds too high for case 4. On our case 4, alpha 0.4
  leaves the swarm on a local peak at every size from 10 robots up, so completion time stays at
  the limit instead of falling by 41 %; the knowledge gain per robot does fall steeply with swarm
  size, as in the paper (each robot's path overlaps more with its peers' pseudo-inputs). At the
  adaptive alpha (the default) and at 0.1 the swarm finds the source from 5 robots up (auto also
  with 2), and the changes from 2 to 100 robots have the paper's signs and sizes (trend table):
  completion time and decisions per robot fall steeply from 2 to 5 robots and slowly after, the
  paper's "saturation owing to the bounds on the arena", and the mapping error is not monotonic
  in swarm size, as the paper also notes. A large relative change at a fixed alpha can come from
  a censored median (a 2-robot median at the time limit makes the fall to 5 robots look steep).
  Case 4 has 10 seeds at every size (alpha 0.4: 3, and 10 at 5 robots). The `large` scenario
  (200 to 1000 robots, 3 seeds) finds the source at its straight-line bound at every size: the
  robots of the nearest depot drive straight to it, so those rows measure what scale costs
  (wall time), not search quality.
- **Exhaustive search depends on its layout.** Ours sweeps boustrophedon lanes spaced 2ε = 0.1 m
  in equal strips, one per robot (four quarters for four robots; five robots get five strips), so
  its completion time depends on where the source falls along the lanes of its strip, and it is
  the same for every seed. The paper's 22,174 s on cases 1 and 3 is far longer than a five-strip
  sweep needs to reach a source at (15, -18); the paper does not describe its layout beyond case
  4's quarters, so the speed-ups on cases 1 and 3 are not comparable to its ~90×. On case 2
  (2.4 m arena) every strip is only a few lanes wide and exhaustive search is quick; there the
  5× margin is tight in the paper too (225.3 / 42.5 = 5.3×).
- **Random and Lévy walks succeed more often than the paper's random walk** on the 48 m arenas
  when given 60,000 s: five robots taking 1 m steps (V·T) travel ~30 km in that time, and with a
  detection width of 2ε = 0.1 m that sweeps about 1.3 times the arena's area, so a source is
  likely to be crossed by chance. The paper does not specify its random walk beyond its time
  limits; a walk that turns more or steps less covers less.
- **PSO converges onto local peaks.** Our decentralised PSO follows the best observation it
  knows; with several peaks (case 4, and case 2's second peak) the swarm settles on the first
  good one, and its kicks (half a step) do not leave the basin. It is the strongest baseline on
  the unimodal cases 1 and 3 and the weakest on case 4, a known weakness of PSO-style source
  seeking that Bayes-Swarm's exploration term addresses.
- **Censoring.** A mission that does not find the source is counted at its time limit, so medians
  of a policy that often fails are lower bounds; success rates say how often that happened.
- **Baselines' time limits** are ours (see the Study 3 table), not the paper's per-case values;
  quick sweeps cap them lower to finish in minutes, which lowers baseline success rates.
"""


def _wall_rows(dirs: Sequence[Path], metas: list[dict[str, Any]], rows: list[list[Row]]) -> list:
    body = []
    for d, meta, rs in zip(dirs, metas, rows, strict=True):
        sessions = meta.get("sessions", [])
        wall = sum(s.get("wall_s") or 0.0 for s in sessions)
        # A session killed (not interrupted) never recorded its wall time: say so, never 0.
        unrecorded = any(s.get("wall_s") is None for s in sessions)
        wall_cell = ("—" if wall == 0 else f"≥ {wall:,.0f}") if unrecorded else f"{wall:,.0f}"
        jobs = sorted({s.get("jobs") for s in sessions if s.get("jobs") is not None})
        ok = [r for r in rs if r.get("status") == "ok"]
        mission_wall = sum(r["wall_time_s"] or 0.0 for r in ok)
        name = meta.get("name", d.name)
        study = meta.get("study")
        commands = [s["command"] for s in sessions if s.get("command")]
        if commands:
            cmd = f"`{commands[-1]}`"
        elif study and name.startswith(study):
            cmd = f"`swarm sweep --study {study}{' --quick' if name.endswith('-quick') else ''}`"
        else:
            cmd = f"`swarm sweep` ({d.name})"
        body.append(
            [
                name,
                cmd,
                f"{len(ok)} ok, {len(rs) - len(ok)} failed",
                ", ".join(map(str, jobs)) or "—",
                wall_cell,
                f"{mission_wall:,.0f}",
                _code(sessions),
            ]
        )
    return body


def _code(sessions: Sequence[dict[str, Any]]) -> str:
    """The commits the sessions ran (short), ``+`` for a dirty tree; — when not recorded."""
    seen: list[str] = []
    for sess in sessions:
        src = sess.get("source") or {}
        if src.get("commit"):
            tag = src["commit"][:10] + ("+" if src.get("dirty") else "")
            if tag not in seen:
                seen.append(tag)
    return ", ".join(f"`{t}`" for t in seen) or "—"


def build_report(dirs: Sequence[Path], figure_dir: Path, figure_prefix: str = "figures") -> str:
    """The markdown report of the sweeps in ``dirs``; figures are copied into ``figure_dir``.

    Args:
        dirs: sweep output directories (each with ``results.csv`` and ``sweep.json``).
        figure_dir: where to copy the figures (created).
        figure_prefix: how the report links to ``figure_dir`` (relative path).
    """
    from swarm.mission.result import package_version

    dirs = [Path(d) for d in dirs]
    figure_dir.mkdir(parents=True, exist_ok=True)
    metas = [read_meta(d) or {} for d in dirs]
    all_rows = [load_results(d) for d in dirs]
    lines = [
        "# Results",
        "",
        "Generated by `swarm report "
        + " ".join(d.name for d in dirs)
        + "` (do not edit by hand: the text lives in `swarm/analysis/report.py`). "
        f"Version {package_version()}, {datetime.now(UTC):%Y-%m-%d}, on a machine with "
        f"{os.cpu_count()} cores.",
        "",
        "## Sweeps and measured wall times",
        "",
    ]
    lines += _table(
        [
            "sweep",
            "command",
            "missions",
            "jobs",
            "sweep wall time (s)",
            "sum of mission walls (s)",
            "code",
        ],
        _wall_rows(dirs, metas, all_rows),
    )
    lines += [
        "",
        "Sweep wall time: all sessions of the sweep (`sweep.json`), start-up included; sum of "
        "mission walls: the missions' own `wall_time_s`, whose ratio to the sweep wall time shows "
        "the parallel speed-up.",
    ]
    for d, meta in zip(dirs, metas, strict=True):
        for sess in meta.get("sessions", []):
            if sess.get("note"):
                lines += ["", f"Note on {meta.get('name', d.name)}: {sess['note']}."]
    lines.append("")
    for study, rows in merged_studies(metas, all_rows).items():
        lines += SECTIONS[study](rows)
        lines.append("")
        failed = [r for r in rows if r.get("status") != "ok"]
        if failed:
            lines += [f"Failed rows, left out of the tables and figures ({len(failed)}):", ""]
            lines += [f"- `{r['run_key']}`: {r['error']}" for r in failed]
            lines.append("")
        with tempfile.TemporaryDirectory() as tmp:
            for f in DRAWERS[study](rows, Path(tmp)):
                target = figure_dir / f"{study}_{f.name}"
                shutil.copyfile(f, target)
                lines.append(f"![{target.stem}]({figure_prefix}/{target.name})")
        lines.append("")
    lines.append(DISCUSSION)
    return "\n".join(lines).rstrip() + "\n"


def merged_studies(metas: Sequence[dict[str, Any]], all_rows: Sequence[list[Row]]) -> dict:
    """``{study: rows}`` in :data:`ORDER`: the rows of every directory of a study, plus (for
    :data:`COMPLEMENTED` studies) the Bayes-Swarm rows of comparison directories that extend
    them — for Study 1 the same scenario, for Study 2 the same scenario and label — each run key
    once."""
    own: dict[str, list[Row]] = {}
    for meta, rows in zip(metas, all_rows, strict=True):
        for study in detect_studies(rows, meta):
            own.setdefault(study, []).extend(rows)
    out: dict[str, list[Row]] = {}
    for study in ORDER:
        rows = list(own.get(study, []))
        if not rows:
            continue
        if study in COMPLEMENTED:
            seen = {r["run_key"] for r in rows}
            mine = _ok(rows)
            scenarios = {r["scenario"] for r in mine}
            labels = {(r["scenario"], policy_label(r)) for r in mine}
            for r in _ok(own.get("comparison", [])):
                if r["policy"] != "bayes-swarm" or r["run_key"] in seen:
                    continue
                if (
                    (r["scenario"] in scenarios)
                    if study == "alpha"
                    else ((r["scenario"], policy_label(r)) in labels)
                ):
                    rows.append(r)
                    seen.add(r["run_key"])
        out[study] = rows
    return out


def write_report(dirs: Sequence[Path], output: Path) -> list[Path]:
    """Write the report to ``output`` and its figures to ``output.parent/figures/``.

    Returns:
        The files written (the report first).
    """
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    figure_dir = output.parent / "figures"
    text = build_report(dirs, figure_dir, "figures")
    output.write_text(text)
    return [output, *sorted(figure_dir.glob("*.png"))]
