"""The predefined studies: the paper's three (Ghassemi & Chowdhury, IDETC 2019) and one beyond.

Each study is a :class:`swarm.grid.Sweep` (``swarm sweep --study NAME [--quick]``); ``quick``
is the smallest useful version (few seeds, fewer grid points) that runs in minutes on 2 cores.

- ``alpha`` (Study 1, paper Figs. 6-7): completion time and mapping error against alpha in
  [0, 1], several swarm sizes, on case 2 and case 4 (case 4 also on a fine grid near 0, where the
  paper finds its best values).
- ``scalability`` (Study 2, paper Fig. 8): case 4, alpha 0.4 as in the paper (and the scenario's
  default alpha 0.1, see docs/results.md), swarm sizes 2 to 100 (10 seeds up to 20 robots,
  :data:`SCALABILITY_LARGE_SEEDS` from 30 up).
- ``comparison`` (Study 3, paper Table 3): all four cases, 5 robots, Bayes-Swarm at alpha 0.4 and
  at the scenario's default alpha against every baseline. Baselines get a longer time limit
  (:data:`BASELINE_T_MAX_S`), as the paper gives random walk and exhaustive search theirs.
- ``observability`` (beyond the paper): case 4 at its default alpha, 5 robots, completion time
  and success against radio range and against message loss.
"""

from __future__ import annotations

from collections.abc import Callable

from swarm.sweep.grid import Sweep, SweepGrid

__all__ = [
    "BASELINES",
    "BASELINE_T_MAX_S",
    "CASES",
    "SCALABILITY_LARGE_SEEDS",
    "STUDIES",
    "default_alpha",
    "study",
]

CASES = ("case1", "case2", "case3", "case4")
BASELINES = ("random-walk", "levy-walk", "exhaustive", "pso")

BASELINE_T_MAX_S = {"case1": 60_000.0, "case2": 5_000.0, "case3": 60_000.0, "case4": 60_000.0}
"""Time limits of the baselines in Study 3. The paper (Table 2) gives random walk 4,000 /
50,000 / 60,000 / 60,000 s; exhaustive search needs up to ~47,000 s to sweep a 48 m arena in five
strips with lanes 0.1 m apart, so the large arenas get 60,000 s."""
BASELINE_T_MAX_QUICK_S = {"case1": 6_000.0, "case2": 1_000.0, "case3": 6_000.0, "case4": 6_000.0}
"""The quick comparison caps random walk, Levy walk and PSO at 6,000 s on the large arenas (at
the full limit one such mission costs minutes of wall time); a baseline not done by then counts as
not found. Exhaustive search keeps its full limit (it is the yardstick of the speed-up)."""


def default_alpha(scenario: str) -> float | str | None:
    """The alpha a scenario runs with when none is given (its ``[policy.params]`` alpha, else
    the policy's default): a number or ``"auto"``; None if its policy takes no alpha."""
    from scenarios import load_scenario
    from swarm.mission.spec import policy_param

    value = policy_param(load_scenario(scenario), "alpha")
    if isinstance(value, str):
        return value
    return float(value) if isinstance(value, int | float) else None


def _alphas(case: str) -> list[float]:
    return sorted({0.4, default_alpha(case) or 0.4})


def _seeds(quick: bool, full: int = 10, small: int = 3) -> str:
    return f"0-{(small if quick else full) - 1}"


def alpha_study(quick: bool = False) -> Sweep:
    """Study 1: alpha from 0 to 1 on case 2 and case 4, several swarm sizes."""
    if quick:
        grids = [
            SweepGrid(scenarios=["case2"], alphas="0:1:0.2", robots=[2, 5], seeds="0-2"),
            SweepGrid(
                scenarios=["case4"], alphas=[0.0, 0.05, 0.1, 0.4, 1.0], robots=[5], seeds="0-1"
            ),
        ]
    else:
        grids = [
            SweepGrid(scenarios=["case2"], alphas="0:1:0.1", robots=[1, 2, 4, 6, 10], seeds="0-9"),
            SweepGrid(
                scenarios=["case4"],
                alphas="0:0.1:0.02,0.2:1:0.1",
                robots=[5, 10],
                seeds="0-9",
            ),
        ]
    return Sweep(name="alpha" + ("-quick" if quick else ""), study="alpha", grids=grids)


SCALABILITY_LARGE_SEEDS = 3
"""Seeds per swarm size from 30 robots up in the full Study 2 (10 below; sizes 30, 50, 100). A
100-robot mission costs minutes of wall time on one core (decisions grow with the peers'
pseudo-inputs), so ten seeds of each large swarm would take hours on 2 cores; the paper shows one
run per size."""


def scalability_study(quick: bool = False) -> Sweep:
    """Study 2: case 4, alpha 0.4 (the paper's) and the default 0.1, 2 to 100 robots."""
    alphas: list[float | None] = [0.4, None]
    if quick:
        grids = [SweepGrid(scenarios=["case4"], alphas=alphas, robots=[2, 5, 10, 20], seeds="0-2")]
    else:
        grids = [
            SweepGrid(scenarios=["case4"], alphas=alphas, robots=[2, 5, 10, 20], seeds="0-9"),
            SweepGrid(
                scenarios=["case4"],
                alphas=alphas,
                robots=[30, 50, 100],
                seeds=f"0-{SCALABILITY_LARGE_SEEDS - 1}",
            ),
        ]
    return Sweep(name="scalability" + ("-quick" if quick else ""), study="scalability", grids=grids)


def comparison_study(quick: bool = False) -> Sweep:
    """Study 3: Bayes-Swarm (alpha 0.4 and default) against every baseline, 5 robots, 4 cases."""
    t_max = BASELINE_T_MAX_QUICK_S if quick else BASELINE_T_MAX_S
    seeds = _seeds(quick)
    # Alpha 0.4 and the scenario's default, resolved here so that cases 1-3 (default 0.4) do not
    # run every Bayes-Swarm mission twice.
    grids = [
        SweepGrid(scenarios=[case], policies=["bayes-swarm"], alphas=_alphas(case), robots=[5],
                  seeds=seeds)
        for case in CASES
    ]  # fmt: skip
    # Exhaustive search is deterministic and the yardstick of the speed-up, so even the quick
    # version gives it the full time limit; the other baselines are capped in the quick version.
    capped = [p for p in BASELINES if p != "exhaustive"]
    for case in CASES:
        grids.append(SweepGrid(scenarios=[case], policies=capped, robots=[5], seeds=seeds,
                               t_max_s=t_max[case]))  # fmt: skip
        grids.append(SweepGrid(scenarios=[case], policies=["exhaustive"], robots=[5], seeds=seeds,
                               t_max_s=BASELINE_T_MAX_S[case]))  # fmt: skip
    return Sweep(name="comparison" + ("-quick" if quick else ""), study="comparison", grids=grids)


def observability_study(quick: bool = False) -> Sweep:
    """Beyond the paper: case 4, completion time and success against radio range and loss."""
    ranges = "range=2,5,20,none" if quick else "range=1,2,5,10,20,50,none"
    losses = "loss=0,0.3,0.7" if quick else "loss=0,0.1,0.3,0.5,0.7,0.9"
    seeds = "0-1" if quick else "0-9"
    grids = [
        SweepGrid(scenarios=["case4"], robots=[5], seeds=seeds, fault_grid=[ranges]),
        SweepGrid(scenarios=["case4"], robots=[5], seeds=seeds, fault_grid=[losses]),
    ]
    return Sweep(
        name="observability" + ("-quick" if quick else ""), study="observability", grids=grids
    )


STUDIES: dict[str, Callable[[bool], Sweep]] = {
    "alpha": alpha_study,
    "scalability": scalability_study,
    "comparison": comparison_study,
    "observability": observability_study,
}


def study(name: str, quick: bool = False) -> Sweep:
    """The sweep of a predefined study (see the module docstring).

    Raises:
        KeyError: unknown study name (the CLI checks names first).
    """
    return STUDIES[name](quick)
