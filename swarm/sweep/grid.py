"""Sweep grids and their pure expansion into run specs.

A :class:`Sweep` is a union of :class:`SweepGrid` s; each grid is a Cartesian product of
scenarios x policies x alphas x robots x fault settings x seeds. :func:`expand` turns a sweep into
the ordered list of :class:`RunSpec` s to run, each with a stable ``run_key`` (built from its
parameters only, so an interrupted sweep knows what is left) and its seed. Nothing here runs a
mission, imports asyncio or Zenoh, or reads a clock: same sweep, same list.

Ranges on the command line and in sweep files:

- floats: ``0:1:0.1`` (start:stop:step, stop included, values rounded to 10 decimals so that
  ``0.30000000000000004`` never appears), lists ``0,0.02,0.1`` and mixtures ``0:0.1:0.02,0.4``;
- alphas also take ``auto`` (Bayes-Swarm's adaptive α) and ``default`` (the scenario's):
  ``auto,0.02,0.1``;
- integers: ``0-9``, ``2,5,10``, ``0-4,10``, ``2:10:2``.
"""

from __future__ import annotations

import itertools
import math
import re
import tomllib
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from swarm.errors import SweepError

__all__ = [
    "RunSpec",
    "Sweep",
    "SweepError",
    "SweepGrid",
    "expand",
    "expand_fault_grid",
    "load_sweep_file",
    "parse_alpha_list",
    "parse_float_range",
    "parse_int_range",
    "run_key",
]

ROUND_DIGITS = 10
"""Range values are rounded to this many decimals (``0:1:0.1`` gives exactly 0.3)."""
MAX_RANGE = 100_000
"""Refuse ranges longer than this (a typo such as ``0:1:0.00001`` is not a sweep)."""


ParamValue = bool | int | float | str
Alpha = float | str | None
"""An alpha of a grid: a number in [0, 1], ``"auto"`` (the adaptive α), or None (the
scenario's own)."""
AUTO = "auto"


# -- ranges ----------------------------------------------------------------------------------


def _num(text: str, what: str, whole: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise SweepError(f"{what}: {text!r} is not a number (in {whole!r})") from None
    if not math.isfinite(v):
        raise SweepError(f"{what}: {text!r} must be finite (in {whole!r})")
    return v


def parse_float_range(text: str, what: str = "range") -> list[float]:
    """Parse ``0:1:0.1``, ``0,0.5,1`` or a mixture into a list of floats (stop included).

    Args:
        text: the range text.
        what: the parameter's name, for error messages (e.g. ``"--alpha"``).

    Returns:
        The values in the given order, duplicates removed, each rounded to 10 decimals.

    Raises:
        SweepError: empty, not a number, a step <= 0, stop < start, or too many values.
    """
    out: list[float] = []
    parts = [p.strip() for p in str(text).split(",")]
    if not any(parts):
        raise SweepError(f"{what}: empty range (expected e.g. 0:1:0.1 or 0,0.5,1)")
    for part in parts:
        if not part:
            raise SweepError(f"{what}: empty item in {text!r}")
        fields = part.split(":")
        if len(fields) == 1:
            out.append(round(_num(fields[0], what, text), ROUND_DIGITS))
            continue
        if len(fields) != 3:
            raise SweepError(f"{what}: {part!r} must be START:STOP:STEP like 0:1:0.1")
        a, b, step = (_num(f, what, text) for f in fields)
        if step <= 0:
            raise SweepError(f"{what}: step must be > 0 in {part!r} (got {step:g})")
        if b < a:
            raise SweepError(f"{what}: stop must be >= start in {part!r}")
        # Count steps with a relative tolerance so that 0:1:0.1 includes 1.0.
        steps = (b - a) / step * (1 + 1e-12) + 1e-9
        if not math.isfinite(steps) or steps >= MAX_RANGE:
            raise SweepError(f"{what}: {part!r} has more than {MAX_RANGE} values")
        n = math.floor(steps) + 1
        if n > MAX_RANGE:
            raise SweepError(f"{what}: {part!r} has {n} values (more than {MAX_RANGE})")
        out.extend(round(a + i * step, ROUND_DIGITS) for i in range(n))
    return [v + 0.0 for v in dict.fromkeys(out)]  # + 0.0: -0.0 -> 0.0


def parse_int_range(text: str, what: str = "range", minimum: int = 0) -> list[int]:
    """Parse ``0-9``, ``2,5,10``, ``0-4,10`` or ``2:10:2`` into a list of ints (ends included).

    Raises:
        SweepError: not an integer, a reversed range, a value below ``minimum``.
    """
    out: list[int] = []
    parts = [p.strip() for p in str(text).split(",")]
    expected = "integers like 0-9, 2,5,10 or 2:10:2"
    for part in parts:
        m = re.fullmatch(r"(\d+)\s*-\s*(\d+)|(\d+):(\d+):(\d+)|(-?\d+)", part)
        if m is None:
            raise SweepError(f"{what} must be {expected} (got {text!r})")
        if m[1] is not None:
            a, b, step = int(m[1]), int(m[2]), 1
        elif m[3] is not None:
            a, b, step = int(m[3]), int(m[4]), int(m[5])
        else:
            a = b = int(m[6])
            step = 1
        if step <= 0 or b < a:
            raise SweepError(f"{what}: {part!r} is empty (stop < start or step <= 0)")
        values = range(a, b + 1, step)  # not a list yet: 0-10**12 must fail here, not in memory
        if len(out) + len(values) > MAX_RANGE:
            raise SweepError(f"{what}: {text!r} has more than {MAX_RANGE} values")
        bad = [v for v in values if v < minimum]
        if bad:
            raise SweepError(f"{what} must be >= {minimum} (got {bad[0]} in {text!r})")
        out.extend(values)
    return list(dict.fromkeys(out))


def parse_alpha_list(text: str, what: str = "--alpha") -> list[Alpha]:
    """``auto,0:0.2:0.1,default`` -> ["auto", 0.0, 0.1, 0.2, None]: float ranges, ``auto`` (the
    adaptive α) and ``default`` (the scenario's own), in the given order, duplicates removed.

    Raises:
        SweepError: as :func:`parse_float_range` for the numeric items.
    """
    out: list[Alpha] = []
    for part in str(text).split(","):
        item = part.strip()
        if item == "default":
            out.append(None)
        elif item == AUTO:
            out.append(AUTO)
        else:
            out.extend(parse_float_range(item, what))
    return list(dict.fromkeys(out))


def expand_fault_grid(items: Sequence[str]) -> list[list[str]]:
    """``["loss=0,0.1", "range=5,10"]`` -> the product of settings, each a list of KEY=VALUE.

    Numeric values may be ranges (``loss=0:0.5:0.1``); other values are taken as they are, split
    on commas (``jitter_dist=normal,uniform``). A key that takes commas itself (``burst``) cannot
    be swept this way: give each setting with ``--fault`` in a sweep file's ``faults`` instead.

    Raises:
        SweepError: an item without ``=``, or a key with no values.
    """
    axes: list[list[str]] = []
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key or not text.strip():
            raise SweepError(f"--fault-grid must be KEY=V1,V2,... (got {item!r})")
        if key == "burst":
            raise SweepError(
                "--fault-grid cannot sweep 'burst' (its value has commas); list each setting "
                "under 'faults' in a sweep file instead"
            )
        values: list[str] = []
        for part in text.split(","):
            part = part.strip()
            try:
                nums = parse_float_range(part, f"--fault-grid {key}")
                values.extend(_fmt(v) for v in nums)
            except SweepError:
                if ":" in part and key in ("loss", "latency", "jitter", "range"):
                    raise
                values.append(part)
        axes.append([f"{key}={v}" for v in dict.fromkeys(values)])
    return [list(combo) for combo in itertools.product(*axes)]


def _fmt(x: float) -> str:
    """Shortest faithful text of a rounded range value (``0.1``, ``2``, ``1e-05``)."""
    return f"{x:.{ROUND_DIGITS}g}"


# -- grids -----------------------------------------------------------------------------------


def _as_list(v: Any) -> Any:
    return v if isinstance(v, list | tuple) else [v]


class SweepGrid(BaseModel):
    """One Cartesian product of mission parameters.

    ``None`` in ``alphas`` or ``robots`` means the scenario's own default, ``"auto"`` in
    ``alphas`` the adaptive α; ``noise_std`` lists measurement-noise levels (``field.noise_std``
    overrides; ``None``: the scenario's); ``faults`` lists
    fault settings (each a list of ``KEY=VALUE`` as for ``--fault``; ``[]`` = no extra faults),
    multiplied by the product of ``fault_grid`` (``["loss=0,0.1,0.3"]``). Range strings are
    accepted where lists are: ``alphas = "0:1:0.1"``, ``seeds = "0-9"``, ``robots = "2,5,10"``.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    scenarios: list[str] = Field(min_length=1)
    policies: list[str] = Field(default_factory=lambda: ["bayes-swarm"], min_length=1)
    alphas: list[Alpha] = Field(default_factory=lambda: [None], min_length=1)
    robots: list[int | None] = Field(default_factory=lambda: [None], min_length=1)
    noise_std: list[float | None] = Field(default_factory=lambda: [None], min_length=1)
    seeds: list[int] = Field(default_factory=lambda: [0], min_length=1)
    faults: list[list[str]] = Field(default_factory=lambda: [[]], min_length=1)
    fault_grid: list[str] = Field(default_factory=list)
    t_max_s: float | None = Field(default=None, gt=0, allow_inf_nan=False)
    params: dict[str, ParamValue] = Field(default_factory=dict)
    alpha_policies: list[str] | None = None
    """Policies that take ``alpha`` (default: those whose registry entry does); the others run
    once per grid point with alpha ``None``."""

    @field_validator("scenarios", "policies", "alpha_policies", mode="before")
    @classmethod
    def _names(cls, v: Any) -> Any:
        if isinstance(v, str):
            return [s.strip() for s in v.split(",") if s.strip()]
        return v

    @field_validator("alphas", mode="before")
    @classmethod
    def _alphas(cls, v: Any) -> Any:
        if isinstance(v, str):
            return parse_alpha_list(v, "alphas")
        return [None if a in (None, "default") else a for a in _as_list(v)]

    @field_validator("alphas")
    @classmethod
    def _alphas_unit(cls, v: list[Alpha]) -> list[Alpha]:
        out: list[Alpha] = []
        for a in v:
            if isinstance(a, str):
                if a != AUTO:
                    raise ValueError(f"alpha must be a number in [0, 1] or 'auto' (got {a!r})")
                out.append(a)
            elif a is None:
                out.append(None)
            elif not 0.0 <= a <= 1.0:
                raise ValueError(f"alpha must be in [0, 1] or 'auto' (got {a:g})")
            else:
                out.append(round(float(a), ROUND_DIGITS))
        return out

    @field_validator("noise_std", mode="before")
    @classmethod
    def _noise(cls, v: Any) -> Any:
        if isinstance(v, str):
            return parse_float_range(v, "noise_std")
        return [None if a in (None, "default") else a for a in _as_list(v)]

    @field_validator("noise_std")
    @classmethod
    def _noise_nonneg(cls, v: list[float | None]) -> list[float | None]:
        for a in v:
            if a is not None and not (math.isfinite(a) and a >= 0.0):
                raise ValueError(f"noise_std must be a finite number >= 0 (got {a:g})")
        return [None if a is None else round(float(a), ROUND_DIGITS) for a in v]

    @field_validator("robots", mode="before")
    @classmethod
    def _robots(cls, v: Any) -> Any:
        if isinstance(v, str):
            return parse_int_range(v, "robots", minimum=1)
        return [None if r in (None, "default") else r for r in _as_list(v)]

    @field_validator("robots")
    @classmethod
    def _robots_pos(cls, v: list[int | None]) -> list[int | None]:
        for r in v:
            if r is not None and r < 1:
                raise ValueError(f"robots must be >= 1 (got {r})")
        return v

    @field_validator("seeds", mode="before")
    @classmethod
    def _seeds(cls, v: Any) -> Any:
        if isinstance(v, str):
            return parse_int_range(v, "seeds", minimum=0)
        return _as_list(v)

    @field_validator("seeds")
    @classmethod
    def _seeds_nonneg(cls, v: list[int]) -> list[int]:
        for s in v:
            if s < 0:
                raise ValueError(f"seeds must be >= 0 (got {s})")
        return v

    @field_validator("faults", mode="before")
    @classmethod
    def _faults(cls, v: Any) -> Any:
        # `faults = ["loss=0.1"]` is one setting; `faults = [["loss=0.1"], []]` two.
        if isinstance(v, str):
            return [[v]]
        if isinstance(v, list) and v and all(isinstance(x, str) for x in v):
            return [v]
        return v

    @field_validator("fault_grid", mode="before")
    @classmethod
    def _fault_grid(cls, v: Any) -> Any:
        return [v] if isinstance(v, str) else v

    def fault_settings(self) -> list[list[str]]:
        """Each setting of ``faults`` extended by each combination of ``fault_grid``."""
        combos = expand_fault_grid(self.fault_grid) if self.fault_grid else [[]]
        return [list(base) + combo for base in self.faults for combo in combos]


class Sweep(BaseModel):
    """A named union of grids (a study, a sweep file, or the grid built from flags)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str = "sweep"
    study: str | None = None
    """Which study's figures and tables this sweep feeds (``alpha``, ``scalability``, ...)."""
    grids: list[SweepGrid] = Field(min_length=1)

    @classmethod
    def parse(cls, data: dict[str, Any], source: str = "sweep") -> Sweep:
        """Validate a sweep table; top-level grid keys are defaults for each ``[[grid]]``.

        Raises:
            SweepError: naming the source, the key and what was wrong.
        """
        data = dict(data)
        head = {k: data.pop(k) for k in ("name", "study") if k in data}
        tables = data.pop("grid", None)
        try:
            if tables is None:
                grids = [SweepGrid.model_validate(data)]
            else:
                if not isinstance(tables, list):
                    raise SweepError("'grid' must be an array of tables ([[grid]])")
                if not all(isinstance(t, dict) for t in tables):
                    raise SweepError("every 'grid' entry must be a table ([[grid]])")
                grids = [SweepGrid.model_validate({**data, **t}) for t in tables]
            return cls(grids=grids, **head)
        except ValidationError as exc:
            err = exc.errors(include_url=False)[0]
            loc = ".".join(str(p) for p in err["loc"]) or "sweep"
            msg = err["msg"].removeprefix("Value error, ")
            if err["type"] == "extra_forbidden":
                known = ", ".join(SweepGrid.model_fields)
                raise SweepError(
                    f"{source}: unknown key {loc!r} (expected one of {known})"
                ) from None
            got = "" if "(got" in msg else f" (got {err['input']!r})"
            raise SweepError(f"{source}: {loc}: {msg}{got}") from None
        except SweepError as exc:
            raise SweepError(f"{source}: {exc}") from None


def load_sweep_file(path: str | Path) -> Sweep:
    """Read a TOML sweep file (same keys as :class:`SweepGrid`, plus ``name``, ``study``, and
    optional ``[[grid]]`` tables).

    Raises:
        SweepError: missing file, bad TOML, or a bad value.
    """
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise SweepError(f"sweep file {str(p)!r} not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SweepError(f"sweep file {str(p)!r} cannot be read ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{p}: not valid TOML ({exc})") from None
    data.setdefault("name", p.stem)
    return Sweep.parse(data, source=str(p))


# -- run specs -------------------------------------------------------------------------------


class RunSpec(BaseModel):
    """One mission of a sweep: its stable key, its seed and the parameters it overrides.

    ``alpha``/``robots``/``noise_std``/``t_max_s`` ``None`` keep the scenario's value.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    run_key: str
    seed: int
    scenario: str
    policy: str
    alpha: Alpha = None
    robots: int | None = None
    noise_std: float | None = None
    faults: tuple[str, ...] = ()
    t_max_s: float | None = None
    params: dict[str, ParamValue] = Field(default_factory=dict)


def run_key(
    scenario: str,
    policy: str,
    alpha: Alpha,
    robots: int | None,
    seed: int,
    faults: Iterable[str] = (),
    t_max_s: float | None = None,
    params: dict[str, ParamValue] | None = None,
    noise_std: float | None = None,
) -> str:
    """The stable id of a run, e.g. ``case2|bayes-swarm|a0.4|n5|s3|f:loss=0.1;range=5``.

    ``adef``/``ndef`` mark the scenario's default alpha / swarm size, ``aauto`` the adaptive
    alpha; ``t..``, ``e..`` (noise std) and ``p:..`` appear only when a time limit, a noise level
    or policy parameters are given; the faults come last, joined by ``;``.
    """
    parts = [
        scenario,
        policy,
        "adef" if alpha is None else f"a{alpha}" if isinstance(alpha, str) else f"a{_fmt(alpha)}",
        "ndef" if robots is None else f"n{robots}",
        f"s{seed}",
    ]
    if noise_std is not None:
        parts.append(f"e{_fmt(noise_std)}")
    if t_max_s is not None:
        parts.append(f"t{_fmt(t_max_s)}")
    if params:
        parts.append("p:" + ";".join(f"{k}={params[k]!r}" for k in sorted(params)))
    fl = list(faults)
    parts.append("f:" + (";".join(fl) if fl else "-"))
    return "|".join(parts)


def _takes_alpha(policy: str, listed: list[str] | None) -> bool:
    if listed is not None:
        return policy in listed
    from agents.errors import PolicyError
    from agents.policies import get_policy

    try:  # an import path or an entry point resolves here too
        return get_policy(policy).takes("alpha")
    except PolicyError:
        return False


def expand(sweep: Sweep | SweepGrid) -> list[RunSpec]:
    """All runs of a sweep, in a deterministic order, each run key once.

    Order: grid by grid, then scenario, policy, alpha, robots, noise, fault setting, seed (seeds
    vary fastest). Policies not in a grid's ``alpha_policies`` ignore ``alphas`` and run with the
    scenario's alpha. A run appearing in two grids is kept once, at its first place.
    """
    grids = sweep.grids if isinstance(sweep, Sweep) else [sweep]
    out: dict[str, RunSpec] = {}
    for g in grids:
        fault_settings = g.fault_settings()
        for scenario, policy in itertools.product(g.scenarios, g.policies):
            alphas = g.alphas if _takes_alpha(policy, g.alpha_policies) else [None]
            for alpha, robots, noise, faults, seed in itertools.product(
                dict.fromkeys(alphas), g.robots, g.noise_std, fault_settings, g.seeds
            ):
                key = run_key(
                    scenario, policy, alpha, robots, seed, faults, g.t_max_s, g.params, noise
                )
                if key not in out:
                    out[key] = RunSpec(
                        run_key=key,
                        seed=seed,
                        scenario=scenario,
                        policy=policy,
                        alpha=alpha,
                        robots=robots,
                        noise_std=noise,
                        faults=tuple(faults),
                        t_max_s=g.t_max_s,
                        params=dict(g.params),
                    )
    return list(out.values())
