"""The scenario schema: typed, validated, immutable description of one search mission.

A scenario is what a TOML file under ``scenarios/builtin/`` (or the user's own) says: the arena,
the signal field (a Gaussian mixture), the robots, the mission's end conditions, the policy and
its parameters, optional fault injection and the seed. ``docs/scenarios.md`` documents every
field with its type, unit, default and bounds.

Models are pydantic v2, frozen and ``extra="forbid"``. Numbers are strict (a TOML integer is a
valid float, but a string or a boolean is not a number) and must be finite. Validation failures
surface as :class:`scenarios.errors.ScenarioError` through :func:`validate_scenario`, naming the
dotted field path and the bad value.
"""

from __future__ import annotations

import difflib
import math
import re
import types
import typing
from collections.abc import Mapping
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from pydantic_core import PydanticCustomError

from scenarios.errors import MISSING, Issue, ScenarioError
from transport.geometry import Arena
from transport.messages import MAX_POINTS

__all__ = [
    "Arena",
    "FieldSpec",
    "Mission",
    "Peak",
    "PolicySpec",
    "Robots",
    "Scenario",
    "validate_scenario",
]

MAX_ROBOTS = 1000
MAX_PEAKS = 10_000
MAX_PARAMS = 64
MAX_OBSERVATIONS = 20_000_000
"""Most observations a mission may produce (each robot may hold all of them)."""

Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Positive = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0.0)]
NonNegative = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0.0)]
Point = tuple[Finite, Finite]
Name = Annotated[
    str, Field(strict=True, min_length=1, max_length=64, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")
]
PolicyName = Annotated[
    str,
    Field(
        strict=True,
        min_length=1,
        max_length=200,
        pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\-]*(:[A-Za-z_][A-Za-z0-9_.]*)?$",
    ),
]
"""A registered policy name (``bayes-swarm``), or an import path ``package.module:Class``."""
ParamValue = bool | int | float | str


def _custom(reason: str, value: Any = MISSING, sub: str = "") -> PydanticCustomError:
    """A validation error carrying our own wording, bad value and sub-path.

    ``sub`` is appended to the location pydantic reports, so model-level checks can point at
    the field they are about (``robots.start``) rather than at the model.
    """
    ctx: dict[str, Any] = {"reason": reason, "sub": sub}
    if value is not MISSING:
        ctx["value"] = value
    return PydanticCustomError("scenario", "{reason}", ctx)


class _Model(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class Peak(_Model):
    """One Gaussian term ``a * exp(-|x - c|^2 / (2 sigma^2))`` of the signal field.

    Attributes:
        center: ``c``, ``[x, y]`` in metres (may lie outside the arena).
        amplitude: ``a`` (signal units), > 0.
        sigma: ``sigma`` in metres, > 0.
    """

    center: Point
    amplitude: Positive
    sigma: Positive


class FieldSpec(_Model):
    """The signal field: a sum of Gaussian peaks plus measurement noise.

    Attributes:
        noise_std: standard deviation of the additive Gaussian measurement noise (signal
            units), >= 0; 0 means exact readings.
        peaks: at least one :class:`Peak`.
    """

    noise_std: NonNegative = 0.0
    peaks: Annotated[list[Peak], Field(min_length=1, max_length=MAX_PEAKS)]


class Robots(_Model):
    """The swarm: size, common start, motion and sensing.

    Attributes:
        count: number of robots, 1..1000.
        start: common start position ``[x, y]`` in metres, inside the arena.
        depots: more start positions: robot i starts at ``([start] + depots)[i % (1 + n)]``
            (empty: every robot at ``start``).
        speed: travel speed V in m/s, > 0.
        sample_rate: sensing rate in Hz along the path, > 0.
        spread_deg: initial feasible direction range of Alg. 1 in degrees, in (0, 360].
    """

    count: Annotated[int, Field(strict=True, ge=1, le=MAX_ROBOTS)] = 5
    start: Point
    depots: Annotated[list[Point], Field(max_length=MAX_ROBOTS)] = Field(default_factory=list)
    speed: Positive = 0.1
    sample_rate: Positive = 1.0
    spread_deg: Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0.0, le=360.0)] = 360.0

    def start_of(self, robot: int) -> tuple[float, float]:
        """Where robot ``robot`` starts (its depot)."""
        points = [self.start, *self.depots]
        return tuple(points[robot % len(points)])


class Mission(_Model):
    """When the mission succeeds or ends, and the decision cadence.

    Attributes:
        epsilon: success radius around the global source in metres, > 0.
        t_max: mission time limit in seconds, > 0.
        first_horizon: decision horizon T of the first decision in seconds, > 0.
        horizon: decision horizon T of every later decision in seconds, > 0.
        decision_time_s: virtual time charged per decision in seconds, >= 0 (0: decisions are
            instantaneous).
        message_log: which received messages the robots' message logs keep (``messages.csv``):
            ``"all"``, ``"heard"`` (all but those dropped because the receiver was out of
            range: with hundreds of robots on a limited radio, most rows) or ``"off"``. The
            result's counters (``messages_received``, ``dropped_by_cause``, ...) count every
            message either way.
    """

    epsilon: Positive = 0.05
    t_max: Positive
    first_horizon: Positive = 4.0
    horizon: Positive = 10.0
    decision_time_s: NonNegative = 0.0
    message_log: Literal["all", "heard", "off"] = "all"


LEGACY_POLICY_KEYS = ("alpha", "n_max")
"""Bayes-Swarm's parameters that older files wrote directly under ``[policy]``."""


class PolicySpec(_Model):
    """Which search policy the robots run, and its parameters.

    Attributes:
        name: policy name (``bayes-swarm``, a baseline, an installed third-party policy; see
            ``swarm policies``), or an import path ``package.module:Class``.
        params: the policy's own parameters (``[policy.params]``), names to finite numbers,
            strings or booleans; checked against the policy when the mission is built
            (``swarm policies`` lists what each policy takes). Bayes-Swarm's exploitation
            weight is ``params.alpha``.

    Files written before parameters moved under ``[policy.params]`` keep loading: an ``alpha`` or
    ``n_max`` directly under ``[policy]`` is read as ``policy.params.alpha`` / ``n_max``.
    """

    name: PolicyName = "bayes-swarm"
    params: dict[str, ParamValue] = Field(default_factory=dict)

    @model_validator(mode="before")
    @classmethod
    def _legacy(cls, data: Any) -> Any:
        if not isinstance(data, Mapping) or not any(k in data for k in LEGACY_POLICY_KEYS):
            return data
        data = dict(data)
        params = dict(data.get("params") or {}) if isinstance(data.get("params"), Mapping) else {}
        for key in LEGACY_POLICY_KEYS:
            if key in data:
                if key in params:
                    raise _custom(
                        f"is given twice, as policy.{key} and policy.params.{key}; keep only "
                        f"policy.params.{key}",
                        data[key],
                        sub=key,
                    )
                params[key] = data.pop(key)
        if "params" in data and not isinstance(data["params"], Mapping):
            return data  # let the params check report it
        data["params"] = params
        return data

    @field_validator("params", mode="before")
    @classmethod
    def _params(cls, params: Any) -> Any:
        # Checked by hand: a union's per-member errors would bury the one useful message.
        if not isinstance(params, Mapping):
            raise _custom("must be a table", params)
        if len(params) > MAX_PARAMS:
            raise _custom(f"must have at most {MAX_PARAMS} entries", len(params))
        for key, value in params.items():
            if not isinstance(key, str) or not key:
                raise _custom("parameter names must be non-empty strings", key)
            if not isinstance(value, bool | int | float | str):
                raise _custom("must be a number, a string or a boolean", value, sub=f".{key}")
            if isinstance(value, float) and not math.isfinite(value):
                raise _custom("must be a finite number", value, sub=f".{key}")
            if isinstance(value, str) and len(value) > 256:
                raise _custom("must be at most 256 characters", value[:40] + "...", sub=f".{key}")
        return params

    @property
    def alpha(self) -> float | str | None:
        """``params.alpha`` if given (Bayes-Swarm's exploitation weight: a number, or
        ``"auto"`` for the adaptive one), else None."""
        value = self.params.get("alpha")
        if isinstance(value, str):
            return value
        return float(value) if isinstance(value, int | float) else None


class Scenario(_Model):
    """One search mission: arena, field, robots, mission limits, policy, faults and seed.

    Build one with :func:`scenarios.load_scenario` or :func:`scenarios.scenario_from_dict`, or
    derive one from another with :meth:`with_overrides`; all three validate.

    Attributes:
        name: short identifier (letters, digits, ``_.-``; 1..64 characters).
        description: free text.
        arena: see :class:`transport.geometry.Arena` (the one arena type of every layer).
        field: see :class:`FieldSpec`.
        robots: see :class:`Robots`.
        mission: see :class:`Mission`.
        policy: see :class:`PolicySpec` (all defaults when the table is absent).
        faults: fault-injection settings, passed through unvalidated here and validated by
            ``transport.faults``; empty for a fault-free radio.
        seed: mission seed, 0 <= seed < 2**63.
    """

    name: Name
    description: Annotated[str, Field(strict=True, max_length=4000)] = ""
    arena: Arena
    field: FieldSpec
    robots: Robots
    mission: Mission
    policy: PolicySpec = Field(default_factory=PolicySpec)
    faults: dict[str, Any] = Field(default_factory=dict)
    seed: Annotated[int, Field(strict=True, ge=0, lt=2**63)] = 0

    @model_validator(mode="after")
    def _consistent(self) -> Scenario:
        if not self.arena.contains(self.robots.start):
            raise _custom(
                f"must lie inside the arena {[list(b) for b in self.arena.bounds]}",
                list(self.robots.start),
                sub="robots.start",
            )
        for i, depot in enumerate(self.robots.depots):
            if not self.arena.contains(depot):
                raise _custom(
                    f"must lie inside the arena {[list(b) for b in self.arena.bounds]}",
                    list(depot),
                    sub=f"robots.depots[{i}]",
                )
        # Bound what a mission asks for before anything is allocated: one leg's samples travel
        # in one field query, and every robot may end up holding every observation.
        longest = max(self.mission.first_horizon, self.mission.horizon)
        per_leg = longest * self.robots.sample_rate
        if per_leg > MAX_POINTS:
            raise _custom(
                f"gives {per_leg:.4g} samples per leg (sample_rate x the longest horizon, "
                f"{longest:g} s); at most {MAX_POINTS}: lower the rate or the horizon",
                self.robots.sample_rate,
                sub="robots.sample_rate",
            )
        total = self.robots.count * self.mission.t_max * self.robots.sample_rate
        if total > MAX_OBSERVATIONS:
            raise _custom(
                f"lets the swarm take {total:.4g} observations (robots.count x t_max x "
                f"robots.sample_rate); at most {MAX_OBSERVATIONS:.0e}: lower one of them",
                self.mission.t_max,
                sub="mission.t_max",
            )
        return self

    def with_overrides(
        self,
        *,
        robots: int | None = None,
        alpha: float | str | None = None,
        policy: str | None = None,
        seed: int | None = None,
        t_max: float | None = None,
        noise_std: float | None = None,
        params: Mapping[str, ParamValue] | None = None,
        faults: Mapping[str, Any] | None = None,
        updates: Mapping[str, Any] | None = None,
    ) -> Scenario:
        """Return a copy with some values replaced, validated again.

        ``None`` leaves a value unchanged. ``params`` and ``faults`` are merged key by key into
        the scenario's own tables (a given key replaces the scenario's). A ``policy`` other than
        the scenario's starts from that policy's defaults: the file's ``[policy.params]`` belong
        to its own policy. ``updates`` maps dotted
        paths to values (``{"robots.speed": 0.2, "mission.epsilon": 0.1}``) and is applied last.

        Args:
            robots: ``robots.count``.
            alpha: ``policy.params.alpha`` (a number, or ``"auto"``).
            policy: ``policy.name``.
            seed: ``seed``.
            t_max: ``mission.t_max`` in seconds.
            noise_std: ``field.noise_std``.
            params: entries merged into ``policy.params``.
            faults: entries merged into ``faults``.
            updates: dotted path -> value, for any other field.

        Returns:
            A new, validated :class:`Scenario`; ``self`` is unchanged.

        Raises:
            ScenarioError: an override is invalid (source ``<name> (overrides)``), e.g.
                ``case4 (overrides): robots.count: must be >= 1 (got 0)``.
        """
        data = self.model_dump()
        if policy is not None and policy != self.policy.name:
            # The file's parameters are its own policy's; another policy starts from its defaults.
            data["policy"]["params"] = {}
        simple = {
            "robots.count": robots,
            "policy.params.alpha": alpha,
            "policy.name": policy,
            "seed": seed,
            "mission.t_max": t_max,
            "field.noise_std": noise_std,
        }
        for path, value in simple.items():
            if value is not None:
                _set_path(data, path, value)
        if params is not None:
            data["policy"]["params"] = {**data["policy"]["params"], **dict(params)}
        if faults is not None:
            data["faults"] = {**data["faults"], **dict(faults)}
        source = f"{self.name} (overrides)"
        for path, value in (updates or {}).items():
            try:
                _set_path(data, path, value)
            except (KeyError, TypeError) as exc:
                raise ScenarioError(
                    str(exc.args[0]), source=source, path=path, value=value
                ) from None
        return validate_scenario(data, source=source)


def _set_path(data: dict[str, Any], path: str, value: Any) -> None:
    """Set ``data[a][b][c] = value`` for ``path = "a.b.c"``, creating missing tables."""
    keys = path.split(".")
    if not all(keys):
        raise KeyError("not a dotted field path")
    node = data
    for key in keys[:-1]:
        child = node.setdefault(key, {})
        if not isinstance(child, dict):
            raise TypeError(f"{key!r} is not a table")
        node = child
    node[keys[-1]] = value


# --- Turning pydantic's errors into ours ------------------------------------------------------


def validate_scenario(data: Any, source: str = "<dict>") -> Scenario:
    """Validate ``data`` (a parsed TOML document) into a :class:`Scenario`.

    Args:
        data: the document, a mapping of tables.
        source: the file or label named in error messages.

    Returns:
        The validated scenario.

    Raises:
        ScenarioError: for the first problem found (all of them in ``.issues``).
    """
    if not isinstance(data, Mapping):
        raise ScenarioError(
            "a scenario must be a table of tables", source=source, path="", value=data
        )
    try:
        return Scenario.model_validate(dict(data))
    except ValidationError as exc:
        raise ScenarioError.from_issues(_issues(exc), source) from None


_REASONS: dict[str, str] = {
    "finite_number": "must be a finite number",
    "float_type": "must be a number",
    "float_parsing": "must be a number",
    "int_type": "must be an integer",
    "int_from_float": "must be an integer",
    "int_parsing": "must be an integer",
    "bool_type": "must be a boolean",
    "string_type": "must be a string",
    "list_type": "must be an array",
    "tuple_type": "must be an array",
    "dict_type": "must be a table",
    "model_type": "must be a table",
    "model_attributes_type": "must be a table",
}


def _issues(exc: ValidationError) -> list[Issue]:
    issues: list[Issue] = []
    seen: set[str] = set()
    # Unknown keys first: a misspelt key also shows up as a missing one, and "did you mean"
    # is the message that helps.
    errors = sorted(exc.errors(), key=lambda e: e["type"] != "extra_forbidden")
    for err in errors:
        issue = _issue(err)
        if issue.path not in seen:  # one issue per field
            seen.add(issue.path)
            issues.append(issue)
    return issues


def _issue(err: Any) -> Issue:
    kind: str = err["type"]
    loc: tuple[Any, ...] = tuple(err["loc"])
    ctx: dict[str, Any] = err.get("ctx") or {}
    value: Any = err.get("input", MISSING)
    if kind in ("scenario", "field"):  # our own wording (here, or transport.errors.field_error)
        path = _join(_path(loc), ctx.get("sub", ""))
        return Issue(path, ctx["reason"], ctx.get("value", MISSING))
    if kind == "missing":
        if loc and isinstance(loc[-1], int):  # a short array: tuple item missing
            return Issue(_path(loc[:-1]), "must have exactly 2 items", value)
        return Issue(_path(loc), "is required")
    if kind == "extra_forbidden":
        return Issue(_path(loc), "unknown key" + _suggest(loc), value)
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        op, bound = {
            "greater_than": (">", "gt"),
            "greater_than_equal": (">=", "ge"),
            "less_than": ("<", "lt"),
            "less_than_equal": ("<=", "le"),
        }[kind]
        return Issue(_path(loc), f"must be {op} {_num(ctx[bound])}", value)
    if kind in ("too_short", "too_long"):
        if ctx.get("field_type") == "Tuple":
            reason = "must have exactly 2 items"
        elif kind == "too_short":
            reason = f"must have at least {ctx['min_length']} item(s)"
        else:
            reason = f"must have at most {ctx['max_length']} items"
        return Issue(_path(loc), reason, value)
    if kind == "string_pattern_mismatch":
        if tuple(loc[-2:]) == ("policy", "name"):
            reason = (
                "must be a policy name (letters, digits, '_', '.', '-') or an import path "
                "'package.module:Class'"
            )
            return Issue(_path(loc), reason, value)
        return Issue(_path(loc), "must use letters, digits, '_', '.', '-' only", value)
    if kind == "string_too_short":
        return Issue(_path(loc), "must not be empty", value)
    if kind == "string_too_long":
        return Issue(_path(loc), f"must be at most {ctx['max_length']} characters", value)
    if kind == "value_error":
        return Issue(_path(loc), str(ctx.get("error", err["msg"])), value)
    return Issue(_path(loc), _REASONS.get(kind, err["msg"]), value)


_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _num(bound: Any) -> str:
    """``0`` for ``0.0``, ``0.5`` for ``0.5``: bounds read as the user would write them."""
    return f"{bound:g}" if isinstance(bound, float) else str(bound)


def _path(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            # Odd keys (spaces, newlines, dots) are quoted so the message stays on one line.
            key = part if _BARE.match(str(part)) else repr(part)
            out += f".{key}" if out else key
    return out


def _join(path: str, sub: str) -> str:
    if not sub:
        return path
    if not path:
        return sub.lstrip(".")
    return path + (sub if sub[0] in ".[" else "." + sub)


def _suggest(loc: tuple[Any, ...]) -> str:
    """``; did you mean 'speed'?`` for a misspelt key, from the model's own field names."""
    model = _model_at(loc[:-1])
    if model is None or not isinstance(loc[-1], str):
        return ""
    known = list(model.model_fields)
    close = difflib.get_close_matches(loc[-1], known, n=1, cutoff=0.6)
    if close:
        return f"; did you mean {close[0]!r}?"
    return f"; expected one of: {', '.join(known)}"


def _model_at(loc: tuple[Any, ...]) -> type[BaseModel] | None:
    """The model class validating the table at ``loc`` (None when it is not a model)."""
    node: Any = Scenario
    for part in loc:
        if isinstance(part, int):
            continue  # list item: the element type was unwrapped below
        if not (isinstance(node, type) and issubclass(node, BaseModel)):
            return None
        info = node.model_fields.get(part)
        if info is None:
            return None
        node = _unwrap(info.annotation)
    return node if isinstance(node, type) and issubclass(node, BaseModel) else None


def _unwrap(annotation: Any) -> Any:
    """Strip ``Annotated`` and ``list[...]`` to reach a model class, if there is one."""
    while True:
        origin = typing.get_origin(annotation)
        if origin is Annotated or origin is list:
            annotation = typing.get_args(annotation)[0]
        elif origin in (typing.Union, types.UnionType):
            return None
        else:
            return annotation
