"""The predefined studies: the paper's three (Ghassemi & Chowdhury, IDETC 2019) and four beyond.

Each study is a :class:`swarm.grid.Sweep` (``swarm sweep --study NAME [--quick]``); ``quick``
is the smallest useful version (few seeds, fewer grid points) that runs in minutes on 2 cores.
The report (``swarm report``) merges a comparison sweep's Bayes-Swarm rows into Study 1 and 2
where they extend those grids, so the full studies leave out what the comparison runs.

- ``comparison`` (Study 3, paper Table 3): all four cases, 5 robots, Bayes-Swarm at the adaptive
  alpha (the default) and at every alpha of :data:`FIXED_ALPHAS` (issue 12's acceptance), against
  every baseline: exhaustive search with lanes 2ε and ε apart (deterministic: one seed), random
  walk, Lévy walk and PSO (:data:`BASELINE_SEEDS`). Baselines get a longer time limit
  (:data:`BASELINE_T_MAX_S`), as the paper gives random walk and exhaustive search theirs.
- ``alpha`` (Study 1, paper Figs. 6-7): completion time and mapping error against alpha in
  [0, 1] and auto, several swarm sizes, on case 2; case 4 with 10 robots (its 5-robot column is
  the comparison's).
- ``scalability`` (Study 2, paper Fig. 8): case 4 at auto and at 0.1 (its best fixed alpha),
  swarm sizes 2 to 100 (5 from the comparison), at the paper's 0.4 up to 20; the ``large``
  scenario at 200, 500 and 1000 robots.
- ``families`` (issue 12): generated fields (``gen:small:K``, ``gen:large:K``, K = 0-19), 5
  robots, auto against the fixed alphas; 2 and 10 robots on the first five fields of each.
- ``noise`` (issue 12): measurement noise 0.01 and 0.05 on cases 2 and 4 and on generated fields.
- ``floor`` (issue 12): the GP noise floor ``noise_var_min`` 1e-6 (default) against 1e-4
  (MATLAB fitrgp's), paired seeds, case 4 at alpha 0.4 and auto, and generated large fields.
- ``observability`` (beyond the paper): case 4 at the default alpha, 5 robots, completion time
  and success against radio range and against message loss.
"""

from __future__ import annotations

from collections.abc import Callable

from swarm.sweep.grid import Sweep, SweepGrid

__all__ = [
    "BASELINES",
    "BASELINE_SEEDS",
    "BASELINE_T_MAX_S",
    "CASES",
    "FIXED_ALPHAS",
    "GENERATED_SEEDS",
    "SCALABILITY_LARGE_SEEDS",
    "STUDIES",
    "default_alpha",
    "study",
]

CASES = ("case1", "case2", "case3", "case4")
BASELINES = ("random-walk", "levy-walk", "exhaustive", "pso")
FIXED_ALPHAS = (0.02, 0.05, 0.1, 0.2, 0.4)
"""The fixed alphas the adaptive one is held against (issue 12)."""
BASELINE_SEEDS = "0-4"
"""Seeds of the stochastic baselines in the full comparison (a 60,000 s mission of one costs up
to minutes of wall time; exhaustive search is deterministic and runs one seed)."""
GENERATED_SEEDS = "0-19"
"""Field seeds of the ``families`` study: never used while developing the adaptive alpha (that
used 100-109, ``docs/studies/alpha-dev*.toml``)."""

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


def _seeds(quick: bool, full: int = 10, small: int = 3) -> str:
    return f"0-{(small if quick else full) - 1}"


def alpha_study(quick: bool = False) -> Sweep:
    """Study 1: alpha from 0 to 1 and auto on case 2 and case 4, several swarm sizes."""
    if quick:
        grids = [
            SweepGrid(scenarios=["case2"], alphas="0:1:0.2,auto", robots=[2, 5], seeds="0-2"),
            SweepGrid(scenarios=["case4"], alphas="0,0.05,0.1,0.4,1,auto", robots=[5], seeds="0-1"),
        ]
    else:
        grids = [
            SweepGrid(
                scenarios=["case2"], alphas="0:1:0.1,auto", robots=[1, 2, 4, 6, 10], seeds="0-9"
            ),
            SweepGrid(
                scenarios=["case4"],
                alphas=[0.0, *FIXED_ALPHAS, 1.0, "auto"],
                robots=[10],
                seeds="0-4",
            ),
        ]
    return Sweep(name="alpha" + ("-quick" if quick else ""), study="alpha", grids=grids)


SCALABILITY_LARGE_SEEDS = 3
"""Seeds per swarm size on the ``large`` scenario (200, 500 and 1000 robots) in the full Study 2
(case 4 has 10 at every size up to 100). A 1000-robot mission costs tens of minutes of wall
time on a 2-core machine; the paper shows one run per size."""


def scalability_study(quick: bool = False) -> Sweep:
    """Study 2: case 4 at auto, at 0.1 (its best fixed alpha) and at the paper's 0.4."""
    if quick:
        grids = [
            SweepGrid(
                scenarios=["case4"], alphas=["auto", 0.1, 0.4], robots=[2, 5, 10], seeds="0-2"
            )
        ]
    else:
        # 5 robots: the comparison's rows (the report merges them in)
        grids = [
            SweepGrid(
                scenarios=["case4"],
                alphas=["auto", 0.1],
                robots=[2, 10, 20, 30, 50, 100],
                seeds="0-9",
            ),
            SweepGrid(scenarios=["case4"], alphas=[0.4], robots=[2, 10, 20], seeds="0-2"),
            SweepGrid(
                scenarios=["large"],
                alphas=["auto"],
                robots=[200, 500, 1000],
                seeds=f"0-{SCALABILITY_LARGE_SEEDS - 1}",
            ),
        ]
    return Sweep(name="scalability" + ("-quick" if quick else ""), study="scalability", grids=grids)


def comparison_study(quick: bool = False) -> Sweep:
    """Study 3: Bayes-Swarm (alpha 0.4 and default) against every baseline, 5 robots, 4 cases."""
    t_max = BASELINE_T_MAX_QUICK_S if quick else BASELINE_T_MAX_S
    seeds = _seeds(quick)
    alphas = ["auto", 0.1, 0.4] if quick else ["auto", *FIXED_ALPHAS]
    grids = [
        SweepGrid(scenarios=list(CASES), policies=["bayes-swarm"], alphas=alphas, robots=[5],
                  seeds=seeds)
    ]  # fmt: skip
    # Exhaustive search is deterministic (one seed) and the yardstick of the speed-up, so even
    # the quick version gives it the full time limit, with lanes 2ε (its default) and ε apart;
    # the other baselines are capped in the quick version.
    capped = [p for p in BASELINES if p != "exhaustive"]
    base_seeds = "0-1" if quick else BASELINE_SEEDS
    for case in CASES:
        grids.append(SweepGrid(scenarios=[case], policies=capped, robots=[5], seeds=base_seeds,
                               t_max_s=t_max[case]))  # fmt: skip
        for params in ({}, {"lane_spacing_m": 0.05}):
            limit = BASELINE_T_MAX_S[case] * (2.0 if params else 1.0)
            grids.append(SweepGrid(scenarios=[case], policies=["exhaustive"], robots=[5],
                                   seeds=[0], t_max_s=limit, params=params))  # fmt: skip
    return Sweep(name="comparison" + ("-quick" if quick else ""), study="comparison", grids=grids)


def families_study(quick: bool = False) -> Sweep:
    """Generated fields: auto against the fixed alphas, 5 robots; 2 and 10 on a subset."""
    seeds = range(3) if quick else range(20)
    small = [f"gen:small:{k}" for k in seeds]
    large = [f"gen:large:{k}" for k in seeds]
    alphas = ["auto", 0.02, 0.4] if quick else ["auto", *FIXED_ALPHAS]
    grids = [SweepGrid(scenarios=small + large, alphas=alphas, robots=[5], seeds=[0])]
    if not quick:
        subset = small[:5] + large[:5]
        grids.append(SweepGrid(scenarios=subset, alphas=alphas, robots=[2, 10], seeds=[0]))
    return Sweep(name="families" + ("-quick" if quick else ""), study="families", grids=grids)


def noise_study(quick: bool = False) -> Sweep:
    """Measurement noise 0.01 and 0.05 on cases 2 and 4 and on generated fields."""
    seeds = "0-1" if quick else "0-4"
    fields = [f"gen:{f}:{k}" for f in ("small", "large") for k in range(2 if quick else 5)]
    grids = [
        SweepGrid(scenarios=["case2"], alphas=["auto", 0.4], noise_std=[0.01, 0.05], seeds=seeds),
        SweepGrid(scenarios=["case4"], alphas=["auto", 0.1], noise_std=[0.01, 0.05], seeds=seeds),
        SweepGrid(scenarios=fields, alphas=["auto", 0.02], noise_std=[0.05], seeds=[0]),
    ]
    return Sweep(name="noise" + ("-quick" if quick else ""), study="noise", grids=grids)


def floor_study(quick: bool = False) -> Sweep:
    """The GP noise floor: noise_var_min 1e-6 (default) against 1e-4 (fitrgp's), paired."""
    seeds = "0-1" if quick else "0-9"
    fields = [f"gen:large:{k}" for k in range(2 if quick else 10)]
    grids = []
    for floor in (1e-6, 1e-4):
        params = {"noise_var_min": floor}
        grids += [
            SweepGrid(scenarios=["case4"], alphas=[0.4, "auto"], seeds=seeds, params=params),
            SweepGrid(scenarios=fields, alphas=["auto"], seeds=[0], params=params),
        ]
    return Sweep(name="floor" + ("-quick" if quick else ""), study="variants", grids=grids)


def observability_study(quick: bool = False) -> Sweep:
    """Beyond the paper: case 4, completion time and success against radio range and loss."""
    ranges = "range=2,5,20,none" if quick else "range=1,2,5,10,20,50,none"
    losses = "loss=0,0.3,0.7" if quick else "loss=0,0.1,0.3,0.5,0.7,0.9"
    seeds = "0-1" if quick else "0-4"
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
    "families": families_study,
    "noise": noise_study,
    "floor": floor_study,
    "observability": observability_study,
}


def study(name: str, quick: bool = False) -> Sweep:
    """The sweep of a predefined study (see the module docstring).

    Raises:
        KeyError: unknown study name (the CLI checks names first).
    """
    return STUDIES[name](quick)
