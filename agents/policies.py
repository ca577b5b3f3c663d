"""The policy registry: every search policy by name, with what the rest of the framework needs to
know about it, and one way to build it.

Each :class:`PolicyInfo` says what a policy is called in tables and figures (``label``, ``order``,
and which parameters tell two runs of it apart, ``label_params``), which parameters it takes
(read from its constructor, so they are written once), and where its knowledge model comes from.
Sweeps, figures and the robot runtime ask the registry instead of special-casing Bayes-Swarm.

Every policy is built the same way (see :class:`agents.brain.policy.Policy`)::

    cls(arena, motion, *, seed=..., robot=..., n_robots=..., **params)

Policies from outside the package need no registration here. :func:`get_policy` also resolves

- an import path, ``"package.module:Class"``: the module is imported, the class checked and
  registered under that path (so results and sweeps show it);
- an installed entry point of group ``swarm.policies`` (``ENTRY_POINT_GROUP``), by its name,
  loaded on first use; its value is ``package.module:Class`` or a :class:`PolicyInfo`.

Either way the name travels in the scenario (``policy.name``), so every process of a mission
(spawned workers, ``swarm agents`` elsewhere) resolves it the same way - if the package is
importable there.
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib
import inspect
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

from agents.brain.baselines import ExhaustivePolicy, LevyWalkPolicy, PSOPolicy, RandomWalkPolicy
from agents.brain.bayes_swarm import BayesSwarmPolicy
from agents.brain.policy import MotionSpec, Policy
from agents.errors import PolicyError
from transport.geometry import Arena

__all__ = [
    "ENTRY_POINT_GROUP",
    "POLICIES",
    "PolicyInfo",
    "all_policies",
    "get_policy",
    "make_policy",
    "policy_for_class",
    "policy_names",
    "register_policy",
]

ENTRY_POINT_GROUP = "swarm.policies"
"""The entry-point group third-party packages list their policies in (name = policy name)."""

BUILD_ARGUMENTS = ("arena", "motion", "seed", "robot", "n_robots")
"""What the framework passes to every policy; everything else a constructor takes is a
parameter of the policy."""


@dataclass(frozen=True)
class PolicyInfo:
    """A registered policy and what the framework knows about it.

    Attributes:
        name: the name used in scenario files, flags and results (``bayes-swarm``).
        cls: the class, built as ``cls(arena, motion, *, seed, robot, n_robots, **params)``.
        label: its name in tables and figures.
        order: where it goes in tables and figures (smaller first).
        label_params: parameters whose values tell runs apart in a label (``α=0.1``).
        description: one line for ``swarm policies``.
        origin: where it comes from: ``built-in`` (this package), ``registered``
            (:func:`register_policy` from user code), ``entry-point`` (an installed package's
            ``swarm.policies`` entry point) or ``import-path`` (``package.module:Class``).

    Raises:
        PolicyError: the class lacks a build argument or ``decide``.
    """

    name: str
    cls: type
    label: str
    order: int = 100
    label_params: tuple[str, ...] = ()
    description: str = ""
    origin: str = "registered"
    _defaults: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        sig = inspect.signature(self.cls)
        missing = [a for a in BUILD_ARGUMENTS if a not in sig.parameters]
        if missing:
            raise PolicyError(
                f"policy {self.name!r}: {self.cls.__qualname__} must accept "
                f"{', '.join(BUILD_ARGUMENTS)} (missing {', '.join(missing)})"
            )
        if not callable(getattr(self.cls, "decide", None)):
            raise PolicyError(
                f"policy {self.name!r}: {self.cls.__qualname__} has no decide(state) method"
            )
        defaults = {
            n: (None if p.default is inspect.Parameter.empty else p.default)
            for n, p in sig.parameters.items()
            if n not in BUILD_ARGUMENTS and p.kind is not inspect.Parameter.VAR_KEYWORD
        }
        object.__setattr__(self, "_defaults", defaults)

    @property
    def third_party(self) -> bool:
        """Whether it comes from outside this package (not a built-in)."""
        return self.origin != "built-in"

    @property
    def params(self) -> dict[str, Any]:
        """The parameters it takes, with their defaults (None: no default, or computed)."""
        return dict(self._defaults)

    def takes(self, param: str) -> bool:
        """Whether the policy takes parameter ``param``."""
        return param in self._defaults

    @property
    def knowledge(self) -> str:
        """Where the robot's knowledge model comes from: ``"own"`` (the policy's
        ``knowledge_model()``) or ``"fitted"`` (the runtime fits a GP to the robot's data)."""
        return "own" if callable(getattr(self.cls, "knowledge_model", None)) else "fitted"

    def run_label(self, params: Mapping[str, Any]) -> str:
        """``Bayes-Swarm α=0.1``: the label with the values of ``label_params`` given."""
        shown = [
            f"{_SYMBOLS.get(p, p)}={params[p]:g}"
            if isinstance(params.get(p), int | float)
            else f"{_SYMBOLS.get(p, p)}={params[p]}"
            for p in self.label_params
            if params.get(p) is not None
        ]
        return " ".join([self.label, *shown])


_SYMBOLS = {"alpha": "α", "lane_spacing_m": "lanes"}

POLICIES: dict[str, PolicyInfo] = {}
"""The registry, by name."""


def register_policy(info: PolicyInfo) -> PolicyInfo:
    """Add a policy to the registry (its name must be new).

    Raises:
        PolicyError: the name is taken.
    """
    if info.name in POLICIES and POLICIES[info.name].cls is not info.cls:
        raise PolicyError(f"a policy named {info.name!r} is already registered")
    POLICIES[info.name] = info
    return info


for _info in (
    PolicyInfo(
        "bayes-swarm",
        BayesSwarmPolicy,
        "Bayes-Swarm",
        order=0,
        label_params=("alpha",),
        description="GP knowledge model; source seeking vs knowledge gain (Ghassemi 2019)",
        origin="built-in",
    ),
    PolicyInfo(
        "exhaustive",
        ExhaustivePolicy,
        "exhaustive",
        order=10,
        label_params=("lane_spacing_m",),
        description="boustrophedon sweep of each robot's share of the arena",
        origin="built-in",
    ),
    PolicyInfo(
        "pso",
        PSOPolicy,
        "PSO",
        order=20,
        description="particle-swarm source seeking over the shared observations",
        origin="built-in",
    ),
    PolicyInfo(
        "levy-walk",
        LevyWalkPolicy,
        "Lévy walk",
        order=30,
        description="truncated power-law flights",
        origin="built-in",
    ),
    PolicyInfo(
        "random-walk",
        RandomWalkPolicy,
        "random walk",
        order=40,
        description="correlated random walk",
        origin="built-in",
    ),
):
    register_policy(_info)


def policy_names() -> list[str]:
    """The policy names known without an import path, sorted: the registered ones and the
    installed entry points (not loaded)."""
    return sorted(set(POLICIES) | set(_entry_points()))


def get_policy(name: str) -> PolicyInfo:
    """The registry entry of ``name``: a registered name, an import path
    ``package.module:Class``, or the name of an installed ``swarm.policies`` entry point.

    An import path or an entry point is loaded on first use and registered (under the path, or
    the entry point's name), so later calls find it at once.

    Raises:
        PolicyError: unknown name (with a did-you-mean and the known names); an import path or
            entry point whose module cannot be imported, that has no such attribute, or whose
            object is not a policy class (no ``decide``, a constructor without the build
            arguments, no ``name``).
    """
    info = POLICIES.get(name)
    if info is not None:
        return info
    if isinstance(name, str) and ":" in name:
        obj = _import_object(name, f"policy {name!r}")
        return register_policy(_policy_info(obj, name, "import-path"))
    entry = _entry_points().get(name)
    if entry is not None:
        return register_policy(_entry_point_info(entry))
    known = policy_names()
    close = difflib.get_close_matches(str(name), known, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise PolicyError(
        f"unknown policy {name!r}{hint}; known: {', '.join(known)} "
        "(or an import path 'package.module:Class')"
    )


def policy_for_class(cls: type) -> PolicyInfo:
    """The registry entry of a policy class: a built-in's or a :func:`register_policy`'d one's
    own, else the one under its import path ``module:QualName`` (which other processes import
    it by), registered if need be - whatever entry points name it, so the name does not depend
    on what was looked up before.

    Raises:
        PolicyError: ``cls`` is not a policy class.
    """
    for info in POLICIES.values():
        if info.cls is cls and info.origin in ("built-in", "registered"):
            return info
    path = f"{getattr(cls, '__module__', '?')}:{getattr(cls, '__qualname__', '?')}"
    known = POLICIES.get(path)
    if known is not None and known.cls is cls:
        return known
    return register_policy(_policy_info(cls, path, "import-path"))


def all_policies() -> tuple[list[PolicyInfo], dict[str, PolicyError]]:
    """Every policy available here, entry points loaded: ``(infos in the registry's order,
    {entry-point name: why it could not be loaded})``. For ``swarm policies``.

    An entry point named like a registered policy is reported as shadowed: the registered one
    is the one a name resolves to.
    """
    broken: dict[str, PolicyError] = {}
    for ep_name, entry in sorted(_entry_points().items()):
        known = POLICIES.get(ep_name)
        if known is not None and known.origin != "entry-point":
            broken[ep_name] = PolicyError(
                f"entry point {ep_name!r} of {_dist_name(entry)} is shadowed by the "
                f"{known.origin} policy of that name"
            )
            continue
        try:
            get_policy(ep_name)
        except PolicyError as exc:
            broken[ep_name] = exc
    infos = sorted(POLICIES.values(), key=lambda i: (i.order, i.name))
    return infos, broken


_ENTRY_POINTS: dict[str, metadata.EntryPoint] | None = None


def _entry_points() -> dict[str, metadata.EntryPoint]:
    """The installed ``swarm.policies`` entry points by name (read once per process)."""
    global _ENTRY_POINTS
    if _ENTRY_POINTS is None:
        _ENTRY_POINTS = {ep.name: ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}
    return _ENTRY_POINTS


def _dist_name(entry: metadata.EntryPoint) -> str:
    dist = getattr(entry, "dist", None)
    return f"package {dist.name!r}" if dist is not None else "an installed package"


def _entry_point_info(entry: metadata.EntryPoint) -> PolicyInfo:
    where = f"policy {entry.name!r} (entry point of {_dist_name(entry)})"
    try:
        obj = _import_object(entry.value, where)
    except PolicyError as exc:
        raise PolicyError(f"{exc}; fix or uninstall that package") from None
    return _policy_info(obj, entry.name, "entry-point", where)


def _import_object(path: str, label: str) -> Any:
    """The object at ``package.module:Attr`` (``Attr`` may be dotted); ``label`` starts the
    error messages (``policy 'pkg.mod:Cls'``).

    Raises:
        PolicyError: a malformed path, a module that cannot be imported, a missing attribute.
    """
    module_name, _, attr = str(path).partition(":")
    if not _dotted(module_name) or not _dotted(attr):
        raise PolicyError(
            f"{label}: an import path must be 'package.module:Class' (got {str(path)!r})"
        )
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        hint = (
            "; is its package installed in this environment (pip install ...)?"
            if exc.name and module_name.startswith(exc.name)
            else ""
        )
        raise PolicyError(f"{label}: cannot import {module_name!r} ({exc}){hint}") from None
    except Exception as exc:  # the module itself failed: a SyntaxError, an error at import
        raise PolicyError(
            f"{label}: importing {module_name!r} failed ({type(exc).__name__}: {exc})"
        ) from None
    obj: Any = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            names = [n for n in dir(obj) if not n.startswith("_")]
            close = difflib.get_close_matches(part, names, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            owner = module_name if obj is module else f"{module_name}:{obj.__qualname__}"
            raise PolicyError(f"{label}: {owner!r} has no attribute {part!r}{hint}")
        obj = getattr(obj, part)
    return obj


def _dotted(text: str) -> bool:
    return bool(text) and all(p.isidentifier() for p in text.split("."))


def _policy_info(obj: Any, name: str, origin: str, where: str | None = None) -> PolicyInfo:
    """A :class:`PolicyInfo` named ``name`` for a class or a :class:`PolicyInfo` found by path.

    Raises:
        PolicyError: ``obj`` is not a class (or a PolicyInfo), or not a policy class.
    """
    where = where or f"policy {name!r}"
    if isinstance(obj, PolicyInfo):
        return dataclasses.replace(obj, name=name, origin=origin)
    if not isinstance(obj, type):
        raise PolicyError(
            f"{where}: expected a class, got a value of type {type(obj).__name__!r} (a policy "
            f"is a class built as cls({', '.join(BUILD_ARGUMENTS[:2])}, *, "
            f"{', '.join(BUILD_ARGUMENTS[2:])}, **params) with a decide(state) method)"
        )
    own_name = getattr(obj, "name", None)
    doc = inspect.getdoc(obj) or ""
    try:
        info = PolicyInfo(
            name,
            obj,
            own_name if isinstance(own_name, str) and own_name else obj.__name__,
            description=doc.splitlines()[0] if doc else "",
            origin=origin,
        )
    except PolicyError as exc:  # the constructor's signature, or no decide
        raise PolicyError(str(exc).replace(f"policy {name!r}", where, 1)) from None
    if not isinstance(own_name, str) or not own_name:
        raise PolicyError(
            f"{where}: {obj.__qualname__} has no 'name' (a class attribute, a non-empty "
            "string: the policy's name, which keys its random streams)"
        )
    return info


def make_policy(
    name: str,
    arena: Arena,
    motion: MotionSpec,
    *,
    seed: int = 0,
    robot: int = 0,
    n_robots: int = 1,
    params: Mapping[str, Any] | None = None,
) -> Policy:
    """Build one robot's policy.

    Raises:
        PolicyError: unknown name, a parameter the policy does not take (with the ones it
            takes), or a value out of its range.
    """
    info = get_policy(name)
    params = dict(params or {})
    unknown = [k for k in params if not info.takes(k)]
    if unknown:
        known = sorted(info.params)
        close = difflib.get_close_matches(unknown[0], known, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise PolicyError(
            f"policy {name!r} takes no parameter {unknown[0]!r}{hint}; it takes: "
            f"{', '.join(known) or 'none'}"
        )
    try:
        return info.cls(arena, motion, seed=seed, robot=robot, n_robots=n_robots, **params)
    except TypeError as exc:
        raise PolicyError(f"policy {name!r}: bad parameter ({exc})") from exc
    except ValueError as exc:  # a known parameter with a value out of its range
        raise PolicyError(f"policy {name!r}: {exc}") from exc
