"""Generated fields: one source and several decoys, so that studies vary the field, not the seed.

On the built-in, noise-free cases a seed only rotates Bayes-Swarm's candidate fan, so ten seeds
measure one field ten times. :func:`generate` draws whole scenarios instead, in the paper's style
(a Gaussian-mixture signal, 5 robots, V = 0.1 m/s, 1 Hz, ε = 5 cm, horizons 4 s then 10 s)::

    from scenarios.generate import generate
    scenario = generate("large", seed=7)            # also: load_scenario("gen:large:7")

A family fixes the arena's side L (``small`` 2.4 m like case 2, ``medium`` 12 m, ``large`` 48 m
like cases 1, 3, 4); ``arena=`` rescales a family's layout to another side (every length is
drawn in units of L). The arena is ``[-L/2, L/2]²``. Each draw, from
``keyed_rng(seed, "scenario-generate", family, attempt)``:

- **start**: the centre (spread 360°) or the lower-left corner (spread 90°, Alg. 1's fan into
  the arena), with equal odds;
- **source**: amplitude 1, σ ∈ U[0.10, 0.25]·L, centre uniform at least 0.05·L inside the walls
  and at a distance from the start in [0.4·L, 0.9·L];
- **decoys**: 2-5 (uniform), amplitude ∈ U[0.3, 0.7], σ ∈ U[0.05, 0.12]·L. The first is a
  *path decoy*: at a fraction U[0.25, 0.6] of the way from the start to the source, offset
  sideways by U[-0.12, 0.12]·L — within the capture radius of a fixed α (about 0.06-0.23·L at
  α 0.02-0.4, see ``agents/brain/alpha.py``) of the straight way to the source, so a swarm that
  exploits too early is drawn onto it. The others are uniform in the arena (0.05·L margin);
- **rules** (else the draw is rejected and the next ``attempt`` drawn): every peak centre at
  least 0.15·L from every other; the field's global maximum within 0.25·σ of the source centre
  and at least 1.2 × every other local maximum; every decoy a strict local maximum of the field
  within 0.5·σ_decoy of its centre (so each is a trap the GP can mistake for the source);
- **time limit**: t_max = :data:`T_MAX_FACTOR` × the straight-line bound
  ((|source - start| - ε)/V, the physical limit), rounded up to 10 s.

Pure and deterministic: same (family, seed, arena) → the same scenario, in any process.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import minimize

from scenarios.fields import GaussianMixtureField
from scenarios.schema import Scenario, validate_scenario
from transport.rng import keyed_rng

__all__ = [
    "FAMILIES",
    "GENERATED_PREFIX",
    "MAX_ATTEMPTS",
    "T_MAX_FACTOR",
    "Family",
    "generate",
    "generated_name",
    "parse_generated_name",
]

GENERATED_PREFIX = "gen:"
"""Scenario names ``gen:FAMILY:SEED`` or ``gen:FAMILY:SEED:ARENA`` load generated fields."""
T_MAX_FACTOR = 3.0
"""t_max over the straight-line bound (case 4: 700 s over 283 s = 2.5; case 2: 100 / 29 = 3.4)."""
MAX_ATTEMPTS = 500
"""Draws tried before giving up (the rules reject roughly one draw in three to ten)."""
SPEED_MPS = 0.1
EPSILON_M = 0.05


@dataclass(frozen=True)
class Family:
    """A family of generated fields.

    Attributes:
        name: its name (``gen:NAME:SEED``).
        arena_m: the arena's side L in metres.
        description: one line.
    """

    name: str
    arena_m: float
    description: str


FAMILIES: dict[str, Family] = {
    f.name: f
    for f in (
        Family("small", 2.4, "2.4 m arena (case 2's size)"),
        Family("medium", 12.0, "12 m arena"),
        Family("large", 48.0, "48 m arena (cases 1, 3, 4's size)"),
    )
}
"""The families, by name."""


def generated_name(family: str, seed: int, arena_m: float | None = None) -> str:
    """The scenario name of a generated field: ``gen-large-7`` (``gen-large-7-a96`` with an
    arena other than the family's)."""
    base = f"gen-{family}-{seed}"
    if arena_m is None or arena_m == FAMILIES[family].arena_m:
        return base
    return f"{base}-a{arena_m:g}"


def parse_generated_name(name: str) -> tuple[str, int, float | None]:
    """``gen:large:7`` -> ("large", 7, None); ``gen:small:3:12`` -> ("small", 3, 12.0).

    Raises:
        ValueError: not of that form, an unknown family, a negative seed or a bad arena.
    """
    parts = name.split(":")
    if parts[0] + ":" != GENERATED_PREFIX or len(parts) not in (3, 4):
        raise ValueError(f"a generated scenario is gen:FAMILY:SEED[:ARENA] (got {name!r})")
    family = parts[1]
    if family not in FAMILIES:
        raise ValueError(
            f"unknown family {family!r} in {name!r} (known: {', '.join(sorted(FAMILIES))})"
        )
    try:
        seed = int(parts[2])
    except ValueError:
        raise ValueError(
            f"the seed must be an integer >= 0 (got {parts[2]!r} in {name!r})"
        ) from None
    if seed < 0:
        raise ValueError(f"the seed must be an integer >= 0 (got {seed} in {name!r})")
    arena = None
    if len(parts) == 4:
        try:
            arena = float(parts[3])
        except ValueError:
            arena = math.nan
        if not (math.isfinite(arena) and arena > 0):
            raise ValueError(f"the arena must be a side in metres > 0 (got {parts[3]!r})")
    return family, seed, arena


def generate(family: str, seed: int, arena_m: float | None = None) -> Scenario:
    """Draw the generated scenario (family, seed), optionally rescaled to an arena of side
    ``arena_m`` (see the module docstring for the distributions and the rules).

    Args:
        family: a name of :data:`FAMILIES`.
        seed: >= 0; it keys the draw (and becomes the scenario's mission seed).
        arena_m: the arena's side in metres (default the family's).

    Returns:
        A validated scenario named :func:`generated_name`, policy Bayes-Swarm with no
        parameters (so the policy's defaults apply).

    Raises:
        ValueError: unknown family, negative seed, bad arena, or no draw passed the rules in
            :data:`MAX_ATTEMPTS` attempts.
    """
    if family not in FAMILIES:
        raise ValueError(f"unknown family {family!r} (known: {', '.join(sorted(FAMILIES))})")
    if not (isinstance(seed, int) and not isinstance(seed, bool) and 0 <= seed < 2**63):
        raise ValueError(f"'seed' must be an integer in [0, 2**63) (got {seed!r})")
    L = FAMILIES[family].arena_m if arena_m is None else float(arena_m)
    if not (math.isfinite(L) and L > 0):
        raise ValueError(f"'arena' must be a side in metres > 0 (got {arena_m!r})")
    for attempt in range(MAX_ATTEMPTS):
        draw = _draw(keyed_rng(seed, "scenario-generate", family, attempt))
        top = _global_max_if_acceptable(draw)
        if top is not None:
            return _scenario(draw, top, family, seed, L, arena_m)
    raise ValueError(f"no field of family {family!r}, seed {seed} passed the rules")


# -- one draw, in units of the arena side (arena [-0.5, 0.5]²) ---------------------------------

_MARGIN = 0.05
_MIN_SEPARATION = 0.15


@dataclass(frozen=True)
class _Draw:
    corner: bool
    start: np.ndarray
    peaks: list[tuple[np.ndarray, float, float]]  # (centre, amplitude, sigma); source first


def _uniform_inside(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(-0.5 + _MARGIN, 0.5 - _MARGIN, 2)


def _draw(rng: np.random.Generator) -> _Draw:
    corner = bool(rng.random() < 0.5)
    start = np.array([-0.5, -0.5]) if corner else np.zeros(2)
    sigma = float(rng.uniform(0.10, 0.25))
    src = _uniform_inside(rng)
    peaks = [(src, 1.0, sigma)]
    n_decoys = int(rng.integers(2, 6))
    for i in range(n_decoys):
        amp = float(rng.uniform(0.3, 0.7))
        sd = float(rng.uniform(0.05, 0.12))
        if i == 0:  # the path decoy: between the start and the source, near the straight way
            u = float(rng.uniform(0.25, 0.6))
            d = src - start
            normal = np.array([-d[1], d[0]]) / max(float(np.hypot(*d)), 1e-12)
            c = start + u * d + float(rng.uniform(-0.12, 0.12)) * normal
        else:
            c = _uniform_inside(rng)
        peaks.append((c, amp, sd))
    return _Draw(corner, start, peaks)


def _ascend(field: GaussianMixtureField, x0: np.ndarray) -> tuple[np.ndarray, float]:
    """Local maximum of the field reached from ``x0`` by L-BFGS-B in the unit arena."""
    res = minimize(
        lambda x: (-float(field.value(x)), -field.gradient(x)),
        x0,
        jac=True,
        method="L-BFGS-B",
        bounds=[(-0.5, 0.5), (-0.5, 0.5)],
        options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 500},
    )
    return np.asarray(res.x, dtype=float), -float(res.fun)


def _global_max_if_acceptable(draw: _Draw) -> np.ndarray | None:
    """The field's global maximum (unit arena) if the draw passes the rules of the module
    docstring, else None. Maxima by ascent from every peak centre and from the nodes of a
    21 x 21 grid that are no lower than their neighbours."""
    src, _, sigma = draw.peaks[0]
    dist = float(np.hypot(*(src - draw.start)))
    if not 0.4 <= dist <= 0.9:
        return None
    centres = np.array([c for c, _, _ in draw.peaks])
    if (np.abs(centres) > 0.5 - _MARGIN).any():
        return None
    gaps = np.hypot(*(centres[:, None, :] - centres[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(gaps, np.inf)
    if gaps.min() < _MIN_SEPARATION:
        return None
    field = GaussianMixtureField(draw.peaks, [[-0.5, 0.5], [-0.5, 0.5]])
    at_centres = [_ascend(field, c) for c in centres]
    grid = field.grid(21)
    v = np.pad(grid.values, 1, constant_values=-np.inf)
    core = v[1:-1, 1:-1]
    bumps = np.ones_like(core, dtype=bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dx or dy:
                bumps &= core >= v[1 + dy : v.shape[0] - 1 + dy, 1 + dx : v.shape[1] - 1 + dx]
    maxima = at_centres + [_ascend(field, p) for p in grid.points[bumps.ravel()]]
    top, top_v = max(maxima, key=lambda m: m[1])
    if float(np.hypot(*(top - src))) > 0.25 * sigma:
        return None
    others = [val for loc, val in maxima if float(np.hypot(*(loc - top))) > 0.05 * sigma]
    if others and top_v < 1.2 * max(others):
        return None
    for (loc, _), (c, _, sd) in zip(at_centres[1:], draw.peaks[1:], strict=True):
        interior = bool((np.abs(loc) < 0.5 - 1e-9).all())
        if not interior or float(np.hypot(*(loc - c))) > 0.5 * sd:
            return None  # the decoy is swallowed by a neighbour's slope: no trap
        if np.any(np.linalg.eigvalsh(field.hessian(loc)) >= 0.0):
            return None
    return top


def _scenario(
    draw: _Draw, top: np.ndarray, family: str, seed: int, L: float, arena_m: float | None
) -> Scenario:
    half = L / 2.0
    src = top * L  # the global source, a little off the source peak's centre where peaks overlap
    start = draw.start * L
    bound = max(float(np.hypot(*(src - start))) - EPSILON_M, 0.0) / SPEED_MPS
    t_max = 10.0 * math.ceil(T_MAX_FACTOR * bound / 10.0)
    n_decoys = len(draw.peaks) - 1
    where = "corner" if draw.corner else "centre"
    data: dict[str, Any] = {
        "name": generated_name(family, seed, arena_m),
        "description": (
            f"generated: family {family}, seed {seed}, {L:g} m arena, one source and "
            f"{n_decoys} decoys, start at the {where}"
        ),
        "seed": seed,
        "arena": {"bounds": [[-half, half], [-half, half]]},
        "field": {
            "noise_std": 0.0,
            "peaks": [
                {"center": [float(c[0] * L), float(c[1] * L)], "amplitude": a, "sigma": s * L}
                for c, a, s in draw.peaks
            ],
        },
        "robots": {
            "count": 5,
            "start": [float(start[0]), float(start[1])],
            "speed": SPEED_MPS,
            "sample_rate": 1.0,
            "spread_deg": 90.0 if draw.corner else 360.0,
        },
        "mission": {
            "epsilon": EPSILON_M,
            "t_max": t_max,
            "first_horizon": 4.0,
            "horizon": 10.0,
        },
        "policy": {"name": "bayes-swarm"},
    }
    return validate_scenario(data, source=f"gen:{family}:{seed}")
